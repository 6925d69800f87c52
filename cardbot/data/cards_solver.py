"""A rule-based reader of card instructions: text + scene -> start and end, or nothing.

It parses the sentence itself (its own lexicon, typo repair and grammar; nothing from the
generator but the scene dataclass and card codes) and applies the cards-world conventions
(CARDS_WORLD.md) to the scene. It checks the generator's labels, and the assistant can use it
as a second opinion. `solve()` gives None when the sentence does not parse or does not pick
out one card; `analyse()` also says why.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Iterator, Sequence

from ..cards import parse_code
from .scenes import PlacedCard

PITCH = 1.0 / 6.0  # board units per card pitch
PLACE_POINTS = {"center": (0.0, 0.0), "top_left": (-0.75, 0.75), "top_right": (0.75, 0.75),
                "bottom_left": (-0.75, -0.75), "bottom_right": (0.75, -0.75), "top_edge": (0.0, 0.75),
                "bottom_edge": (0.0, -0.75), "left_edge": (-0.75, 0.0), "right_edge": (0.75, 0.0)}
TIE = 0.15 * PITCH  # two candidates closer than this to the best make a superlative ambiguous


@dataclass(frozen=True)
class SolverAnswer:
    start: tuple[float, float]  # board units: the card to pick
    end: tuple[float, float] | None  # board units: where to put it; None for a selection
    card: str = ""  # the code of the card picked


@dataclass(frozen=True)
class Analysis:
    answer: SolverAnswer | None
    reason: str  # "ok", "unparsed", "ambiguous", "no_match"


# ---------------------------------------------------------------- words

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
_ALPHA = "abcdefghijklmnopqrstuvwxyz"


def _near_words(word: str) -> set[str]:
    """Lexicon words one edit (drop, swap, change, insert a letter) away from word."""
    splits = [(word[:i], word[i:]) for i in range(len(word) + 1)]
    cand = ({a + b[1:] for a, b in splits if b} | {a + b[1] + b[0] + b[2:] for a, b in splits if len(b) > 1}
            | {a + c + b[1:] for a, b in splits if b for c in _ALPHA} | {a + c + b for a, b in splits for c in _ALPHA})
    return cand & LEXICON


def normalise(text: str) -> list[str]:
    """Lower case words, codes as "#7h", typos repaired, synonyms folded, politeness left in."""
    text = text.lower().replace("\u2019", "'")
    text = re.sub(r"'s\b", "", text).replace("'", "")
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


def _strip_politeness(t: list[str]) -> list[str]:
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


# ---------------------------------------------------------------- descriptions


@dataclass(frozen=True)
class Desc:
    kind: str  # rank code rank_colour suit colour extreme rank_extreme row nearest adjacent corner
    rank: str | None = None
    suit: str | None = None
    colour: str | None = None
    side: str | None = None
    row: str | None = None
    ordinal: int | None = None
    anchor: "Desc | None" = None


def _rank_at(t: list[str], i: int) -> str | None:
    if i >= len(t):
        return None
    w = t[i]
    if w in FACE_WORDS:
        return FACE_WORDS[w]
    if w in NUMBER_WORDS:
        return NUMBER_WORDS[w]
    if w.isdigit() and 2 <= int(w) <= 10:
        return w
    return None


def _is(t, i, *words) -> bool:
    return tuple(t[i:i + len(words)]) == words


def _at(t, i) -> str:
    return t[i] if 0 <= i < len(t) else ""


def _side_word(w: str) -> str | None:
    return {"left": "left", "right": "right", "top": "top", "bottom": "bottom", "up": "top", "down": "bottom",
            "upper": "top", "lower": "bottom"}.get(w)


def _row_tail(t, i) -> Iterator[tuple[str, int]]:
    """ "in the top row" / "of the bottom row" -> (row, next index)."""
    if _at(t, i) in ("in", "of") and _at(t, i + 1) == "the" and _at(t, i + 2) in ("top", "bottom", "upper", "lower") \
            and _at(t, i + 3) == "row":
        yield _side_word(t[i + 2]), i + 4


def _far_side(t, i) -> Iterator[tuple[str, int]]:
    """Superlative phrases after a head: "furthest to the left", "on the far right", "at the very top" ..."""
    if _is(t, i, "that", "is"):
        i += 2
    if _is(t, i, "furthest", "to", "the") and _at(t, i + 3) in ("left", "right"):
        yield t[i + 3], i + 4
    if _is(t, i, "furthest") and _at(t, i + 1) in ("up", "down", "left", "right"):
        yield _side_word(t[i + 1]), i + 2
    if _is(t, i, "on", "the", "far") and _at(t, i + 3) in ("left", "right"):
        yield t[i + 3], i + 4
    if _is(t, i, "at", "the", "very") and _at(t, i + 3) in ("top", "bottom"):
        yield t[i + 3], i + 4


def _rel_word(t, i) -> Iterator[tuple[str, int]]:
    """A one-step relation for "the card just above X": -> (side, next index)."""
    while _at(t, i) in ("sitting", "just", "directly", "immediately") or (_at(t, i) == "right" and _at(t, i + 1) != "of"):
        i += 1
    for words, side in ((("to", "the", "left", "of"), "left"), (("to", "the", "right", "of"), "right"),
                        (("left", "of"), "left"), (("right", "of"), "right"), (("above",), "above"),
                        (("below",), "below"), (("under",), "below")):
        if _is(t, i, *words):
            yield side, i + len(words)


def _corner(t, i) -> tuple[str, int] | None:
    if _is(t, i, "the") and _at(t, i + 1) in ("top", "bottom", "upper", "lower") \
            and _at(t, i + 2) in ("left", "right") and _at(t, i + 3) == "corner":
        j = i + 4
        if _is(t, j, "of", "the") and _at(t, j + 2) in ("table", "board"):
            j += 3
        return f"{_side_word(t[i + 1])}_{t[i + 2]}", j
    return None


def _simple_refs(t: list[str], i: int) -> Iterator[tuple[Desc, int]]:
    """Descriptions that need no other card, longest first at each head."""
    j = i + 1 if _is(t, i, "the") else i
    if j >= len(t):
        return
    w = t[j]
    if w.startswith("#"):
        card = parse_code(w[1:])
        yield Desc("code", rank=card.rank, suit=card.suit), j + 1
    if w == "card":
        k = j + 2 if _is(t, j + 1, "number") else j + 1
        r = _rank_at(t, k)
        if r and not r.isalpha() and t[k][0].isdigit():
            yield Desc("rank", rank=r), k + 1
    if w == "only":
        if _at(t, j + 1) in SUIT_WORD:
            if _at(t, j + 2) == "card":
                yield Desc("suit", suit=SUIT_WORD[t[j + 1]]), j + 3
            yield Desc("suit", suit=SUIT_WORD[t[j + 1]]), j + 2
        if _at(t, j + 1) in COLOURS and _at(t, j + 2) == "card":
            yield Desc("colour", colour=t[j + 1]), j + 3
        if _is(t, j + 1, "card", "that", "is") and _at(t, j + 4) in COLOURS:
            yield Desc("colour", colour=t[j + 4]), j + 5
    if w in SUIT_WORD:
        r = _rank_at(t, j + 1)
        if r:
            yield Desc("code", rank=r, suit=SUIT_WORD[w]), j + 2
        if _is(t, j + 1, "card"):
            yield Desc("suit", suit=SUIT_WORD[w]), j + 2
    if w in COLOURS:
        r = _rank_at(t, j + 1)
        if r:
            if _is(t, j + 2, "card"):
                yield Desc("rank_colour", rank=r, colour=w), j + 3
            yield Desc("rank_colour", rank=r, colour=w), j + 2
        elif _is(t, j + 1, "card"):
            yield Desc("colour", colour=w), j + 2
    r = _rank_at(t, j)
    if r:
        bare_word = j == i and t[j] in NUMBER_WORDS  # "seven" alone is a count; "seven of hearts" is a card
        if _is(t, j + 1, "of") and _at(t, j + 2) in SUITS_WORD:
            yield Desc("code", rank=r, suit=SUITS_WORD[t[j + 2]]), j + 3
        if _is(t, j + 1, "that", "is") and _at(t, j + 3) in COLOURS:
            yield Desc("rank_colour", rank=r, colour=t[j + 3]), j + 4
        if not bare_word:
            if _is(t, j + 1, "card"):
                yield Desc("rank", rank=r), j + 2
            yield Desc("rank", rank=r), j + 1


def _refs(t: list[str], i: int, nested: bool = False) -> Iterator[tuple[Desc, int]]:
    """Every way a description can start at token i: (description, next index)."""
    j = i + 1 if _is(t, i, "the") else i
    if j >= len(t):
        return
    w = t[j]
    # superlatives: "the leftmost card [in the top row]", "the leftmost queen", "the upper 7"
    if w in SUPERLATIVE:
        side = SUPERLATIVE[w]
        if _is(t, j + 1, "card"):
            for row, k in _row_tail(t, j + 2):
                if side in ("left", "right"):
                    yield Desc("row", side=side, row=row, ordinal=1), k
            yield Desc("extreme", side=side), j + 2
        r = _rank_at(t, j + 1)
        if r:
            yield Desc("rank_extreme", rank=r, side=side), j + 2
    if w in ("upper", "lower", "top", "bottom") and _rank_at(t, j + 1):
        yield Desc("rank_extreme", rank=_rank_at(t, j + 1), side=_side_word(w)), j + 2
    if w in ("left", "right", "upper", "lower") and _is(t, j + 1, "one", "of", "the", "two") and _at(t, j + 5) in PLURALS:
        yield Desc("rank_extreme", rank=PLURALS[t[j + 5]], side=_side_word(w)), j + 6
    if w in ORDINAL and _is(t, j + 1, "card"):
        k, side, row = j + 2, None, None
        for _ in range(2):
            if _is(t, k, "counting"):
                k += 1
            if _is(t, k, "from", "the") and _at(t, k + 2) in ("left", "right"):
                side, k = t[k + 2], k + 3
            for rw, k2 in _row_tail(t, k):
                row, k = rw, k2
        if side and row:
            yield Desc("row", side=side, row=row, ordinal=ORDINAL[w]), k
    if w == "card":
        k = j + 1
        if _is(t, k, "on", "the", "far") and _at(t, k + 3) in ("left", "right"):
            for row, k2 in _row_tail(t, k + 4):
                yield Desc("row", side=t[k + 3], row=row, ordinal=1), k2
        for side, k2 in _far_side(t, k):
            yield Desc("extreme", side=side), k2
        if _is(t, k, "that", "is", "a") and _at(t, k + 3) in SUIT_WORD:
            yield Desc("suit", suit=SUIT_WORD[t[k + 3]]), k + 4
    if w == "card" and not nested:  # descriptions through another card: not as anchors of a target
        k = j + 1
        m = k + 2 if _is(t, k, "that", "is") else k
        for near in (("nearest", "to"), ("nearest",), ("closest", "to")):
            if _is(t, m, *near):
                corner = _corner(t, m + len(near))
                if corner:
                    yield Desc("corner", side=corner[0]), corner[1]
                for a, k2 in _simple_refs(t, m + len(near)):
                    yield Desc("nearest", anchor=a), k2
        if _is(t, k, "in"):
            corner = _corner(t, k + 1)
            if corner:
                yield Desc("corner", side=corner[0]), corner[1]
        for side, k2 in _rel_word(t, k + 2 if _is(t, k, "that", "is") else k):
            for a, k3 in _simple_refs(t, k2):
                yield Desc("adjacent", side=side, anchor=a), k3
    for d, k in _simple_refs(t, i):
        if d.kind == "rank":  # "the 7 on the left", "the queen at the top", "the 7 furthest to the left"
            for side, k2 in _far_side(t, k):
                yield Desc("rank_extreme", rank=d.rank, side=side), k2
            if (_is(t, k, "on", "the") and _at(t, k + 2) in ("left", "right")
                    or _is(t, k, "at", "the") and _at(t, k + 2) in ("top", "bottom")):
                if _at(t, k + 3) not in ("of", "side", "hand", "edge", "corner"):
                    yield Desc("rank_extreme", rank=d.rank, side=t[k + 2]), k + 3
        yield d, k


# ---------------------------------------------------------------- targets


@dataclass(frozen=True)
class Goal:
    kind: str  # rel | self | between | place
    dx: int = 0  # direction in pitches per unit distance (rel, self)
    dy: int = 0
    distance: float = 1.0
    anchor: Desc | None = None
    anchor2: Desc | None = None
    place: str | None = None


def _amount(t: list[str], i: int) -> tuple[float, int] | None:
    """ "two and a half spaces", "a card and a half", "half a card", "1 card width" -> (pitches, next)."""
    def unit(k):
        if k < len(t) and t[k].rstrip("s") in UNITS | {"card"}:
            k += 1
            if k < len(t) and t[k].rstrip("s") in UNIT_TAILS:
                k += 1
            return k
        return None
    if _is(t, i, "half", "a"):
        k = unit(i + 2)
        return (0.5, k) if k else None
    if _is(t, i, "a"):
        k = unit(i + 1)
        if k and _is(t, k, "and", "a", "half"):
            return 1.5, k + 3
        return (1.0, k) if k else None
    value = {"one": 1.0, "1": 1.0, "two": 2.0, "2": 2.0, "three": 3.0, "3": 3.0}.get(t[i] if i < len(t) else "")
    if value is None:
        return None
    k = i + 1
    if _is(t, k, "and", "a", "half"):
        value, k = value + 0.5, k + 3
    k = unit(k)
    return (value, k) if k else None


def _relation(words: list[str]) -> tuple[int, int, float, bool] | None:
    """Relation words around an anchor (or alone) -> (dx, dy, distance, had a distance)."""
    distance, had, rest, i = 1.0, False, [], 0
    while i < len(words):
        got = _amount(words, i)
        if got and not had:
            distance, i, had = got[0], got[1], True
            continue
        rest.append(words[i])
        i += 1
    dx = dy = 0
    for k, w in enumerate(rest):
        nxt = rest[k + 1] if k + 1 < len(rest) else ""
        if w == "right" and (nxt in UP | DOWN | {"next", "beside", "in", "against"}):
            continue  # "right above": an intensifier, not a direction
        if w == "over" and nxt == "to":
            continue  # "two spaces over to the left"
        if w in COMPASS:
            v, h = COMPASS[w]
            sx, sy = (-1 if h == "left" else 1), (1 if v == "up" else -1)
        elif w in LEFT or w in RIGHT:
            sx, sy = (-1 if w in LEFT else 1), 0
        elif w in UP or w in DOWN:
            sx, sy = 0, (1 if w in UP else -1)
        elif w in REL_GLUE or w in ("a", "away", "from", "over"):
            continue
        else:
            return None
        if (sx and dx and sx != dx) or (sy and dy and sy != dy):
            return None  # "left ... right": contradictory
        dx, dy = sx or dx, sy or dy
    if not (dx or dy):
        return None
    return dx, dy, distance, had


def _place(t: list[str]) -> str | None:
    if not t or any(w not in PLACE_GLUE | {"top", "bottom", "left", "right", "upper", "lower"} for w in t):
        return None
    v = next((_side_word(w) for w in t if w in ("top", "bottom", "upper", "lower")), None)
    h = next((w for w in t if w in ("left", "right")), None)
    if "corner" in t:
        return f"{v}_{h}" if v and h else None
    if "edge" in t:
        sides = [s for s in (v, h) if s]
        return f"{sides[0]}_edge" if len(sides) == 1 and {"middle", "center", "halfway"} & set(t) else None
    if v or h:
        return None
    return "center" if {"middle", "center"} & set(t) else None


def parse_target(t: list[str]) -> Goal | None:
    """The words after the card: a place, a point between two cards, a relation or a step."""
    for lead in (("so", "that", "it", "is"), ("so", "that", "it", "ends", "up"), ("so", "it", "sits"),
                 ("so", "it", "is"), ("should", "go"), ("should", "be"), ("needs", "to", "go"),
                 ("needs", "to", "be")):
        if tuple(t[:len(lead)]) == lead:
            t = t[len(lead):]
            break
    if not t:
        return None
    place = _place(t)
    if place:
        return Goal("place", place=place)
    if "between" in t:
        k = t.index("between")
        if any(w not in {"halfway", "midway", "in", "right", "exactly", "centered", "the", "middle", "gap"}
               for w in t[:k]):
            return None
        for a, j in _refs(t, k + 1, nested=True):
            if _is(t, j, "and"):
                for b, j2 in _refs(t, j + 1, nested=True):
                    if j2 == len(t):
                        return Goal("between", anchor=a, anchor2=b)
        return None
    for k in range(len(t)):
        for a, j in _refs(t, k, nested=True):
            rel = _relation(t[:k] + t[j:])
            if rel and (k > 0):
                dx, dy, dist, _ = rel
                return Goal("rel", dx, dy, dist, anchor=a)
    rel = _relation(t)
    if rel and rel[3]:  # a step from where the card is needs a distance
        return Goal("self", rel[0], rel[1], rel[2])
    return None


# ---------------------------------------------------------------- sentences


@dataclass(frozen=True)
class Reading:
    card: Desc
    goal: Goal | None  # None: select


def _after_ref(t: list[str], i: int, rest_ok) -> Iterator[tuple[Desc, object]]:
    for d, j in _refs(t, i):
        got = rest_ok(t[j:])
        if got is not None:
            yield d, got


def _target_or_fail(rest):
    return parse_target(rest) if rest else None


def parse(text: str) -> Reading | None:
    """The instruction's structure, or None when it does not fit the grammar."""
    t = _strip_politeness(normalise(text))
    if not t:
        return None
    if _is(t, 0, "i", "want"):
        for d, goal in _after_ref(t, 2, lambda r: ("select",) if not r else parse_target(r)):
            return Reading(d, None if goal == ("select",) else goal)
        return None
    if t[0] in ("line", "align"):
        start = 2 if _is(t, 0, "line", "up") else 1
        for d, j in _refs(t, start):
            rest = t[j:]
            if t[0] == "line" and start == 1:
                if not rest or rest[0] != "up":
                    continue
                rest = rest[1:]
            goal = parse_target(rest) if rest else None
            if goal and goal.kind == "rel":
                return Reading(d, goal)
        return None
    if t[0] in MOVE_VERBS:
        for d, goal in _after_ref(t, 1, _target_or_fail):
            return Reading(d, goal)
        return None
    for verb in SELECT_VERBS:
        if tuple(t[:len(verb)]) == verb:
            def rest_ok(r):
                if not r:
                    return ("select",)
                if len(r) >= 3 and r[0] == "and" and GERUND.get(r[1], r[1]) in MOVE_VERBS and r[2] == "it":
                    return parse_target(r[3:])
                return None
            for d, goal in _after_ref(t, len(verb), rest_ok):
                return Reading(d, None if goal == ("select",) else goal)
    def decl(r):  # "the 7 should go ...", "the 7 is the one i want", "the 7 left of the king"
        if r == ["is", "the", "one", "i", "want"]:
            return ("select",)
        return parse_target(r) if r else None
    for d, goal in _after_ref(t, 0, decl):
        return Reading(d, None if goal == ("select",) else goal)
    return None


