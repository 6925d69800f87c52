"""The cards world: scenes of 1..20 playing cards in the board frame and structured intents.

An intent says which card ("the red seven", "the leftmost card in the top row", ...) and what to
do with it: select it, or move it to a target (a relation to an anchor card with a distance,
between two anchors, an absolute place on the table, or a step from where it is). `label()`
turns an intent into the exact start and end points; `describe()` lists every description that
picks a card out uniquely, with margins so that no description rests on a near tie. Text is made
elsewhere (cards_phrases.py); the conventions are written down in CARDS_WORLD.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..cards import RED_SUITS, SUITS, ALL_CODES, parse_code
from .scenes import PlacedCard

PITCH = 1.0 / 6.0  # one card pitch in board units, in x (width + gap) and in y (height + gap)
SCENE_LIMIT = 0.9  # card centres and targets lie in [-0.9, 0.9] on both axes
SEPARATION = PITCH - 1e-3  # two cards overlap when both |dx| and |dy| are below this
MOVE_MIN = 0.05  # a move must change x or y by at least the TA tolerance
MARGIN_EXTREME = 0.4 * PITCH  # "leftmost": the runner-up must be this much less far left
MARGIN_NEAREST = 0.3 * PITCH  # "nearest": the runner-up must be this much farther away
ROW_SAME, ROW_NEW = 0.25 * PITCH, 0.75 * PITCH  # rows are clear when every y gap is <= SAME or >= NEW
ADJ_ALONG = (0.5 * PITCH, 1.6 * PITCH)  # "the card just above X": along-axis offset range ...
ADJ_CROSS = 0.3 * PITCH  # ... its cross-axis offset below this, and no other card near that strip

PLACES: dict[str, tuple[float, float]] = {
    "center": (0.0, 0.0),
    "top_left": (-0.75, 0.75), "top_right": (0.75, 0.75),
    "bottom_left": (-0.75, -0.75), "bottom_right": (0.75, -0.75),
    "top_edge": (0.0, 0.75), "bottom_edge": (0.0, -0.75),
    "left_edge": (-0.75, 0.0), "right_edge": (0.75, 0.0),
}
CORNERS = ("top_left", "top_right", "bottom_left", "bottom_right")
DIRECTIONS: dict[str, tuple[int, int]] = {
    "left": (-1, 0), "right": (1, 0), "above": (0, 1), "below": (0, -1),
    "above_left": (-1, 1), "above_right": (1, 1), "below_left": (-1, -1), "below_right": (1, -1),
}
CARDINAL = ("left", "right", "above", "below")
EXTREME_SIDES = ("left", "right", "top", "bottom")
SIMPLE_KINDS = ("rank", "code", "rank_colour", "suit", "colour")  # descriptions needing no geometry
ANCHOR_KINDS = SIMPLE_KINDS + ("extreme", "rank_extreme")


@dataclass(frozen=True)
class Ref:
    """A description of one card. Fields unused by a kind stay None."""
    kind: str  # rank | code | rank_colour | suit | colour | extreme | rank_extreme | row_ordinal | nearest |
    #            adjacent | corner
    rank: str | None = None  # "A", "2".."10", "J", "Q", "K"
    suit: str | None = None  # "c" "d" "h" "s"
    colour: str | None = None  # "red" | "black"
    side: str | None = None  # extreme: left/right/top/bottom; row_ordinal: counted from left/right;
    #                          adjacent: left/right/above/below of the anchor; corner: top_left...
    row: str | None = None  # row_ordinal: "top" | "bottom"
    ordinal: int | None = None  # row_ordinal: 1 = first
    anchor: "Ref | None" = None  # nearest / adjacent: the card it is relative to


@dataclass(frozen=True)
class Target:
    kind: str  # rel | self | between | place
    direction: str | None = None  # a DIRECTIONS key (rel, self)
    distance: float = 1.0  # pitches (rel, self); diagonals are always one pitch in x and in y
    anchor: Ref | None = None  # rel, between
    anchor2: Ref | None = None  # between
    place: str | None = None  # a PLACES key
    style: str = "plain"  # rel: plain | touch ("next to X on the left") | lineup ("line up ... squarely above")


@dataclass(frozen=True)
class Intent:
    card: Ref
    target: Target | None  # None: select the card only


# ---------------------------------------------------------------- scene facts


def colour_of(suit: str) -> str:
    return "red" if suit in RED_SUITS else "black"


def overlaps(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return abs(a[0] - b[0]) < SEPARATION and abs(a[1] - b[1]) < SEPARATION


def rows_of(cards: tuple[PlacedCard, ...]) -> list[list[int]] | None:
    """Card indices per row, top row first, each row left to right; None when rows are unclear."""
    order = sorted(range(len(cards)), key=lambda i: -cards[i].y_board)
    rows: list[list[int]] = [[order[0]]] if order else []
    for prev, i in zip(order, order[1:]):
        gap = cards[prev].y_board - cards[i].y_board
        if ROW_SAME < gap < ROW_NEW:
            return None
        if gap >= ROW_NEW:
            rows.append([i])
        else:
            rows[-1].append(i)
    for r in rows:
        if cards[r[0]].y_board - min(cards[i].y_board for i in r) > ROW_SAME:
            return None  # a slanted line of cards is not a row
        r.sort(key=lambda i: cards[i].x_board)
    return rows


def _axis_value(card: PlacedCard, side: str) -> float:
    """Larger is further towards `side`."""
    return {"left": -card.x_board, "right": card.x_board, "top": card.y_board, "bottom": -card.y_board}[side]


def _extreme(cards, candidates: list[int], side: str) -> tuple[int, ...]:
    if not candidates:
        return ()
    ranked = sorted(candidates, key=lambda i: -_axis_value(cards[i], side))
    best = _axis_value(cards[ranked[0]], side)
    return tuple(i for i in ranked if best - _axis_value(cards[i], side) < MARGIN_EXTREME)


def _nearest(cards, point: tuple[float, float], exclude: int | None) -> tuple[int, ...]:
    d = sorted((math.dist(point, c.position_board), i) for i, c in enumerate(cards) if i != exclude)
    if not d:
        return ()
    return tuple(i for dist, i in d if dist - d[0][0] < MARGIN_NEAREST)


def _adjacent(cards, a: int, side: str) -> tuple[int, ...]:
    dx, dy = DIRECTIONS[side]
    hits, near = [], []
    for i, c in enumerate(cards):
        if i == a:
            continue
        ox, oy = c.x_board - cards[a].x_board, c.y_board - cards[a].y_board
        along, cross = (ox * dx, abs(oy)) if dx else (oy * dy, abs(ox))
        if ADJ_ALONG[0] <= along <= ADJ_ALONG[1] and cross < ADJ_CROSS:
            hits.append(i)
        elif 0 < along <= ADJ_ALONG[1] + 0.5 * PITCH and cross < 0.7 * PITCH:
            near.append(i)  # a card that a looser reading of "just above" could also mean
    return tuple(hits + near) if hits else ()


# (rank, suit, colour) of every code, so that resolving a description parses no strings
_FACTS = {code: (parse_code(code).rank, parse_code(code).suit, colour_of(parse_code(code).suit)) for code in ALL_CODES}


def resolve(ref: Ref, cards: tuple[PlacedCard, ...]) -> tuple[int, ...]:
    """Indices of the cards the description could mean; exactly one when it is unambiguous."""
    facts = [_FACTS[c.code] for c in cards]  # (rank, suit, colour) per card
    every = list(range(len(cards)))
    k = ref.kind
    if k == "rank":
        return tuple(i for i in every if facts[i][0] == ref.rank)
    if k == "code":
        return tuple(i for i in every if facts[i][0] == ref.rank and facts[i][1] == ref.suit)
    if k == "rank_colour":
        return tuple(i for i in every if facts[i][0] == ref.rank and facts[i][2] == ref.colour)
    if k == "suit":
        return tuple(i for i in every if facts[i][1] == ref.suit)
    if k == "colour":
        return tuple(i for i in every if facts[i][2] == ref.colour)
    if k == "extreme":
        return _extreme(cards, every, ref.side)
    if k == "rank_extreme":
        return _extreme(cards, [i for i in every if facts[i][0] == ref.rank], ref.side)
    if k == "row_ordinal":
        rows = rows_of(cards)
        if rows is None or len(rows) < 2:
            return ()  # no clear top and bottom row: the description fits no card
        row = rows[0] if ref.row == "top" else rows[-1]
        row = row if ref.side == "left" else row[::-1]
        return (row[ref.ordinal - 1],) if ref.ordinal <= len(row) else ()
    if k == "corner":
        return _nearest(cards, PLACES[ref.side], None)
    anchors = resolve(ref.anchor, cards)
    if len(anchors) != 1:
        return tuple(every)  # an ambiguous anchor makes the whole description ambiguous
    if k == "nearest":
        return _nearest(cards, cards[anchors[0]].position_board, anchors[0])
    if k == "adjacent":
        return _adjacent(cards, anchors[0], ref.side)
    raise ValueError(f"unknown description kind {k!r}")


def unique(ref: Ref, cards) -> int | None:
    found = resolve(ref, cards)
    return found[0] if len(found) == 1 else None


# ---------------------------------------------------------------- labels


def target_point(target: Target, cards: tuple[PlacedCard, ...], moved: int) -> tuple[float, float]:
    """The end point of a move, board units."""
    if target.kind == "place":
        return PLACES[target.place]
    if target.kind == "between":
        a = cards[unique(target.anchor, cards)].position_board
        b = cards[unique(target.anchor2, cards)].position_board
        return ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
    origin = cards[moved] if target.kind == "self" else cards[unique(target.anchor, cards)]
    dx, dy = DIRECTIONS[target.direction]
    return (origin.x_board + dx * target.distance * PITCH, origin.y_board + dy * target.distance * PITCH)


def anchor_points(target: Target, cards: tuple[PlacedCard, ...], moved: int) -> tuple[tuple[float, float], ...]:
    """The two points target_point's end is read from, as the anchor end reads them (mean + a
    step): the anchor card twice, the two cards of "between", the moved card twice for a move of its
    own, the table's centre twice for a place on the table."""
    if target.kind == "place":
        return ((0.0, 0.0),) * 2
    if target.kind == "between":
        return (cards[unique(target.anchor, cards)].position_board, cards[unique(target.anchor2, cards)].position_board)
    origin = cards[moved] if target.kind == "self" else cards[unique(target.anchor, cards)]
    return (origin.position_board,) * 2


