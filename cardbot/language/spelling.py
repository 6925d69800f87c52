"""Typo repair against a model's vocabulary: a word the vocabulary lacks becomes the one word it
knows that is a single edit away (a dropped, doubled, swapped or changed letter), so "damond"
reaches the model as "diamond" instead of <unk>. A word with no such neighbour, or with several
that tie, stays unknown: guessing between "cube" and "club" would be worse than a blank.
"""

from __future__ import annotations

from typing import Container, Sequence

_ALPHABET = "abcdefghijklmnopqrstuvwxyz"
MIN_LETTERS = 3  # shorter words have too many neighbours ("on" is one edit from "in", "of", "to")


def one_edit(word: str) -> set[str]:
    """Every string one deletion, adjacent swap, substitution or insertion away from word."""
    splits = [(word[:i], word[i:]) for i in range(len(word) + 1)]
    return ({a + b[1:] for a, b in splits if b}
            | {a + b[1] + b[0] + b[2:] for a, b in splits if len(b) > 1}
            | {a + ch + b[1:] for a, b in splits if b for ch in _ALPHABET}
            | {a + ch + b for a, b in splits for ch in _ALPHABET})


def repair_word(word: str, known: Container[str], preferred: Container[str] = ()) -> str | None:
    """The known word `word` was meant to be, or None (known already, not a word, or unsure).
    Where several known words are one edit away, `preferred` ones (correctly spelled words: a
    vocabulary also keeps typos it saw often) win, then those of the typed length."""
    if word in known or not word.isalpha() or len(word) < MIN_LETTERS:
        return None
    near = sorted(w for w in one_edit(word) if w in known and w.isalpha() and len(w) >= MIN_LETTERS)
    if len(near) > 1:
        near = [w for w in near if w in preferred] or near
    if len(near) > 1:  # a swapped or changed letter keeps the length: the likelier slip
        near = [w for w in near if len(w) == len(word)] or near
    return near[0] if len(near) == 1 else None


def repair(words: Sequence[str], known: Container[str],
           preferred: Container[str] | None = None) -> tuple[list[str], list[tuple[str, str]]]:
    """(the words with typos repaired, the (typed, read as) pairs that were changed). `preferred`
    defaults to the card language's own words (data/cards_text.py)."""
    if preferred is None:
        from ..data.cards_text import LEXICON as preferred
    out: list[str] = []
    changed: list[tuple[str, str]] = []
    for w in words:
        fixed = repair_word(w, known, preferred)
        if fixed is None:
            out.append(w)
        else:
            out.append(fixed)
            changed.append((w, fixed))
    return out, changed
