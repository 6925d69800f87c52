"""Number words: "6", "six", "sixth", "6th" and "#6" all become the token "6"."""

from __future__ import annotations

_UNITS = ["zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine",
          "ten", "eleven", "twelve", "thirteen", "fourteen", "fifteen", "sixteen",
          "seventeen", "eighteen", "nineteen"]
_TENS = {"twenty": 20, "thirty": 30, "forty": 40, "fifty": 50}
_ORDINALS = ["zeroth", "first", "second", "third", "fourth", "fifth", "sixth", "seventh",
             "eighth", "ninth", "tenth", "eleventh", "twelfth", "thirteenth", "fourteenth",
             "fifteenth", "sixteenth", "seventeenth", "eighteenth", "nineteenth"]
_TENS_ORD = {"twentieth": 20, "thirtieth": 30, "fortieth": 40, "fiftieth": 50}

CARDINAL_WORDS: dict[str, int] = {w: i for i, w in enumerate(_UNITS)} | _TENS
ORDINAL_WORDS: dict[str, int] = {w: i for i, w in enumerate(_ORDINALS)} | _TENS_ORD
# suffixes glued to digits ("6th", "11s" from "11's") that carry no meaning of their own
DIGIT_SUFFIXES = {"st", "nd", "rd", "th", "s"}


def word_value(word: str) -> tuple[int, str] | None:
    """(value, form) of one word, form in {"digits", "cardinal", "ordinal"}; None if not a number."""
    if word.isdigit():
        return int(word), "digits"
    if word in CARDINAL_WORDS:
        return CARDINAL_WORDS[word], "cardinal"
    if word in ORDINAL_WORDS:
        return ORDINAL_WORDS[word], "ordinal"
    return None


def is_tens(word: str) -> bool:
    return word in _TENS


def is_unit_word(word: str) -> bool:
    """A word that can follow "twenty" to make 21..29 ("twenty one", "twenty first")."""
    v = CARDINAL_WORDS.get(word, ORDINAL_WORDS.get(word))
    return v is not None and 1 <= v <= 9