def label(intent: Intent, cards) -> tuple[tuple[float, float], tuple[float, float] | None]:
    """(start, end) in board units; end is None for a selection."""
    moved = unique(intent.card, cards)
    if moved is None:
        raise ValueError(f"{intent.card} does not pick out one card")
    start = cards[moved].position_board
    return start, (None if intent.target is None else target_point(intent.target, cards, moved))


def target_ok(end: tuple[float, float], cards, moved: int) -> bool:
    """On the board, not on another card, and a real move."""
    start = cards[moved].position_board
    return (abs(end[0]) <= SCENE_LIMIT + 1e-9 and abs(end[1]) <= SCENE_LIMIT + 1e-9
            and not any(overlaps(end, c.position_board) for i, c in enumerate(cards) if i != moved)
            and max(abs(end[0] - start[0]), abs(end[1] - start[1])) >= MOVE_MIN)


# ---------------------------------------------------------------- scene sampling


def _sample_codes(rng: np.random.Generator, n: int) -> list[str]:
    """n distinct cards; half the scenes draw from few ranks so that ranks repeat across suits."""
    if rng.random() < 0.5 and n <= 13:
        ranks = rng.choice(13, size=n, replace=False)
        return [ALL_CODES[r * 4 + rng.integers(4)] for r in ranks]
    n_ranks = int(rng.integers(max(1, math.ceil(n / 4)), 14))
    ranks = rng.choice(13, size=n_ranks, replace=False)
    pool = [r * 4 + s for r in ranks for s in range(len(SUITS))]
    return [ALL_CODES[k] for k in rng.choice(pool, size=n, replace=False)]


