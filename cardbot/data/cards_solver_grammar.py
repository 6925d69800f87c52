"""The solver's grammar: descriptions of cards, targets and sentence frames, over normalised words.

`parse(text)` gives a Reading (which card, and where to, or None for a selection) or None.
Every parser yields its readings longest first; a sentence is read the first way that uses
all its words.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

from ..cards import parse_code
from .cards_solver_words import (COLOURS, COMPASS, DOWN, FACE_WORDS, GERUND, LEFT, MOVE_VERBS, NUMBER_WORDS, ORDINAL,
                                 PLACE_GLUE, PLURALS, REL_GLUE, RIGHT, SELECT_VERBS, SUIT_WORD, SUITS_WORD,
                                 SUPERLATIVE, UNIT_TAILS, UNITS, UP, normalise, strip_politeness)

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
    while _at(t, i) in ("sitting", "just", "directly", "immediately") or (_at(t, i) == "right"
                                                                          and _at(t, i + 1) != "of"):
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
    if w in ("left", "right", "upper", "lower") and _is(t, j + 1, "one", "of", "the", "two") \
            and _at(t, j + 5) in PLURALS:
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
                 ("so", "it", "is"), ("so", "that", "its"), ("so", "its"), ("should", "go"), ("should", "be"), ("needs", "to", "go"),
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
    for k in range(1, len(t)):  # the anchor comes after some relation words
        for a, j in _refs(t, k, nested=True):
            rel = _relation(t[:k] + t[j:])
            if rel:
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


_SELECT = Goal("select")  # "nothing after the card" while reading; a Reading holds None instead


def _after_ref(t: list[str], i: int, rest_ok) -> Iterator[tuple[Desc, Goal]]:
    for d, j in _refs(t, i):
        got = rest_ok(t[j:])
        if got is not None:
            yield d, got


def _target_or_fail(rest):
    return parse_target(rest) if rest else None


def parse(text: str) -> Reading | None:
    """The instruction's structure, or None when it does not fit the grammar."""
    t = strip_politeness(normalise(text))
    if not t:
        return None
    if _is(t, 0, "i", "want"):
        for d, goal in _after_ref(t, 2, lambda r: _SELECT if not r else parse_target(r)):
            return Reading(d, None if goal is _SELECT else goal)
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
                if not r or (verb == ("pick",) and r == ["up"]):  # "pick up the 7", "pick the 7 up"
                    return _SELECT
                if len(r) >= 3 and r[0] == "and" and GERUND.get(r[1], r[1]) in MOVE_VERBS and r[2] == "it":
                    return parse_target(r[3:])
                return None
            for d, goal in _after_ref(t, len(verb), rest_ok):
                return Reading(d, None if goal is _SELECT else goal)

    def decl(r):  # "the 7 should go ...", "the 7 is the one i want", "the 7 left of the king"
        if r == ["is", "the", "one", "i", "want"]:
            return _SELECT
        return parse_target(r) if r else None
    for d, goal in _after_ref(t, 0, decl):
        return Reading(d, None if goal is _SELECT else goal)
    return None
