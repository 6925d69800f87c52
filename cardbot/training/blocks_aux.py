"""Generated card scenes as extra training data for the Blocks model (`cardbot train blocks
--aux-scenes FILE`), read the way the assistant lets a Blocks model read a table of cards:
each card is the block numbered by its rank (A = 1 .. K = 13), "card" is "block", "king" is 13.

Why: the Blocks train split has 35 distinct worlds, so the network overfits them; the card model,
trained on many generated scenes besides the Blocks sentences, ends 2.6 points higher on Blocks
dev than the Blocks model (weights/README.md). Only lines a number-only model can answer are kept:
every card on the table has its own rank, and no suit or colour word is said.
"""

from __future__ import annotations

import random
import re
from pathlib import Path

from ..data import Example
from ..data.scenes import read_scenes, to_examples
from ..errors import BadInput
from .cards_data import CARD_SIZE_BOARD

_SUIT_OR_COLOUR = re.compile(r"\b(clubs?|diamonds?|hearts?|spades?|red|black|[0-9]+[cdhs]|[ajqk][cdhs])\b", re.I)


def aux_examples(path: Path | str, limit: int, seed: int = 0) -> list[Example]:
    """Up to `limit` lines of a scene file (a `cardbot data cards` train.jsonl) as Blocks examples,
    a seeded sample when more qualify."""
    from ..interpret import IdentityEncoding, adapt_instruction

    path = Path(path)
    if limit < 1:
        raise BadInput(f"--aux-lines must be 1 or more, not {limit}")
    if not path.is_file():
        raise BadInput(f"{path} not found; write one with `cardbot data cards --out DIR` and pass DIR/train.jsonl")
    records = [r for r in read_scenes(path)
               if len({c.code[:-1] for c in r.cards}) == len(r.cards) and not _SUIT_OR_COLOUR.search(r.instruction)]
    encoding = IdentityEncoding("block-rank", 20)
    examples = to_examples(records, CARD_SIZE_BOARD, encoding.vector, f"aux:{path.name}")
    examples = [Example(adapt_instruction(e.instruction, encoding, ()), e.objects, e.start_board, e.end_board,
                        e.source) for e in examples]
    if len(examples) > limit:
        examples = random.Random(seed).sample(examples, limit)
    return examples
