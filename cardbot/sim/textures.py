"""Procedural table surfaces (plain, wood, cloth, felt, printed pattern) in table millimetres.

A texture is generated axis-aligned in its own frame, over a square that covers the camera's
footprint; the renderer maps it onto the table with the style's rotation. Everything is
seeded by the style, so the same table looks the same in every frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from cardbot.errors import CardbotError

TABLE_KINDS = ("plain", "wood", "cloth", "felt", "pattern")
PATTERN_KINDS = ("blobs", "stripes", "lattice", "checks", "leaves")


class TextureError(CardbotError):
    """A table style has an unknown kind or bad parameters."""

    exit_code = 2


@dataclass(frozen=True)
class TableStyle:
    kind: str = "plain"  # one of TABLE_KINDS
    color_bgr: tuple[int, int, int] = (70, 72, 76)  # main colour
    color2_bgr: tuple[int, int, int] = (40, 42, 46)  # second colour: dark wood grain, pattern ink
    scale_mm: float = 120.0  # plank width, pattern size
    angle_deg: float = 0.0  # grain / pattern direction on the table
    roughness: float = 1.0  # strength of the noise and of the cloth's wrinkles
    pattern: str = "blobs"  # for kind "pattern": one of PATTERN_KINDS
    seed: int = 0
    edge_mm: tuple[float, float, float, float] | None = None  # table top (x0, y0, x1, y1) in table mm; None = endless
    background_bgr: tuple[int, int, int] = (35, 38, 42)  # what lies beyond the edge (floor, out of focus)

    def __post_init__(self) -> None:
        if self.kind not in TABLE_KINDS:
            raise TextureError(f"unknown table kind {self.kind!r}; use one of {', '.join(TABLE_KINDS)}")
        if self.pattern not in PATTERN_KINDS:
            raise TextureError(f"unknown table pattern {self.pattern!r}; use one of {', '.join(PATTERN_KINDS)}")
        if self.scale_mm <= 0:
            raise TextureError("table scale_mm must be positive")
        if self.edge_mm is not None and not (self.edge_mm[0] < self.edge_mm[2] and self.edge_mm[1] < self.edge_mm[3]):
            raise TextureError(f"table edge_mm {self.edge_mm} must be (x0, y0, x1, y1) with x0 < x1 and y0 < y1")


def fractal_noise(shape: tuple[int, int], cells: tuple[float, float], rng: np.random.Generator,
                  octaves: int = 4, persistence: float = 0.5) -> np.ndarray:
    """Smooth value noise in about [-1, 1], (H, W) float32; cells = (across x, across y) at octave 0.

    The octaves are summed at the resolution the finest one needs (4 samples per cell), then
    resized once, so wide, smooth noise costs little."""
    h, w = shape
    fx, fy = cells[0] * 2 ** (octaves - 1), cells[1] * 2 ** (octaves - 1)
    ww, wh = min(w, max(4, int(math.ceil(fx * 4)))), min(h, max(4, int(math.ceil(fy * 4))))
    out = np.zeros((wh, ww), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        gx = max(2, int(math.ceil(cells[0] * 2**o)) + 1)
        gy = max(2, int(math.ceil(cells[1] * 2**o)) + 1)
        grid = rng.uniform(-1.0, 1.0, (gy, gx)).astype(np.float32)
        out += amp * cv2.resize(grid, (ww, wh), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= persistence
    out *= 1.0 / total
    return out if (ww, wh) == (w, h) else cv2.resize(out, (w, h), interpolation=cv2.INTER_LINEAR)


def _compose(c1, c2, t: np.ndarray | None, gain: np.ndarray) -> np.ndarray:
    """(c1 + (c2 - c1) t) * gain per channel -> (H, W, 3) uint8, one saturating pass per channel."""
    tg = None if t is None else t * gain
    chans = []
    for k in range(3):
        if tg is None:
            chans.append(cv2.convertScaleAbs(gain, alpha=float(c1[k])))
        else:
            chans.append(cv2.addWeighted(gain, float(c1[k]), tg, float(c2[k]) - float(c1[k]), 0.0, dtype=cv2.CV_8U))
    return cv2.merge(chans)


def _wood(style: TableStyle, shape, s: float, rng):
    h, w = shape
    plank_px = max(8.0, style.scale_mm * s)
    rows = np.arange(h, dtype=np.float32)[:, None]  # (H, 1)
    plank = np.floor(rows / plank_px).astype(np.int32)
    n_planks = int(plank.max()) + 1
    tone = rng.uniform(0.86, 1.1, n_planks).astype(np.float32)
    phase = rng.uniform(0, 100, n_planks).astype(np.float32)
    v = (rows - plank * plank_px) / s + phase[plank]  # (H, 1) mm across the grain, per plank
    # grain: noise stretched along the planks; growth rings bent by wide, slow noise
    streak = fractal_noise(shape, (w / s / 600.0, h / s / 8.0), rng, octaves=5, persistence=0.6)
    bend = fractal_noise(shape, (w / s / 250.0, h / s / 60.0), rng, octaves=3)
    period = (rng.uniform(5.0, 16.0, n_planks).astype(np.float32))[plank]  # (H, 1) ring spacing per plank
    rings = np.sin((v / period + 3.0 * bend) * (2 * np.pi))
    rings = np.clip(rings * 3.0 - 2.0, 0.0, 1.0)  # thin late-wood lines, not a regular wave
    t = np.clip(0.22 * rings + 0.7 * (streak * 0.6 + 0.5), 0, 1)
    gain = np.broadcast_to(tone[plank], (h, w)).astype(np.float32)
    if style.scale_mm < 400:  # furniture boards show seams; a solid top (huge scale) does not
        seam = ((rows % plank_px) < max(1.0, 0.7 * s)).astype(np.float32)  # (H, 1)
        gain = gain * (1.0 - 0.35 * seam)
    return t, gain


def _cloth(style: TableStyle, shape, s: float, rng, felt: bool):
    h, w = shape
    mottle = fractal_noise(shape, (w / s / 150.0, h / s / 150.0), rng, octaves=3)
    fibre = fractal_noise(shape, (w / s / 3.0, h / s / 3.0), rng, octaves=1)
    gain = 1.0 + style.roughness * (0.05 * mottle + (0.04 if felt else 0.06) * fibre)
    if not felt:  # loose cloth lies in soft folds
        gain += style.roughness * 0.10 * fractal_noise(shape, (w / s / 260.0, h / s / 90.0), rng, octaves=2)
    return None, gain.astype(np.float32)


def _pattern(style: TableStyle, shape, s: float, rng):
    h, w = shape
    p = style.scale_mm * s  # pattern size in px
    if style.pattern == "blobs":
        n = fractal_noise(shape, (w / p, h / p), rng, octaves=3)
        t = np.clip((n - 0.05) * 6.0 + 0.5, 0, 1)
    elif style.pattern in ("stripes", "checks"):
        xx = np.arange(w, dtype=np.float32)[None, :]
        yy = np.arange(h, dtype=np.float32)[:, None]
        if style.pattern == "stripes":
            t = np.clip(np.sin((xx + 0.3 * yy) * (2 * np.pi / p)) * 4.0 + 0.5, 0, 1)
        else:  # gingham: two crossing stripe sets
            a = (np.sin(xx * (2 * np.pi / p)) > 0).astype(np.float32)
            b = (np.sin(yy * (2 * np.pi / p)) > 0).astype(np.float32)
            t = cv2.GaussianBlur(0.5 * a + 0.5 * b, (0, 0), 0.6)
    elif style.pattern == "leaves":  # big pointed shapes, like printed leaves on a throw
        t8 = np.zeros((h, w), np.uint8)  # 8-bit: OpenCV anti-aliases only uint8 drawings
        for _ in range(int(w * h / (p * p) * 0.8) + 1):
            c = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
            ang, ln = float(rng.uniform(0, 180)), p * float(rng.uniform(0.5, 1.0))
            for k in range(5):  # a fan of leaflets
                a = math.radians(ang + (k - 2) * 25)
                tip = (c[0] + ln * math.cos(a), c[1] + ln * math.sin(a))
                mid = ((c[0] + tip[0]) / 2, (c[1] + tip[1]) / 2)
                cv2.ellipse(t8, (int(mid[0]), int(mid[1])), (int(ln / 2), max(1, int(ln / 9))),
                            math.degrees(a), 0, 360, 255, -1, cv2.LINE_AA)
        t = t8.astype(np.float32) / 255.0
    else:  # lattice: thin lines on a triangular grid, like a printed tablecloth
        t8 = np.zeros((h, w), np.uint8)
        lw = max(1, int(0.04 * p))
        for ang in (0.0, 60.0, 120.0):
            a = math.radians(ang)
            d = np.array([math.cos(a), math.sin(a)])
            nrm = np.array([-d[1], d[0]])
            span = int((w + h) / p) + 2
            for k in range(-span, span + 1):
                o = nrm * k * p * 0.866 + np.array([w / 2, h / 2])
                p0, p1 = o - d * (w + h), o + d * (w + h)
                cv2.line(t8, (int(p0[0]), int(p0[1])), (int(p1[0]), int(p1[1])), 255, lw, cv2.LINE_AA)
        t = t8.astype(np.float32) / 255.0
    wrinkle = fractal_noise(shape, (w / s / 250.0, h / s / 100.0), rng, octaves=2)
    return t, (1.0 + style.roughness * 0.12 * wrinkle).astype(np.float32)


def _plain(style: TableStyle, shape, s: float, rng):
    mottle = fractal_noise(shape, (shape[1] / s / 200.0, shape[0] / s / 200.0), rng, octaves=3)
    return None, (1.0 + style.roughness * 0.025 * mottle).astype(np.float32)


@lru_cache(maxsize=12)
def table_texture(style: TableStyle, bounds_mm: tuple[float, float, float, float], px_per_mm: float) -> np.ndarray:
    """The table surface over bounds (x0, y0, x1, y1) mm of its own (rotated) frame, (H, W, 3) uint8 BGR,
    read-only. Texture pixel (i, j) has its centre at (x0 + (i + 0.5) / s, y1 - (j + 0.5) / s) mm."""
    nx, ny = _texture_shape(bounds_mm, px_per_mm)
    rng = np.random.default_rng([style.seed, 0x7AB1E])
    shape = (ny, nx)
    if style.kind == "wood":
        t, gain = _wood(style, shape, px_per_mm, rng)
    elif style.kind in ("cloth", "felt"):
        t, gain = _cloth(style, shape, px_per_mm, rng, felt=style.kind == "felt")
    elif style.kind == "pattern":
        t, gain = _pattern(style, shape, px_per_mm, rng)
    else:
        t, gain = _plain(style, shape, px_per_mm, rng)
    out = _compose(style.color_bgr, style.color2_bgr, t, np.ascontiguousarray(gain, np.float32))
    out.setflags(write=False)
    return out


def _texture_shape(bounds_mm, px_per_mm: float) -> tuple[int, int]:
    x0, y0, x1, y1 = bounds_mm
    return max(8, int(round((x1 - x0) * px_per_mm))), max(8, int(round((y1 - y0) * px_per_mm)))


def texture_bounds(style: TableStyle, footprint_mm: np.ndarray, margin_mm: float = 10.0) -> tuple[float, float, float, float]:
    """Bounds in the texture's frame that cover a table polygon (M, 2), rounded out to 25 mm."""
    a = math.radians(style.angle_deg)
    rot_inv = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
    local = np.asarray(footprint_mm) @ rot_inv.T
    lo = np.floor((local.min(axis=0) - margin_mm) / 25.0) * 25.0
    hi = np.ceil((local.max(axis=0) + margin_mm) / 25.0) * 25.0
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def texture_to_table(style: TableStyle, bounds_mm, px_per_mm: float) -> np.ndarray:
    """3x3 affine: texture px -> table mm (the style's rotation included)."""
    x0, y0, x1, y1 = bounds_mm
    nx, ny = _texture_shape(bounds_mm, px_per_mm)
    sx, sy = nx / (x1 - x0), ny / (y1 - y0)  # exact px per mm after rounding
    to_frame = np.array([[1 / sx, 0, x0 + 0.5 / sx], [0, -1 / sy, y1 - 0.5 / sy], [0, 0, 1]])
    a = math.radians(style.angle_deg)
    rot = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    return rot @ to_frame


# Fine surface grain added at image resolution (the texture itself is coarser than the image).
GRAIN = {"plain": 0.018, "wood": 0.03, "cloth": 0.05, "felt": 0.06, "pattern": 0.04}
