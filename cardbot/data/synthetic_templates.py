"""The diagnostic dataset's language: object kinds, the queries, their wordings and a reader.

A `Query` is what an instruction asks for. `realise(query, rng)` words it (many paraphrases);
`read_instruction(text)` reads the words back into a Query without knowing which wording made
them. The generator checks every instruction by reading it back and re-deriving the answer
from the scene (cardbot.data.synthetic.answers), so a wording that reads as something else, or
a scene where the query has no single answer, is never written.

Templates (the paper's four, Section V-A, with "bottom row" added to the third):
  size      pick the largest / smallest <obj>
  row_end   pick the leftmost / rightmost <obj> from the row of <obj>s
  row_nth   pick the <ordinal> <obj> from the top (bottom) row, counted from the left
  relation  pick the <obj1> above / below / to the left of / to the right of the <obj2>
"""

from __future__ import annotations

import random
import re
from dataclasses import dataclass

from ..errors import BadInput

KINDS = ("apple", "banana", "orange", "pear", "lemon", "tomato",
         "carrot", "potato", "cucumber", "onion", "pepper", "eggplant")  # N_o = 12, as in the paper
PLURALS = {k: (k + "es" if k.endswith("o") else k + "s") for k in KINDS}
TEMPLATES = ("size", "row_end", "row_nth", "relation")
RELATIONS = ("above", "below", "left", "right")
ORDINAL_WORDS = {1: ("first", "1st"), 2: ("second", "2nd"), 3: ("third", "3rd"), 4: ("fourth", "4th")}
MAX_ORDINAL = 4


class InstructionUnreadable(BadInput):
    """An instruction that the synthetic dataset's reader cannot map to one query."""


@dataclass(frozen=True)
class Query:
    template: str  # one of TEMPLATES
    kind: str  # the object to pick (a KINDS entry)
    which: str = ""  # size: largest|smallest; row_end: leftmost|rightmost; row_nth: top|bottom
    ordinal: int = 0  # row_nth: 1..MAX_ORDINAL, counted from the left
    anchor: str = ""  # relation: the kind of the reference object
    relation: str = ""  # relation: one of RELATIONS (the picked object lies that way from the anchor)


# ---- wording ----------------------------------------------------------------------------------

_VERBS = ("pick", "pick up", "grab", "take", "select", "lift", "get", "pick out", "choose", "fetch")
_PREFIX = ("", "", "", "please ", "now ", "robot, ", "could you ")
_SUFFIX = ("", "", "", " please", " for me", " now")
_SIZE = {"largest": ("largest", "biggest"), "smallest": ("smallest", "tiniest", "littlest")}
_ROW_END = {"leftmost": ("leftmost", "left-most", "furthest left"),
            "rightmost": ("rightmost", "right-most", "furthest right")}
_ROW_END_AT = {"leftmost": "left", "rightmost": "right"}  # "at the left end of the row"
_ROW_SIDE = {"top": ("top", "uppermost", "highest"), "bottom": ("bottom", "lowest", "bottommost")}
_RELATION = {"left": ("to the left of", "left of", "on the left of", "just left of"),
             "right": ("to the right of", "right of", "on the right of", "just right of"),
             "above": ("above", "over", "higher than", "up from"),
             "below": ("below", "under", "beneath", "lower than", "down from")}


def _pick(rng: random.Random, options):
    return options[rng.randrange(len(options))]


def realise(q: Query, rng: random.Random) -> str:
    """One wording of the query, chosen with rng."""
    obj, objs = q.kind, PLURALS[q.kind]
    if q.template == "size":
        w = _pick(rng, _SIZE[q.which])
        body = _pick(rng, (f"the {w} {obj}", f"the {obj} that is {w}", f"the {w} of the {objs}",
                           f"the {w} one of the {objs}", f"the {w} {obj} on the table"))
    elif q.template == "row_end":
        w, end = _pick(rng, _ROW_END[q.which]), _ROW_END_AT[q.which]
        body = _pick(rng, (f"the {w} {obj} from the row of {objs}", f"the {w} {obj} in the row of {objs}",
                           f"the {obj} at the {end} end of the row of {objs}",
                           f"the {w} one in the row of {objs}", f"the {w} {obj} of the row of {objs}"))
    elif q.template == "row_nth":
        o = _pick(rng, ORDINAL_WORDS[q.ordinal])
        side = _pick(rng, _ROW_SIDE[q.which])
        body = _pick(rng, (f"the {o} {obj} from the {side} row", f"the {o} {obj} in the {side} row",
                           f"the {o} {obj} from the left in the {side} row",
                           f"the {o} {obj} of the {side} row", f"the {o} {obj} along the {side} row"))
    elif q.template == "relation":
        rel = _pick(rng, _RELATION[q.relation])
        body = _pick(rng, (f"the {obj} {rel} the {q.anchor}", f"the {obj} that is {rel} the {q.anchor}",
                           f"the {obj} which lies {rel} the {q.anchor}", f"the {obj} placed {rel} the {q.anchor}"))
    else:
        raise ValueError(f"unknown template {q.template!r}")
    prefix, suffix = _pick(rng, _PREFIX), _pick(rng, _SUFFIX)
    if "please" in prefix and "please" in suffix:
        suffix = ""  # one please is enough
    return f"{prefix}{_pick(rng, _VERBS)} {body}{suffix}"