# ---------------------------------------------------------------- the scene


def _facts(cards: Sequence[PlacedCard]):
    out = []
    for c in cards:
        card = parse_code(c.code)
        out.append((card.rank, card.suit, "red" if card.red else "black"))
    return out


def _best(values: list[tuple[float, int]]) -> list[int]:
    """Indices tied with the largest value (within TIE)."""
    if not values:
        return []
    values = sorted(values, reverse=True)
    return [i for v, i in values if values[0][0] - v < TIE]


def _toward(c: PlacedCard, side: str) -> float:
    return {"left": -c.x_board, "right": c.x_board, "top": c.y_board, "bottom": -c.y_board}[side]


def _rows(cards) -> list[list[int]]:
    order = sorted(range(len(cards)), key=lambda i: -cards[i].y_board)
    rows: list[list[int]] = []
    for i in order:
        if rows and cards[rows[-1][-1]].y_board - cards[i].y_board <= 0.5 * PITCH:
            rows[-1].append(i)
        else:
            rows.append([i])
    return [sorted(r, key=lambda i: cards[i].x_board) for r in rows]


def candidates(d: Desc, cards: Sequence[PlacedCard]) -> list[int]:
    """The cards a description can mean in this scene."""
    f = _facts(cards)
    every = range(len(cards))
    if d.kind in ("rank", "code", "rank_colour", "suit", "colour"):
        return [i for i in every if (d.rank is None or f[i][0] == d.rank) and (d.suit is None or f[i][1] == d.suit)
                and (d.colour is None or f[i][2] == d.colour)]
    if d.kind == "extreme":
        return _best([(_toward(cards[i], d.side), i) for i in every])
    if d.kind == "rank_extreme":
        return _best([(_toward(cards[i], d.side), i) for i in every if f[i][0] == d.rank])
    if d.kind == "row":
        rows = _rows(cards)
        row = rows[0] if d.row == "top" else rows[-1]
        row = row if d.side == "left" else row[::-1]
        return [row[d.ordinal - 1]] if d.ordinal <= len(row) else []
    if d.kind == "corner":
        p = PLACE_POINTS[d.side]
        return _best([(-math.dist(p, cards[i].position_board), i) for i in every])
    anchors = candidates(d.anchor, cards)
    if len(anchors) != 1:
        return list(every) if anchors else []
    a = cards[anchors[0]]
    others = [i for i in every if i != anchors[0]]
    if d.kind == "nearest":
        return _best([(-math.dist(a.position_board, cards[i].position_board), i) for i in others])
    sx, sy = {"left": (-1, 0), "right": (1, 0), "above": (0, 1), "below": (0, -1)}[d.side]
    strip = []
    for i in others:
        ox, oy = cards[i].x_board - a.x_board, cards[i].y_board - a.y_board
        along, cross = (ox * sx, abs(oy)) if sx else (oy * sy, abs(ox))
        if 0 < along <= 2 * PITCH and cross < 0.5 * PITCH:
            strip.append((-along, i))
    return _best(strip)


