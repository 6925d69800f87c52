"""What the localiser's stages pass between them: a card outline (CardQuad), the working
images of one frame (FrameContext), the thresholds they share, and small tests on outlines."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .quad_fit import poly_area

WORK_LONG_SIDE_PX = 640  # segmentation runs on a frame scaled to this long side (speed)
MIN_AREA_FRAC = 0.0015  # a card covers at least this fraction of the frame
MAX_AREA_FRAC = 0.5  # ... and at most this
MIN_SIDE_RATIO = 0.38  # short/long side of a card quad in the image (oblique, stretched photos)
MIN_FILL = 0.6  # region area / quad area below this is not one card
GOOD_FILL = 0.9  # ... above this it is one whole card; between, try splitting it first
GRID_NEED = 0.25  # share of a touching-cards grid cell's sides that must sit on edges


@dataclass(frozen=True)
class CardQuad:
    """One card outline in full-resolution image pixels."""

    corners_px: np.ndarray  # (4, 2) float64, clockwise in the image (u right, v down)
    fill: float  # visible region area / quad area (1 = nothing hidden)
    cut: bool  # the card runs off the image edge
    edge_support: float  # fraction of the sides that locked onto a sharp edge (0..1)
    kind: str = "region"  # where it came from: "region", "grid" (cell of touching cards),
    # "partial" (extended under an occluder), "hole" (a court picture or a shadow-ringed card),
    # "line" (rebuilt along straight edges), "line2" (the same, on only two opposite sides),
    # "vote" (a card-size box on edges anywhere on the table, rect_votes.py), "net" (a card the
    # finder network marked, finder.py)
    net_score: float = 0.0  # for "net": the network's heat at the card's centre (0..1)


@dataclass(frozen=True)
class FrameContext:
    """One frame's working images and settings, shared by the localiser's stages."""

    scale: float  # working / full resolution
    work_size: tuple[int, int]  # (w, h) working px
    full_size: tuple[int, int]  # (w, h) full px
    face: np.ndarray  # (h, w) working-scale face mask, for "is this point on a card?"
    filled: np.ndarray  # (h, w) the face mask with its holes filled
    small_bgr: np.ndarray
    lab: np.ndarray  # (h, w, 2) working-scale lightness and chroma (light_chroma)
    cast: float  # chroma of the frame's whites (the light's colour cast)
    h_img_to_table: np.ndarray | None
    card_size_mm: tuple[float, float]
    grey_blur: np.ndarray | None = None  # (h, w) uint8 lab[..., 0] after a 3x3 Gaussian (shared by two stages)
    margin_cast: float | None = None  # the tint a card's margin may show (segment.unclipped_cast); None: cast

    def face_test(self, pts_px: np.ndarray) -> np.ndarray:
        p = np.round(np.asarray(pts_px) * self.scale).astype(int)
        sw, sh = self.work_size
        ok = (p[:, 0] >= 0) & (p[:, 0] < sw) & (p[:, 1] >= 0) & (p[:, 1] < sh)
        out = np.zeros(len(p), bool)
        out[ok] = self.face[p[ok, 1], p[ok, 0]] > 0
        return out


def same_place(a: CardQuad, b: CardQuad) -> bool:
    """Whether two outlines have nearly the same centre (for their size)."""
    (ua, va), ra = _place(a)
    (ub, vb), rb = _place(b)
    return math.hypot(ua - ub, va - vb) < 0.3 * min(ra, rb)


def _place(q: CardQuad) -> tuple:
    """((u, v) mean of the corners, sqrt of the area) of an outline, computed once per quad."""
    got = q.__dict__.get("_place")
    if got is None:
        c = q.corners_px
        got = ((float(c[:, 0].mean()), float(c[:, 1].mean())), math.sqrt(poly_area(c)))
        object.__setattr__(q, "_place", got)  # a cache, not a field: the quad stays immutable
    return got


def centre_and_short(q: CardQuad) -> tuple[np.ndarray, float]:
    """(mean of the corners (2,), shorter of the first two sides) of an outline in px, computed
    once per quad."""
    got = q.__dict__.get("_centre_short")
    if got is None:
        c = q.corners_px
        got = (c.mean(axis=0), float(min(math.hypot(*(c[1] - c[0])), math.hypot(*(c[2] - c[1])))))
        object.__setattr__(q, "_centre_short", got)  # a cache, not a field, as _place
    return got


def angles_ok(quad: np.ndarray, lo: float = 40.0, hi: float = 140.0) -> bool:
    """Every corner of the quad between lo and hi degrees (a card seen up to ~45 deg oblique)."""
    q = np.asarray(quad, np.float64)
    u, v = q[[3, 0, 1, 2]] - q, q[[1, 2, 3, 0]] - q  # (4, 2) to the previous and the next corner
    cosang = (u * v).sum(1) / np.maximum(np.sqrt((u * u).sum(1) * (v * v).sum(1)), 1e-9)  # (4,)
    deg = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
    return bool(((deg >= lo) & (deg <= hi)).all())
