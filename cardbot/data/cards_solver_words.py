"""The solver's words: its lexicon, typo repair and the politeness it ignores.

Part of the rule-based reader (cards_solver.py); it shares nothing with the generator.
"""

from __future__ import annotations

import re

from ..language.spelling import one_edit

NUMBER_WORDS = {"two": "2", "three": "3", "four": "4", "five": "5", "six": "6", "seven": "7", "eight": "8",
                "nine": "9", "ten": "10"}
FACE_WORDS = {"ace": "A", "jack": "J", "queen": "Q", "king": "K"}
PLURALS = {"aces": "A", "jacks": "J", "queens": "Q", "kings": "K", "twos": "2", "threes": "3", "fours": "4",
           "fives": "5", "sixes": "6", "sevens": "7", "eights": "8", "nines": "9", "tens": "10"}
SUIT_WORD = {"club": "c", "diamond": "d", "heart": "h", "spade": "s"}
SUITS_WORD = {w + "s": s for w, s in SUIT_WORD.items()}
COLOURS = {"red", "black"}
ORDINAL = {"first": 1, "second": 2, "third": 3, "fourth": 4, "fifth": 5, "1st": 1, "2nd": 2, "3rd": 3, "4th": 4}
SUPERLATIVE = {"leftmost": "left", "rightmost": "right", "topmost": "top", "bottommost": "bottom"}
SELECT_VERBS = [("pick", "up"), ("pick", "out"), ("lift", "up"), ("point", "to"), ("point", "at"), ("show", "me"),
                ("pick",), ("select",), ("grab",), ("take",), ("lift",), ("touch",), ("find",), ("choose",), ("get",)]
MOVE_VERBS = {"move", "put", "place", "slide", "shift", "set", "drag", "bring", "position", "relocate", "nudge",
              "push"}
GERUND = {"moving": "move", "putting": "put", "placing": "place", "sliding": "slide", "shifting": "shift",
          "setting": "set", "dragging": "drag", "bringing": "bring", "positioning": "position",
          "relocating": "relocate", "taking": "take", "picking": "pick", "grabbing": "grab", "lining": "line",
          "aligning": "align", "selecting": "select", "lifting": "lift", "pointing": "point", "touching": "touch",
          "showing": "show", "finding": "find", "choosing": "choose", "getting": "get", "nudging": "nudge",
          "pushing": "push"}
LEFT, RIGHT = {"left", "west", "leftwards"}, {"right", "east", "rightwards"}
UP = {"above", "up", "upper", "top", "north", "over", "upward", "upwards", "higher"}
DOWN = {"below", "under", "beneath", "underneath", "down", "lower", "bottom", "south", "downward", "downwards"}
COMPASS = {"northwest": ("up", "left"), "northeast": ("up", "right"), "southwest": ("down", "left"),
           "southeast": ("down", "right")}
REL_GLUE = {"to", "the", "of", "on", "side", "its", "hand", "just", "immediately", "directly", "diagonally", "and",
            "next", "beside", "touching", "against", "edge", "by", "towards", "further", "squarely", "it",
            "is", "so", "that", "lined", "one", "space", "sits", "ends"}
UNITS = {"space", "card", "position", "spot", "column", "row", "place", "slot", "step"}
UNIT_TAILS = {"width", "length", "height"}  # "card width(s)"
PLACE_GLUE = {"in", "to", "into", "the", "of", "table", "board", "workspace", "at", "hand", "very", "dead", "corner",
              "edge", "middle", "center", "halfway", "along"}
LEADING = [("could", "you", "please"), ("can", "you", "please"), ("would", "you", "please"), ("please", "could", "you"),
           ("would", "you", "mind"), ("id", "like", "you", "to"), ("i", "would", "like", "you", "to"),
           ("if", "you", "could"), ("could", "you"), ("can", "you"), ("would", "you"), ("hey", "robot"), ("please",),
           ("kindly",), ("now",), ("ok",), ("okay",), ("then",), ("next",), ("alright",), ("carefully",),
           ("gently",), ("um",), ("so",)]