# ---- reading ----------------------------------------------------------------------------------

_KIND_OF_WORD = {**{k: k for k in KINDS}, **{p: k for k, p in PLURALS.items()}}
_ORDINAL_OF_WORD = {w: n for n, ws in ORDINAL_WORDS.items() for w in ws}
# relation phrases as word sequences, longest first so "to the left of" wins over "left of"
_RELATION_PHRASES = sorted(((tuple(p.split()), r) for r, ps in _RELATION.items() for p in ps),
                           key=lambda t: -len(t[0]))


def _words(text: str) -> list[str]:
    return re.sub(r"[^a-z0-9]+", " ", text.lower().replace("left-most", "leftmost")
                  .replace("right-most", "rightmost")).split()


def _find(words: list[str], phrase: tuple[str, ...]) -> int:
    n = len(phrase)
    return next((i for i in range(len(words) - n + 1) if tuple(words[i:i + n]) == phrase), -1)


def read_instruction(text: str) -> Query:
    """The query an instruction asks for, read from its words alone."""
    words = _words(text)
    kinds = [(i, _KIND_OF_WORD[w]) for i, w in enumerate(words) if w in _KIND_OF_WORD]
    if not kinds:
        raise InstructionUnreadable(f"{text!r} names no object (one of: {', '.join(KINDS)})")
    relations = {r for p, r in _RELATION_PHRASES if _find(words, p) >= 0}
    if relations:
        if len(relations) != 1 or len(kinds) != 2:
            raise InstructionUnreadable(f"{text!r}: a relation needs one direction and two objects")
        i_rel = min(_find(words, p) for p, _ in _RELATION_PHRASES if _find(words, p) >= 0)
        before = [k for i, k in kinds if i < i_rel]
        after = [k for i, k in kinds if i > i_rel]
        if len(before) != 1 or len(after) != 1:
            raise InstructionUnreadable(f"{text!r}: expected '<obj> <relation> the <obj>'")
        return Query("relation", before[0], anchor=after[0], relation=relations.pop())
    if "row" in words:
        row_at = words.index("row")
        if row_at + 2 < len(words) and words[row_at + 1] == "of":  # "the row of <obj>s"
            if words[row_at + 2] not in _KIND_OF_WORD:
                raise InstructionUnreadable(f"{text!r}: 'row of' must name the objects of the row")
            row_kind = _KIND_OF_WORD[words[row_at + 2]]
            if any(k != row_kind for _, k in kinds):
                raise InstructionUnreadable(f"{text!r}: the object and the row's objects differ")
            left = "leftmost" in words or ("left" in words and "end" in words) or _find(words, ("furthest", "left")) >= 0
            right = "rightmost" in words or ("right" in words and "end" in words) or _find(words, ("furthest", "right")) >= 0
            if left == right:
                raise InstructionUnreadable(f"{text!r}: say leftmost or rightmost")
            return Query("row_end", row_kind, which="leftmost" if left else "rightmost")
        ordinals = [_ORDINAL_OF_WORD[w] for w in words if w in _ORDINAL_OF_WORD]
        sides = {s for s, ws in _ROW_SIDE.items() for w in ws if w in words}
        if len(ordinals) != 1 or len(sides) != 1 or len(kinds) != 1:
            raise InstructionUnreadable(f"{text!r}: expected '<ordinal> <obj> from the top/bottom row'")
        return Query("row_nth", kinds[0][1], which=sides.pop(), ordinal=ordinals[0])
    sizes = {s for s, ws in _SIZE.items() for w in ws if w in words}
    if len(sizes) == 1 and len(kinds) == 1:
        return Query("size", kinds[0][1], which=sizes.pop())
    raise InstructionUnreadable(f"{text!r} matches none of the templates ({', '.join(TEMPLATES)})")
