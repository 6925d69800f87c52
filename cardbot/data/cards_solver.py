"""A rule-based reader of card instructions: text + scene -> start and end, or nothing.

It parses the sentence itself (its own lexicon, typo repair and grammar; nothing from the
generator but the scene dataclass and card codes) and applies the cards-world conventions
(CARDS_WORLD.md) to the scene. It checks the generator's labels, and the assistant can use it
as a second opinion. `solve()` gives None when the sentence does not parse or does not pick
out one card; `analyse()` also says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from ..cards import parse_code
from .cards_solver_grammar import Desc, parse
from .cards_solver_words import normalise
from .scenes import PlacedCard

__all__ = ["Analysis", "SolverAnswer", "analyse", "candidates", "normalise", "parse", "solve"]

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