def _one(d: Desc, cards) -> tuple[int | None, str]:
    found = candidates(d, cards)
    return (found[0], "ok") if len(found) == 1 else (None, "ambiguous" if found else "no_match")


def analyse(instruction: str, cards: Sequence[PlacedCard]) -> Analysis:
    reading = parse(instruction)
    if reading is None:
        return Analysis(None, "unparsed")
    i, why = _one(reading.card, cards)
    if i is None:
        return Analysis(None, why)
    card = cards[i]
    g = reading.goal
    if g is None:
        return Analysis(SolverAnswer(card.position_board, None, card.code), "ok")
    if g.kind == "place":
        end = PLACE_POINTS[g.place]
    elif g.kind == "self":
        end = (card.x_board + g.dx * g.distance * PITCH, card.y_board + g.dy * g.distance * PITCH)
    else:
        anchors = []
        for d in (g.anchor, g.anchor2):
            if d is not None:
                a, why = _one(d, cards)
                if a is None:
                    return Analysis(None, why)
                anchors.append(cards[a].position_board)
        if g.kind == "between":
            end = ((anchors[0][0] + anchors[1][0]) / 2, (anchors[0][1] + anchors[1][1]) / 2)
        else:
            end = (anchors[0][0] + g.dx * g.distance * PITCH, anchors[0][1] + g.dy * g.distance * PITCH)
    return Analysis(SolverAnswer(card.position_board, end, card.code), "ok")


def solve(instruction: str, cards: Sequence[PlacedCard]) -> SolverAnswer | None:
    """start and end for the instruction in this scene; None if it cannot tell."""
    return analyse(instruction, cards).answer