TRAILING = [("that", "would", "be", "great"), ("thank", "you", "very", "much"), ("thank", "you"), ("thanks",),
            ("please",), ("for", "me"), ("if", "possible")]
MERGES = {("left", "most"): "leftmost", ("right", "most"): "rightmost", ("top", "most"): "topmost",
          ("bottom", "most"): "bottommost", ("far", "most"): "furthest"}
SYNONYMS = {"block": "card", "blocks": "cards", "centre": "center", "centred": "centered", "farthest": "furthest",
            "colour": "color", "nearest": "nearest", "topleft": "top left"}

_WORDS_OF_GRAMMAR = (set(NUMBER_WORDS) | set(FACE_WORDS) | set(PLURALS) | set(SUIT_WORD) | set(SUITS_WORD) | COLOURS
                     | {w for w in ORDINAL if w.isalpha()} | set(SUPERLATIVE) | {w for v in SELECT_VERBS for w in v}
                     | MOVE_VERBS | set(GERUND) | LEFT | RIGHT | UP | DOWN | set(COMPASS) | REL_GLUE | UNITS
                     | {u + "s" for u in UNITS} | UNIT_TAILS | {u + "s" for u in UNIT_TAILS} | PLACE_GLUE
                     | {w for v in LEADING + TRAILING for w in v} | set(SYNONYMS) | {
    "card", "cards", "number", "only", "that", "is", "a", "one", "half", "and", "should", "go", "be", "needs",
    "want", "i", "line", "align", "up", "nearest", "closest", "furthest", "far", "very", "sitting", "counting",
    "from", "in", "at", "which", "whichever", "two", "the", "between", "halfway", "midway", "centered",
    "gap", "exactly", "middle", "right", "it", "and", "sits", "ends", "away", "over", "most", "robot", "hey",
    "great", "would", "mind", "possible", "me", "leftwards", "rightwards"})
LEXICON = frozenset(_WORDS_OF_GRAMMAR)
_CODE = re.compile(r"^(10|[2-9]|[jqk])([cdhs])$")


def _near_words(word: str) -> set[str]:
    """Lexicon words one edit (drop, swap, change, insert a letter) away from word."""
    return one_edit(word) & LEXICON


def normalise(text: str) -> list[str]:
    """Lower case words, codes as "#7h", typos repaired, synonyms folded, politeness left in."""
    text = text.lower().replace("\u2019", "'")
    text = re.sub(r"\b(it|that|there|what)'s\b", r"\1 is", text)  # "so it's ..." -> "so it is ..."
    text = re.sub(r"'s\b", "", text).replace("'", "")  # possessives: "the 7's left side"
    words = re.findall(r"[a-z0-9]+", text.replace("-", " "))
    out: list[str] = []
    for w in words:
        m = _CODE.match(w)
        if m:
            out.append("#" + m.group(1) + m.group(2))
            continue
        if w.isalpha() and w not in LEXICON and len(w) >= 3:
            near = {SYNONYMS.get(v, v) for v in _near_words(w)}
            if len(near) > 1:  # prefer real words, then a swap or a changed letter over a dropped or added one
                near = {v for v in near if len(v) >= 3} or near
                near = {v for v in near if len(v) == len(w)} or near
            if len(near) == 1:
                w = near.pop()
        w = SYNONYMS.get(w, w)
        out.extend(w.split())
    merged: list[str] = []
    for w in out:
        if merged and (merged[-1], w) in MERGES:
            merged[-1] = MERGES[(merged[-1], w)]
        else:
            merged.append(w)
    return merged


def strip_politeness(t: list[str]) -> list[str]:
    changed = True
    while changed and t:
        changed = False
        for p in LEADING:
            if tuple(t[:len(p)]) == p and len(t) > len(p):
                t = t[len(p):]
                changed = True
                if p == ("would", "you", "mind") and t and t[0] in GERUND:
                    t = [GERUND[t[0]]] + t[1:]
                break
        for p in TRAILING:
            if tuple(t[-len(p):]) == p and len(t) > len(p):
                t = t[:-len(p)]
                changed = True
                break
    return t
