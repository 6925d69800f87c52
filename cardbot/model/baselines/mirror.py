"""Mirror augmentation for the synthetic dataset: a scene reflected about the board's x = 0 or
y = 0 axis (or both), with its instruction reworded to match, kept only where the generator's own
reader and answer rule (cardbot.data.synthetic) still give exactly the original object.

What each template needs under a mirror (x: left <-> right; y: up <-> down):
  size      nothing: sizes do not move, any mirror keeps the sentence.
  row_end   x: leftmost <-> rightmost (and "at the left/right end"); y: the sentence stays.
  row_nth   x: the n-th of m objects counted from the left becomes the (m - n + 1)-th (kept only
            while that is <= MAX_ORDINAL); "from the left" stays. y: top <-> bottom row.
  relation  x: left of <-> right of; y: above <-> below (over/under, higher/lower, up/down from).
The rows of find_rows are grouped from the top down, so a y mirror can regroup a row near the
ROW_TOL limit; that is why each variant is re-checked with `answers` rather than trusted.
"""

from __future__ import annotations

import re
from dataclasses import replace

import torch

from ...data.synthetic import SynthObject, SynthRecord, answers, find_rows
from ...data.synthetic_templates import MAX_ORDINAL, ORDINAL_WORDS, InstructionUnreadable, Query, read_instruction
from ...errors import BadInput

AXES = ("x", "y", "xy")  # mirror about x = 0 (flip x), about y = 0 (flip y), both (a half turn)

_SWAP_LR = {"left": "right", "right": "left", "leftmost": "rightmost", "rightmost": "leftmost"}
_SWAP_UD_RELATION = {"above": "below", "below": "above", "over": "under", "under": "over", "beneath": "above",
                     "higher than": "lower than", "lower than": "higher than",
                     "up from": "down from", "down from": "up from"}  # "pick up" is a verb: only "up from"
_SWAP_UD_ROW = {"top": "bottom", "bottom": "top", "uppermost": "bottommost", "bottommost": "uppermost",
                "highest": "lowest", "lowest": "highest"}
_FLIP_WHICH = {"leftmost": "rightmost", "rightmost": "leftmost", "top": "bottom", "bottom": "top"}
_FLIP_RELATION = {"x": {"left": "right", "right": "left"}, "y": {"above": "below", "below": "above"}}
_ORDINAL_OF_WORD = {w: (n, style) for n, ws in ORDINAL_WORDS.items() for style, w in enumerate(ws)}


class MirrorInvalid(BadInput):
    """The mirrored scene and sentence no longer have exactly the original object as answer."""


def _swap_words(text: str, table: dict[str, str]) -> str:
    """Each whole word (or phrase) of the table replaced at once, so a swap is never undone."""
    keys = sorted(table, key=len, reverse=True)  # "higher than" before a shorter key
    pattern = re.compile(r"\b(" + "|".join(re.escape(k) for k in keys) + r")\b")
    return pattern.sub(lambda m: table[m.group(1)], text)


def _set_ordinal(text: str, ordinal: int) -> str:
    """The sentence with its one ordinal word replaced by `ordinal`, in the same style (2nd / second)."""
    pattern = re.compile(r"\b(" + "|".join(re.escape(w) for w in _ORDINAL_OF_WORD) + r")\b")
    return pattern.sub(lambda m: ORDINAL_WORDS[ordinal][_ORDINAL_OF_WORD[m.group(1)][1]], text, count=1)


def _flip_objects(objects: tuple[SynthObject, ...], axis: str) -> tuple[SynthObject, ...]:
    sx = -1.0 if "x" in axis else 1.0
    sy = -1.0 if "y" in axis else 1.0
    return tuple(replace(o, x_board=sx * o.x_board + 0.0, y_board=sy * o.y_board + 0.0) for o in objects)  # +0.0: no -0.0


