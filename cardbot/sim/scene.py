"""What lies on the virtual table: cards, the table surface, light, shadows, glare, distractors.

All positions are in the table frame (mm, x to the image's right, y to the image's top, origin
at the workspace centre); angles are counter-clockwise as seen from above.
"""

from __future__ import annotations

import math
from functools import lru_cache
from dataclasses import dataclass, field, replace

import numpy as np

from cardbot.cards import parse_code
from cardbot.errors import CardbotError
from cardbot.sim.card_face import FaceStyle
from cardbot.sim.textures import TableStyle

DISTRACTOR_KINDS = ("coin", "pen", "die", "note", "eraser")


class SceneError(CardbotError):
    """A scene is impossible (bad card code, unknown card, bad style value)."""

    exit_code = 2


@dataclass(frozen=True)
class CardPlacement:
    code: str  # "10h", see cardbot.cards; normalised on construction ("th" -> "10h")
    center_mm: tuple[float, float]  # table frame
    angle_deg: float = 0.0  # counter-clockwise (seen from above, in the image) from upright

    def __post_init__(self) -> None:
        try:
            code = parse_code(self.code).code
        except ValueError as exc:
            raise SceneError(str(exc)) from None
        object.__setattr__(self, "code", code)
        object.__setattr__(self, "center_mm", (float(self.center_mm[0]), float(self.center_mm[1])))
        object.__setattr__(self, "angle_deg", float(self.angle_deg))


@dataclass(frozen=True)
class Lighting:
    brightness: float = 1.0  # overall exposure gain
    tint_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)  # white balance gains
    gradient: tuple[float, float] = (0.0, 0.0)  # relative gain change per 100 mm along table x and y
    vignette: float = 0.0  # relative darkening at the image corners
    # a large soft shadow over part of the table (a person, a lamp's arm): the half-plane beyond
    # offset_mm along direction_deg is darkened by strength, with a penumbra softness_mm wide
    occluder: tuple[float, float, float, float] = (0.0, 0.0, 60.0, 0.0)  # (direction_deg, offset_mm, softness_mm, strength)


@dataclass(frozen=True)
class ShadowStyle:
    direction_deg: float = 300.0  # where shadows fall, table frame, counter-clockwise from +x
    length_per_mm: float = 0.0  # shadow offset per mm of an object's height (0 = no shadows)
    softness_mm: float = 1.0  # blur (Gaussian std) of a shadow's edge
    strength: float = 0.35  # darkening under a shadow, 0..1


@dataclass(frozen=True)
class GlareSpot:
    center_mm: tuple[float, float]
    radius_mm: float  # Gaussian std of the highlight
    strength: float  # peak brightening on glossy card (0..1 of full white); the table gets less


@dataclass(frozen=True)
class Distractor:
    kind: str  # one of DISTRACTOR_KINDS
    center_mm: tuple[float, float]
    angle_deg: float = 0.0
    size_mm: tuple[float, float] = (20.0, 20.0)  # coin: diameter; pen: length x width; die/note/eraser: w x h
    color_bgr: tuple[int, int, int] = (60, 140, 190)
    value: int = 0  # the die's top face (1..6)

    def __post_init__(self) -> None:
        if self.kind not in DISTRACTOR_KINDS:
            raise SceneError(f"unknown distractor {self.kind!r}; use one of {', '.join(DISTRACTOR_KINDS)}")

    @property
    def height_mm(self) -> float:
        return {"coin": 2.0, "pen": self.size_mm[1], "die": self.size_mm[0], "note": 0.3, "eraser": 8.0}[self.kind]

    def radius_mm(self) -> float:
        """Radius of a circle around the object (for keeping it clear of cards)."""
        return 0.5 * math.hypot(*self.size_mm)


