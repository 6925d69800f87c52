"""The paper's minimal tokenisation (lower case, punctuation removed) plus number handling.

Every spelling of a number reaches one token, its digits. Each token also records whether it
names an object by number ("block 6", "the 6th block") or counts ("two spaces"), which the
renumbering augmentation needs: only references are renumbered.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .numbers import DIGIT_SUFFIXES, is_tens, is_unit_word, word_value

# words before a number that make it a reference to an object ("block 6", "number six")
_REF_BEFORE = {"block", "blocks", "number", "num", "no", "box", "boxes", "cube", "cubes", "card", "cards"}
# words after a number that make it a count ("two spaces", "1 block")
_COUNT_AFTER = {
    "space", "spaces", "column", "columns", "row", "rows", "square", "squares", "unit", "units",
    "length", "lengths", "width", "widths", "times", "places", "steps", "positions", "spots",
    "inch", "inches", "cell", "cells", "tiles", "more", "half", "full", "whole", "blocks",
    "boxes", "cubes", "blockwidths", "blocklengths",
}
_SINGULAR_OBJECT = {"block", "cube", "box", "card"}


@dataclass(frozen=True)
class Token:
    text: str  # the token as the vocabulary sees it; numbers as digits ("6")
    number: int | None = None  # the value if the token is a number
    is_reference: bool = False  # a number naming an object ("block 6"), not a count


def _split(text: str) -> list[str]:
    text = text.lower().replace("'", "").replace("\u2019", "")
    text = re.sub(r"[^a-z0-9]+", " ", text)  # punctuation (and "#") -> space
    text = re.sub(r"(?<=[0-9])(?=[a-z])|(?<=[a-z])(?=[0-9])", " ", text)  # "6th" -> "6 th"
    return text.split()


def tokenize(text: str) -> list[Token]:
    words = _split(text)
    merged: list[tuple[str, int | None, str]] = []  # (word, value, form)
    i = 0
    while i < len(words):
        w = words[i]
        if w in DIGIT_SUFFIXES and merged and merged[-1][2] == "digits":
            if w != "s":  # "6 th": an ordinal written in digits; "11 s" (from "11's") adds nothing
                merged[-1] = (merged[-1][0], merged[-1][1], "ordinal")
            i += 1
            continue
        if is_tens(w) and i + 1 < len(words) and is_unit_word(words[i + 1]):
            tens, unit = word_value(w), word_value(words[i + 1])
            merged.append((w, tens[0] + unit[0], unit[1]))  # "twenty one" -> 21
            i += 2
            continue
        v = word_value(w)
        merged.append((w, v[0] if v else None, v[1] if v else ""))
        i += 1
    tokens: list[Token] = []
    for k, (w, value, form) in enumerate(merged):
        if value is None:
            tokens.append(Token(w))
            continue
        before = merged[k - 1][0] if k > 0 else ""
        after = merged[k + 1][0] if k + 1 < len(merged) else ""
        tokens.append(Token(str(value), value, _is_reference(value, form, before, after)))
    return tokens


def _is_reference(value: int, form: str, before: str, after: str) -> bool:
    """Does this number name an object? A heuristic; it only steers the augmentation."""
    if before in _REF_BEFORE or form == "ordinal":
        return True  # "block 6", "number six", "the 6th block", "the sixth"
    if after in _COUNT_AFTER:
        return False  # "two spaces", "2 blocks"
    if after in _SINGULAR_OBJECT:
        return before == "the" or value > 3  # "the 6 block" vs "1 block to the left"
    return form == "digits"  # bare digits in this corpus nearly always name blocks; words count


def referenced_numbers(tokens: list[Token]) -> set[int]:
    """The numbers a tokenised sentence uses to name objects ("block 6", "card 5"), not counts."""
    return {t.number for t in tokens if t.is_reference and t.number is not None}


def token_texts(text: str) -> list[str]:
    return [t.text for t in tokenize(text)]