def _grid_positions(rng, n: int) -> list[tuple[float, float]] | None:
    step = [float(rng.choice([1.0, 1.2, 1.5, 2.0])) * PITCH for _ in range(2)]  # x, y spacing
    jitter = [0.0 if s == PITCH else min(0.08 * PITCH, (s - PITCH) / 2 - 0.002) for s in step]
    span = 2 * SCENE_LIMIT
    max_cols, max_rows = int(span // step[0]) + 1, int(span // step[1]) + 1
    n_rows = int(rng.integers(1, min(6, n, max_rows) + 1))
    n_cols = min(max_cols, math.ceil(n / n_rows) + int(rng.integers(0, 3)))
    if n_rows * n_cols < n:
        return None
    w, h = (n_cols - 1) * step[0], (n_rows - 1) * step[1]
    if w > span - 2 * jitter[0] or h > span - 2 * jitter[1]:
        return None
    x0 = rng.uniform(-SCENE_LIMIT + jitter[0], SCENE_LIMIT - jitter[0] - w)
    y0 = rng.uniform(-SCENE_LIMIT + jitter[1], SCENE_LIMIT - jitter[1] - h)
    cells = rng.choice(n_rows * n_cols, size=n, replace=False)
    return [(x0 + (c % n_cols) * step[0] + rng.uniform(-jitter[0], jitter[0]),
             y0 + (c // n_cols) * step[1] + rng.uniform(-jitter[1], jitter[1])) for c in cells]


def _scatter_positions(rng, n: int, lattice: bool) -> list[tuple[float, float]] | None:
    offset = rng.uniform(-PITCH / 2, PITCH / 2, size=2)
    if lattice:  # Blocks-like: distinct cells of a pitch lattice, no jitter
        ks = np.arange(-5, 6)
        xs, ys = offset[0] + PITCH * ks, offset[1] + PITCH * ks  # (11,) each
        cells = [(float(x), float(y)) for x in xs for y in ys if abs(x) <= SCENE_LIMIT and abs(y) <= SCENE_LIMIT]
        return [cells[k] for k in rng.choice(len(cells), size=n, replace=False)] if len(cells) >= n else None
    points: list[tuple[float, float]] = []
    for _ in range(10 * n):
        for x, y in rng.uniform(-SCENE_LIMIT, SCENE_LIMIT, size=(64, 2)).tolist():  # a batch of candidates
            if not any(abs(x - q[0]) < 1.05 * PITCH and abs(y - q[1]) < 1.05 * PITCH for q in points):
                points.append((x, y))
                if len(points) == n:
                    return points
    return None


def sample_scene(rng: np.random.Generator, n_cards: int | None = None) -> tuple[PlacedCard, ...]:
    """A scene of 1..20 non-overlapping cards inside [-0.9, 0.9], positions rounded to 1e-4."""
    n = n_cards or int(rng.choice(np.arange(1, 21), p=_N_WEIGHTS))
    while True:
        layout = rng.random()
        pts = _grid_positions(rng, n) if layout < 0.55 else _scatter_positions(rng, n, lattice=layout < 0.7)
        if pts is None:
            continue
        pts = [(round(float(x), 4), round(float(y), 4)) for x, y in pts]
        if all(abs(x) <= SCENE_LIMIT and abs(y) <= SCENE_LIMIT for x, y in pts) and not _any_overlap(pts):
            return tuple(PlacedCard(code, x, y) for code, (x, y) in zip(_sample_codes(rng, n), pts))


def _any_overlap(pts: list[tuple[float, float]]) -> bool:
    p = np.array(pts)  # (n, 2)
    d = np.abs(p[:, None, :] - p[None, :, :]) < SEPARATION  # (n, n, 2)
    both = d[..., 0] & d[..., 1]  # (n, n)
    np.fill_diagonal(both, False)
    return bool(both.any())


_N_WEIGHTS = np.array([1, 1, 2] + [4] * 17, dtype=float)
_N_WEIGHTS /= _N_WEIGHTS.sum()