@dataclass(frozen=True)
class Scene:
    cards: tuple[CardPlacement, ...]  # z-order: later cards lie on top of earlier ones
    card_size_mm: tuple[float, float] = (63.0, 88.0)  # width, height
    table: TableStyle = TableStyle()
    lighting: Lighting = Lighting()
    shadow: ShadowStyle = ShadowStyle()
    glare: tuple[GlareSpot, ...] = ()
    distractors: tuple[Distractor, ...] = ()  # always lie on the table, under every card
    deck: FaceStyle = FaceStyle()  # face style of every card ...
    card_styles: tuple[tuple[str, FaceStyle], ...] = ()  # ... unless a code has its own here
    card_lift_mm: float = 1.2  # how far a card's edge stands off the table (curl), for its shadow
    card_curl: float = 0.0  # typical change of light across a card from its bend (0.04 = 4 % per half card)
    card_edge_shade: float = 0.0  # darkening of the thin grey cut edge just inside each card's outline
    seed: int = 0  # the seed it was drawn from (informational)
    meta: tuple[tuple[str, str], ...] = field(default=(), compare=False)  # e.g. (("layout", "grid"),)

    def __post_init__(self) -> None:
        object.__setattr__(self, "cards", tuple(self.cards))
        w, h = self.card_size_mm
        if not (10.0 <= w <= 200.0 and 10.0 <= h <= 200.0):
            raise SceneError(f"card size {w} x {h} mm is out of range; use 10..200 mm per side")

    @property
    def codes(self) -> tuple[str, ...]:
        return tuple(c.code for c in self.cards)

    def style_of(self, code: str) -> FaceStyle:
        for c, style in self.card_styles:
            if c == code:
                return style
        return self.deck

    def placement(self, code: str) -> CardPlacement:
        """The top-most card with this code."""
        norm = _norm(code)
        for card in reversed(self.cards):
            if card.code == norm:
                return card
        raise SceneError(f"card {norm} is not on the table (cards: {', '.join(self.codes) or 'none'})")

    def moved(self, code: str, center_mm: tuple[float, float], angle_deg: float) -> "Scene":
        """The card lifted and put down on top of the others (the top-most one if duplicated)."""
        norm = _norm(code)
        idx = max((i for i, c in enumerate(self.cards) if c.code == norm), default=None)
        if idx is None:
            raise SceneError(f"card {norm} is not on the table (cards: {', '.join(self.codes) or 'none'})")
        rest = self.cards[:idx] + self.cards[idx + 1 :]
        return replace(self, cards=rest + (CardPlacement(norm, center_mm, angle_deg),))

    def with_cards(self, cards) -> "Scene":
        return replace(self, cards=tuple(cards))


def _norm(code: str) -> str:
    try:
        return parse_code(code).code
    except ValueError as exc:
        raise SceneError(str(exc)) from None


def rotation(angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])  # (2, 2)


def card_corners_mm(card: CardPlacement, size_mm: tuple[float, float]) -> np.ndarray:
    """(4, 2) TL, TR, BR, BL of the upright card's face, rotated into place, table mm."""
    w, h = size_mm[0] / 2, size_mm[1] / 2
    local = np.array([[-w, h], [w, h], [w, -h], [-w, -h]])  # (4, 2), y up
    return local @ rotation(card.angle_deg).T + card.center_mm


def card_local_to_table(card: CardPlacement, local_mm: np.ndarray) -> np.ndarray:
    """(N, 2) points in the card's own frame (centre origin, x right, y up) -> table mm."""
    return np.asarray(local_mm) @ rotation(card.angle_deg).T + card.center_mm


def inside_card(card: CardPlacement, size_mm, points_mm: np.ndarray, radius_mm: float) -> np.ndarray:
    """(N,) bool: which table points lie on the card's rounded-rectangle face."""
    d = (np.asarray(points_mm) - card.center_mm) @ rotation(card.angle_deg)  # (N, 2) card frame
    hw, hh = size_mm[0] / 2, size_mm[1] / 2
    ax, ay = np.abs(d[:, 0]), np.abs(d[:, 1])
    inside = (ax <= hw) & (ay <= hh)
    cx, cy = np.maximum(ax - (hw - radius_mm), 0), np.maximum(ay - (hh - radius_mm), 0)
    return inside & (cx * cx + cy * cy <= radius_mm * radius_mm)


@lru_cache(maxsize=64)
def rounded_outline_local(size_mm: tuple[float, float], radius_mm: float, step_mm: float = 1.0) -> np.ndarray:
    """(M, 2) points along a card's rounded outline in its own frame (centre origin, y up)."""
    hw, hh, r = size_mm[0] / 2, size_mm[1] / 2, radius_mm
    pts = []
    for (sx, sy), a0 in (((1, 1), 0), ((-1, 1), 90), ((-1, -1), 180), ((1, -1), 270)):
        c = np.array([sx * (hw - r), sy * (hh - r)])
        arc = np.radians(a0 + np.linspace(0, 90, 7))
        pts.append(c + r * np.c_[np.cos(arc), np.sin(arc)])
    ring = np.vstack(pts)
    out = []
    for a, b in zip(ring, np.roll(ring, -1, axis=0)):  # densify the straight parts
        n = max(1, int(np.linalg.norm(b - a) / step_mm))
        out.append(a + (b - a) * np.linspace(0, 1, n, endpoint=False)[:, None])
    pts = np.vstack(out)
    pts.setflags(write=False)
    return pts
