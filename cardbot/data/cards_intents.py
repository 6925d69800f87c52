"""Sampling intents in a cards-world scene: unique descriptions of cards and valid targets.

Every description returned by `describe` resolves to exactly its card (cards_world.resolve, with
its margins); every target is on the board, off every other card and a real move. Whatever
cannot be made valid is resampled, never emitted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .cards_world import (_FACTS, ADJ_ALONG, ADJ_CROSS, CARDINAL, CORNERS, DIRECTIONS, EXTREME_SIDES,
                          MARGIN_EXTREME, MARGIN_NEAREST, PITCH, PLACES, Intent, Ref, Target, resolve, rows_of,
                          target_ok, target_point)
from .scenes import PlacedCard

# how often each kind of description is used for the card to move (when it applies)
CARD_KIND_WEIGHTS = {"rank": 5, "code": 3, "rank_colour": 2.5, "suit": 0.8, "colour": 0.8, "extreme": 2,
                     "rank_extreme": 2, "row_ordinal": 2.5, "nearest": 1.5, "adjacent": 1.5, "corner": 0.8}
ANCHOR_KIND_WEIGHTS = {"rank": 5, "code": 3, "rank_colour": 2, "suit": 0.6, "colour": 0.6, "extreme": 1,
                       "rank_extreme": 1}
TARGET_WEIGHTS = {"select": 0.18, "rel": 0.44, "self": 0.12, "between": 0.12, "place": 0.14}
REL_DISTANCES = ((1.0, 0.55), (1.5, 0.12), (2.0, 0.18), (2.5, 0.05), (3.0, 0.10))
SELF_DISTANCES = ((0.5, 0.08), (1.0, 0.40), (1.5, 0.10), (2.0, 0.27), (3.0, 0.15))


@dataclass(frozen=True)
class _SceneIndex:
    """What `describe` needs about a scene, computed once per scene."""
    facts: tuple[tuple[str, str, str], ...]  # (rank, suit, colour) per card
    counts: dict  # ("rank", r) / ("rank_colour", r, colour) / ("suit", s) / ("colour", colour) -> n
    winners: dict  # (kind, side[, rank]) -> the one card a superlative picks, for the clear ones
    rows: list[list[int]] | None
    nearest: dict  # anchor -> the one card clearly nearest to it
    adjacent: dict  # (anchor, side) -> the one card just beside it on that side
    pointing: dict  # card -> [(anchor, nearest to it?, [sides it is just beside])], anchors in order
    described: dict = field(default_factory=dict)  # (card, kinds) -> describe() result, filled lazily


_LAST: list = [None, None]  # (cards, index) of the last scene: intents for one scene come in a row


def _index(cards: tuple[PlacedCard, ...]) -> _SceneIndex:
    if _LAST[0] is not cards:
        _LAST[:] = [cards, _build_index(cards)]
    return _LAST[1]


def _build_index(cards: tuple[PlacedCard, ...]) -> _SceneIndex:
    facts = tuple(_FACTS[c.code] for c in cards)
    counts: dict = {}
    for r, s, col in facts:
        for key in (("rank", r), ("rank_colour", r, col), ("suit", s), ("colour", col)):
            counts[key] = counts.get(key, 0) + 1
    winners = _winners(cards, facts, counts)
    nearest, adjacent = _geometry(cards)
    by_card: dict[int, dict[int, list]] = {}
    for a, i in nearest.items():
        by_card.setdefault(i, {}).setdefault(a, [False, []])[0] = True
    for (a, side), i in adjacent.items():
        by_card.setdefault(i, {}).setdefault(a, [False, []])[1].append(side)
    pointing = {i: [(a, near, sorted(sides, key=CARDINAL.index)) for a, (near, sides) in sorted(anchors.items())]
                for i, anchors in by_card.items()}
    rows = rows_of(cards) if len(cards) >= 3 else None
    return _SceneIndex(facts, counts, winners, rows, nearest, adjacent, pointing)


def _winners(cards, facts, counts) -> dict:
    """(kind, side[, rank]) -> the cards each superlative can mean (the rules and arithmetic of cards_world)."""
    xs, ys = [c.x_board for c in cards], [c.y_board for c in cards]
    toward = {"left": [-x for x in xs], "right": xs, "top": ys, "bottom": [-y for y in ys]}
    every = range(len(cards))
    repeated = {f[0] for f in facts if counts[("rank", f[0])] >= 2}
    of_rank = {r: [i for i in every if facts[i][0] == r] for r in repeated}
    out: dict = {}

    def group(values, members, margin: float) -> tuple[int, ...]:
        best = max(values[i] for i in members)
        return tuple(i for i in members if best - values[i] < margin)
    for side in EXTREME_SIDES:
        out[("extreme", side)] = group(toward[side], every, MARGIN_EXTREME)
        for r, members in of_rank.items():
            out[("rank_extreme", side, r)] = group(toward[side], members, MARGIN_EXTREME)
    for corner in CORNERS:
        closeness = [-math.dist(PLACES[corner], c.position_board) for c in cards]
        out[("corner", corner)] = group(closeness, every, MARGIN_NEAREST)
    return out


def _geometry(cards: tuple[PlacedCard, ...]) -> tuple[dict, dict]:
    """Vectorised `nearest` and `adjacent` winners for every anchor (same rules as cards_world)."""
    p = np.array([c.position_board for c in cards])  # (n, 2)
    n = len(cards)
    off = p[None, :, :] - p[:, None, :]  # (n, n, 2): off[a, c] = card c - anchor a
    other = ~np.eye(n, dtype=bool)  # (n, n)
    dist = np.array([[math.dist(a.position_board, c.position_board) if i != j else np.inf  # (n, n), as resolve()
                      for j, c in enumerate(cards)] for i, a in enumerate(cards)])
    nearest = {}
    if n >= 2:
        best = dist.min(axis=1, keepdims=True)  # (n, 1)
        close = (dist - best < MARGIN_NEAREST) & other  # (n, n)
        for a in np.flatnonzero(close.sum(axis=1) == 1):
            nearest[int(a)] = int(np.flatnonzero(close[a])[0])
    adjacent = {}
    for side in CARDINAL:
        dx, dy = DIRECTIONS[side]
        along = off[..., 0] * dx if dx else off[..., 1] * dy  # (n, n)
        cross = np.abs(off[..., 1]) if dx else np.abs(off[..., 0])  # (n, n)
        hits = (along >= ADJ_ALONG[0]) & (along <= ADJ_ALONG[1]) & (cross < ADJ_CROSS) & other
        near = ~hits & (along > 0) & (along <= ADJ_ALONG[1] + 0.5 * PITCH) & (cross < 0.7 * PITCH) & other
        for a in np.flatnonzero((hits.sum(axis=1) == 1) & (near.sum(axis=1) == 0)):
            adjacent[(int(a), side)] = int(np.flatnonzero(hits[a])[0])
    return nearest, adjacent


def _simple(ix: _SceneIndex, a: int) -> list[Ref]:
    r, s, col = ix.facts[a]
    out = [Ref("code", rank=r, suit=s)]
    if ix.counts[("rank", r)] == 1:
        out.append(Ref("rank", rank=r))
    if ix.counts[("rank_colour", r, col)] == 1:
        out.append(Ref("rank_colour", rank=r, colour=col))
    return out


def describe(cards: tuple[PlacedCard, ...], i: int, kinds=tuple(CARD_KIND_WEIGHTS)) -> list[Ref]:
    """Every description of card i, of the given kinds, that picks out card i alone."""
    ix = _index(cards)
    key = (i, kinds)
    if key not in ix.described:
        ix.described[key] = _describe(cards, ix, i, kinds)
    return ix.described[key]


def _describe(cards, ix: _SceneIndex, i: int, kinds) -> list[Ref]:
    r, s, col = ix.facts[i]
    out = [ref for ref in _simple(ix, i)]
    if len(cards) >= 2:
        if ix.counts[("suit", s)] == 1:
            out.append(Ref("suit", suit=s))
        if ix.counts[("colour", col)] == 1:
            out.append(Ref("colour", colour=col))
        for side in EXTREME_SIDES:
            if ix.winners[("extreme", side)] == (i,):
                out.append(Ref("extreme", side=side))
            if ix.winners.get(("rank_extreme", side, r)) == (i,):
                out.append(Ref("rank_extreme", rank=r, side=side))
        for corner in CORNERS:
            if ix.winners[("corner", corner)] == (i,):
                out.append(Ref("corner", side=corner))
    if ix.rows and len(ix.rows) >= 2:
        for name, row in (("top", ix.rows[0]), ("bottom", ix.rows[-1])):
            if i in row and len(row) >= 2:
                pos = row.index(i)
                for side, ordinal in (("left", pos + 1), ("right", len(row) - pos)):
                    if ordinal <= 4:
                        out.append(Ref("row_ordinal", side=side, row=name, ordinal=ordinal))
    for a, near_me, sides in ix.pointing.get(i, ()):
        simple = _simple(ix, a)
        anchor = simple[(a * 7919 + i) % len(simple)]  # a fixed choice of the anchor's wording
        if near_me:
            out.append(Ref("nearest", anchor=anchor))
        out.extend(Ref("adjacent", side=side, anchor=anchor) for side in sides)
    return [ref for ref in out if ref.kind in kinds]


def _weighted_index(rng: np.random.Generator, weights: list[float]) -> int:
    """An index drawn with probability proportional to its weight (one uniform draw)."""
    u, acc = rng.random() * sum(weights), 0.0
    for k, w in enumerate(weights):
        acc += w
        if u < acc:
            return k
    return len(weights) - 1


def _pick_weighted(rng: np.random.Generator, refs: list[Ref], weights: dict[str, float]) -> Ref | None:
    if not refs:
        return None
    return refs[_weighted_index(rng, [weights[r.kind] for r in refs])]


def pick_ref(rng, cards, i: int, anchor: bool = False) -> Ref | None:
    """One unique description of card i (anchors use the geometry-free kinds and extremes)."""
    weights = ANCHOR_KIND_WEIGHTS if anchor else CARD_KIND_WEIGHTS
    refs = describe(cards, i, tuple(weights))
    # rebalance so that each kind, not each variant, has its weight
    per_kind: dict[str, int] = {}
    for r in refs:
        per_kind[r.kind] = per_kind.get(r.kind, 0) + 1
    w = {k: weights[k] / n for k, n in per_kind.items()}
    ref = _pick_weighted(rng, refs, w)
    if ref is not None and resolve(ref, cards) != (i,):  # describe() and resolve() must agree
        raise AssertionError(f"description {ref} of card {i} is not unique in {cards}")
    return ref


def _choose(rng, pairs):
    values, p = zip(*pairs)
    return values[_weighted_index(rng, list(p))]


DIAGONAL = tuple(d for d in DIRECTIONS if d not in CARDINAL)


def _any(rng, seq):
    return seq[int(rng.integers(len(seq)))]


def _sample_target(rng, cards, moved: int, kind: str) -> Target | None:
    others = [j for j in range(len(cards)) if j != moved]
    if kind == "place":
        return Target("place", place=_any(rng, tuple(PLACES)))
    if kind == "self":
        return Target("self", direction=_any(rng, CARDINAL), distance=_choose(rng, SELF_DISTANCES))
    if not others:
        return None
    if kind == "between":
        if len(others) < 2:
            return None
        a = _any(rng, others)
        b = _any(rng, [j for j in others if j != a])
        ra, rb = pick_ref(rng, cards, a, anchor=True), pick_ref(rng, cards, b, anchor=True)
        return None if ra is None or rb is None else Target("between", anchor=ra, anchor2=rb)
    a = _any(rng, others)
    ra = pick_ref(rng, cards, a, anchor=True)
    if ra is None:
        return None
    if rng.random() < 0.25:
        direction = _any(rng, DIAGONAL)
        return Target("rel", direction=direction, distance=1.0, anchor=ra)
    direction = _any(rng, CARDINAL)
    distance = _choose(rng, REL_DISTANCES)
    style = "plain" if distance != 1.0 else _choose(rng, (("plain", 0.6), ("touch", 0.25), ("lineup", 0.15)))
    return Target("rel", direction=direction, distance=distance, anchor=ra, style=style)


def sample_intent(rng: np.random.Generator, cards: tuple[PlacedCard, ...], tries: int = 40) -> Intent | None:
    """A valid intent for this scene, or None when none was found in `tries` attempts."""
    for _ in range(tries):
        moved = int(rng.integers(len(cards)))
        ref = pick_ref(rng, cards, moved)
        if ref is None:
            continue
        kind = _choose(rng, TARGET_WEIGHTS.items())
        if kind == "select":
            return Intent(ref, None)
        target = _sample_target(rng, cards, moved, kind)
        if target is None:
            continue
        if target.anchor is not None and moved in (resolve(target.anchor, cards)
                                                     + (resolve(target.anchor2, cards) if target.anchor2 else ())):
            continue  # the card cannot be its own anchor
        if target_ok(target_point(target, cards, moved), cards, moved):
            return Intent(ref, target)
    return None
