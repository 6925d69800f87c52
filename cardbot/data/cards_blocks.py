"""Blocks sentences read as card sentences, with their labels unchanged.

Block n becomes a card of rank n for n in 2..10 (one suit each, drawn at random), every other
block a distinct ace or face card; "block" becomes "card". The numbers in the sentence are not
rewritten, so "card 6" is block 6 and counts stay counts. That keeps every label exact only when
the sentence names no block outside 2..10, so a sentence is kept only if it has no number
outside 2..10 except the count word "one" (not after "block" / "number"), and no ordinal.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..cards import SUITS
from .scenes import PlacedCard, SceneRecord

_ORDINAL = re.compile(r"\b(\d+(st|nd|rd|th)|first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|"
                      r"eleventh|twelfth|thirteenth|fourteenth|fifteenth|sixteenth|seventeenth|eighteenth|"
                      r"nineteenth|twentieth)\b")
_BIG_WORDS = re.compile(r"\b(eleven|twelve|thirteen|fourteen|fifteen|sixteen|seventeen|eighteen|nineteen|twenty|"
                        r"zero)\b")
_NAMED_ONE = re.compile(r"\b(block|blocks|number|box|cube|no)\s+(one|1)\b")
_OBJECT_WORDS = re.compile(r"\b(block|box|cube)(e?s)?(?![a-z])", re.IGNORECASE)  # also "block6"


def keeps_labels(sentence: str) -> bool:
    """True when every block the sentence can name by number is one of 2..10."""
    s = sentence.lower()
    if _ORDINAL.search(s) or _BIG_WORDS.search(s) or _NAMED_ONE.search(s):
        return False
    return all(2 <= int(d) <= 10 for d in re.findall(r"\d+", s))


def as_cards(sentence: str) -> str:
    def swap(m: re.Match) -> str:
        word = "card" + ("s" if m.group(2) else "")
        return word.capitalize() if m.group(0)[0].isupper() else word
    return _OBJECT_WORDS.sub(swap, sentence)


def card_scene(n_blocks: int, rng: np.random.Generator) -> list[str]:
    """The card code of each block, block 1 first."""
    faces = [r + s for r in ("A", "J", "Q", "K") for s in SUITS]
    others = [faces[k] for k in rng.permutation(len(faces))]
    return [str(n) + SUITS[int(rng.integers(4))] if 2 <= n <= 10 else others.pop() for n in range(1, n_blocks + 1)]


def blocks_as_cards(path: Path, seed: int = 0) -> tuple[list[SceneRecord], int]:
    """(records kept, sentences read) from a Blocks .json.gz file."""
    from .blocks import load_blocks

    rng = np.random.default_rng([seed, 7])
    examples = load_blocks(Path(path))
    scenes: dict[tuple, list[str]] = {}
    out = []
    for e in examples:
        if not keeps_labels(e.instruction) or e.end_board is None:
            continue
        positions = tuple(o.position_board for o in e.objects)
        if any(abs(v) > 1.0 for p in positions for v in p) or any(abs(v) > 1.0 for v in e.end_board):
            continue
        if positions not in scenes:
            scenes[positions] = card_scene(len(positions), rng)
        codes = scenes[positions]
        cards = tuple(PlacedCard(code, float(x), float(y)) for code, (x, y) in zip(codes, positions))
        out.append(SceneRecord(as_cards(e.instruction), cards, tuple(e.start_board), tuple(e.end_board),
                               extra={"split": "blocks", "source": e.source, "blocks_sentence": e.instruction}))
    return out, len(examples)