def _mirror_one(text: str, q: Query, objects: tuple[SynthObject, ...], answer: int, axis: str) -> tuple[str, Query]:
    """The sentence and query after a single-axis mirror (objects already mirrored)."""
    if q.template == "size":
        return text, q
    if q.template == "relation":
        table = _SWAP_LR if axis == "x" else _SWAP_UD_RELATION
        return _swap_words(text, table), replace(q, relation=_FLIP_RELATION[axis].get(q.relation, q.relation))
    if q.template == "row_end":
        return (_swap_words(text, _SWAP_LR), replace(q, which=_FLIP_WHICH[q.which])) if axis == "x" else (text, q)
    if q.template == "row_nth":
        if axis == "y":
            return _swap_words(text, _SWAP_UD_ROW), replace(q, which=_FLIP_WHICH[q.which])
        rows = find_rows(objects)
        row = (rows[0] if q.which == "top" else rows[-1]) if rows else []
        matching = [i for i in row if objects[i].kind == q.kind]
        if answer not in matching:
            raise MirrorInvalid(f"{text!r}: the answer is not in the {q.which} row after the mirror")
        ordinal = matching.index(answer) + 1  # counted from the left of the mirrored row
        if ordinal > MAX_ORDINAL:
            raise MirrorInvalid(f"{text!r}: the answer would be number {ordinal} from the left (at most {MAX_ORDINAL})")
        return _set_ordinal(text, ordinal), replace(q, ordinal=ordinal)
    raise MirrorInvalid(f"{text!r}: unknown template {q.template!r}")


def mirror_record(r: SynthRecord, axis: str) -> SynthRecord:
    """The record mirrored about `axis` ("x", "y" or "xy") with its sentence reworded; MirrorInvalid
    unless the generator's reader gets the reworded query back and its rule finds only r.answer."""
    if axis not in AXES:
        raise BadInput(f"mirror axis {axis!r}: use one of {', '.join(AXES)}")
    try:
        q = read_instruction(r.instruction)
    except InstructionUnreadable as e:
        raise MirrorInvalid(f"cannot mirror: {e}") from None
    text, objects = r.instruction, r.objects
    for one in axis:  # "xy": x then y (the two commute)
        objects = _flip_objects(objects, one)
        text, q = _mirror_one(text, q, objects, r.answer, one)
    try:
        read_back = read_instruction(text)
    except InstructionUnreadable as e:
        raise MirrorInvalid(f"the mirrored sentence does not read: {e}") from None
    if read_back != q:
        raise MirrorInvalid(f"{text!r} reads as {read_back}, not the mirrored query {q}")
    found = answers(q, objects)
    if found != [r.answer]:
        raise MirrorInvalid(f"{text!r} in the mirrored scene has answers {found}, not [{r.answer}]")
    return SynthRecord(text, objects, r.answer, r.template)


def mirror_variants(r: SynthRecord) -> list[SynthRecord]:
    """The record's sound mirrors (0 to 3 of them), in AXES order."""
    out = []
    for axis in AXES:
        try:
            out.append(mirror_record(r, axis))
        except MirrorInvalid:
            continue  # this mirror changes the answer: leave it out
    return out


def _known(text: str, vocab) -> bool:
    from ...language import tokenize

    return all(t.text in vocab for t in tokenize(text))


def mirror_pool(records, vocab) -> tuple[list[SynthRecord], torch.Tensor, torch.Tensor]:
    """(pool, choices (N, 1 + len(AXES)) long, counts (N,) long): the N records followed by their
    sound mirrors; row i of choices lists the pool indices record i may be drawn as (itself first,
    then its mirrors, -1 padding), counts[i] how many. A mirror whose words the vocabulary lacks
    (a small run's vocabulary may know "left" but not "right") is left out."""
    records = list(records)
    if not records:
        raise BadInput("no training records to mirror")
    pool = list(records)
    choices = torch.full((len(records), 1 + len(AXES)), -1, dtype=torch.long)  # (N, 4)
    counts = torch.ones(len(records), dtype=torch.long)  # (N,)
    for i, r in enumerate(records):
        choices[i, 0] = i
        for m in mirror_variants(r):
            if _known(m.instruction, vocab):
                choices[i, counts[i]] = len(pool)
                counts[i] += 1
                pool.append(m)
    return pool, choices, counts


def draw_variants(idx: torch.Tensor, choices: torch.Tensor, counts: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """(B,) pool indices: each record of idx (B,) as itself or one of its mirrors, uniformly."""
    pick = (torch.rand(len(idx), generator=gen) * counts[idx]).long()  # (B,) in [0, counts)
    return choices[idx, pick]
