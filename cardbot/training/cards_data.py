"""Training data for the card-language model: generated card scenes plus the Blocks corpus read
as cards, all in the card identity channels (cardbot.model.card_identity).

- card scenes (`cardbot data cards` files): each card gets its number, suit and colour channels;
  the sentences are used as generated (no augmentation: the generator already varies scenes,
  ranks, mirror images and phrasings, and its vocabulary is wider than the mirror tables).
- Blocks sentences: "block" read as "card" (cards_blocks.as_cards), each block only its number
  channel, the Blocks recipe's augmentation (renumber, mirror, translate) on top.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Sequence

from ..data import Example
from ..data.blocks import load_blocks
from ..data.cards_blocks import as_cards
from ..data.cards_corpus import intent_from_json
from ..data.cards_world import anchor_points, unique
from ..data.scenes import SceneRecord, read_scenes, to_examples
from ..errors import BadInput
from ..model import card_identity
from ..model.grid import SceneObject

# a card's side in board units with the default calibration (63 x 88 mm cards, 10 mm gaps), the
# value the assistant rasterises with (interpret.card_size_board); a Blocks block is 0.1524
CARD_SIZE_BOARD = ((63.0 / 73.0) + (88.0 / 98.0)) / 2 / 6.0


def card_examples(path: Path | str, source: str | None = None) -> list[Example]:
    """A scene file -> Examples in the card channels (refusal lines skipped), with the anchors of
    each line's intent where it states one (`cardbot data cards` files do)."""
    path = Path(path)
    records = read_scenes(path)
    examples = to_examples(records, CARD_SIZE_BOARD, card_identity.card_vector, source or path.name)
    kept = [r for r in records if r.refuse is None and r.start_board is not None]  # as to_examples keeps them
    return [replace(e, anchors_board=intent_anchors(r)) for e, r in zip(examples, kept)]


def intent_anchors(record: SceneRecord) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The two points a generated line's end is read from (cards_world.anchor_points), or None
    where the line has no end or no intent (a file written by hand)."""
    it = record.extra.get("intent")
    if record.end_board is None or not isinstance(it, dict) or it.get("target") is None:
        return None
    intent = intent_from_json(it)
    moved = unique(intent.card, record.cards)
    return None if moved is None else anchor_points(intent.target, record.cards, moved)


def blocks_as_card_examples(path: Path | str) -> list[Example]:
    """A Blocks .json.gz file with "block" read as "card" and each block's number channel only."""
    out = []
    for e in load_blocks(Path(path)):
        objects = tuple(SceneObject(o.position_board, card_identity.widen_block_identity(o.identity), o.size, o.label)
                        for o in e.objects)
        out.append(replace(e, instruction=as_cards(e.instruction), objects=objects))
    return out


def cards_split(data_dir: Path, split: str) -> Path:
    path = Path(data_dir) / f"{split}.jsonl"
    if not path.is_file():
        raise BadInput(f"{path} not found; write the corpus with `cardbot data cards --out {data_dir}`")
    return path


def joint_train_set(cards: Sequence[Example], blocks: Sequence[Example], blocks_repeat: int = 1,
                    extra_blocks: Sequence[Example] = ()) -> tuple[list[Example], list[bool]]:
    """(examples, augmentable) for one epoch: the card scenes once, the Blocks sentences
    `blocks_repeat` times (each copy augmented afresh), `extra_blocks` (Blocks sentences on card
    scenes, from `cardbot data cards --blocks`) once, augmented like Blocks."""
    if blocks_repeat < 0:
        raise BadInput(f"--blocks-repeat must be 0 or more, not {blocks_repeat}")
    examples = list(cards) + list(blocks) * blocks_repeat + list(extra_blocks)
    flags = [False] * len(cards) + [True] * (len(blocks) * blocks_repeat + len(extra_blocks))
    return examples, flags
