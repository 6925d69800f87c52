"""Things that are not cards but lie on the table: coins, a pen, a die, a sticky note, an eraser.

Each is drawn from its outline in table mm, projected onto the (undistorted) canvas, with a
shadow offset by its height, and simple shading so it reads as a solid object.
"""

from __future__ import annotations

from typing import Callable

import cv2
import numpy as np

from cardbot.sim.scene import Distractor, ShadowStyle, rotation

def poly_mask(poly_px: np.ndarray, shape: tuple[int, int], value: float = 1.0) -> np.ndarray:
    """(h, w) float32 coverage of a polygon with sub-pixel vertices, times value.

    Drawn on uint8: OpenCV anti-aliases only 8-bit images (LINE_AA on float falls back to 8-connected).
    """
    mask = np.zeros(shape, np.uint8)
    cv2.fillPoly(mask, [np.round(np.asarray(poly_px) * 16).astype(np.int32)], 255, cv2.LINE_AA, shift=4)
    return mask.astype(np.float32) * (float(value) / 255.0)


Project = Callable[[np.ndarray], np.ndarray]  # (N, 2) table mm -> (N, 2) canvas px


def _fill(canvas: np.ndarray, poly_px: np.ndarray, colour, alpha: float = 1.0) -> None:
    """Anti-aliased polygon fill with sub-pixel vertices, blended into a uint8 canvas (in place)."""
    h, w = canvas.shape[:2]
    x0, y0 = np.maximum(np.floor(poly_px.min(axis=0)).astype(int) - 2, 0)
    x1, y1 = np.minimum(np.ceil(poly_px.max(axis=0)).astype(int) + 3, (w, h))
    if x1 <= x0 or y1 <= y0:
        return
    mask = poly_mask(poly_px - (x0, y0), (y1 - y0, x1 - x0), alpha)
    roi = canvas[y0:y1, x0:x1]
    f = roi.astype(np.float32)
    f += (np.array(colour, np.float32) - f) * mask[..., None]
    roi[:] = np.clip(f + 0.5, 0, 255).astype(canvas.dtype)


def _shade(colour, f: float) -> tuple[float, float, float]:
    return tuple(float(np.clip(c * f, 0, 255)) for c in colour)


def _ellipse_local(rx: float, ry: float, n: int = 48) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.c_[rx * np.cos(t), ry * np.sin(t)]


def _capsule_local(length: float, width: float, n: int = 12) -> np.ndarray:
    r, half = width / 2, length / 2 - width / 2
    a = np.linspace(-np.pi / 2, np.pi / 2, n)
    right = np.c_[half + r * np.cos(a), r * np.sin(a)]
    left = np.c_[-half - r * np.cos(a), -r * np.sin(a)]
    return np.vstack([right, left])


def _rounded_rect_local(w: float, h: float, r: float) -> np.ndarray:
    pts = []
    for (sx, sy), a0 in (((1, 1), 0), ((-1, 1), 90), ((-1, -1), 180), ((1, -1), 270)):
        arc = np.radians(a0 + np.linspace(0, 90, 6))
        pts.append(np.array([sx * (w / 2 - r), sy * (h / 2 - r)]) + r * np.c_[np.cos(arc), np.sin(arc)])
    return np.vstack(pts)


def _shadow(canvas, outline_local, d: Distractor, project: Project, off_mm, sh: ShadowStyle, scale: float) -> None:
    if sh.length_per_mm <= 0 or sh.strength <= 0:
        return
    to_table = lambda p: p @ rotation(d.angle_deg).T + d.center_mm
    poly = project(to_table(outline_local) + off_mm)
    h, w = canvas.shape[:2]
    blur = (sh.softness_mm + 0.15 * d.height_mm) * scale
    x0, y0 = np.maximum(np.floor(poly.min(axis=0) - 3 * blur).astype(int) - 2, 0)
    x1, y1 = np.minimum(np.ceil(poly.max(axis=0) + 3 * blur).astype(int) + 3, (w, h))
    if x1 <= x0 or y1 <= y0:
        return
    mask = poly_mask(poly - (x0, y0), (y1 - y0, x1 - x0), sh.strength)
    mask = cv2.GaussianBlur(mask, (0, 0), blur) if blur < 2 else cv2.stackBlur(mask, (2 * int(round(1.7 * blur)) + 1,) * 2)
    roi = canvas[y0:y1, x0:x1]
    roi[:] = (roi * (1.0 - mask)[..., None] + 0.5).astype(canvas.dtype)


def draw_distractor(canvas: np.ndarray, d: Distractor, project: Project, off_mm: np.ndarray,
                    sh: ShadowStyle, scale: float) -> None:
    """Draw one distractor with its shadow onto the uint8 BGR canvas (in place)."""
    rot = rotation(d.angle_deg)
    place = lambda p: project(np.asarray(p) @ rot.T + d.center_mm)
    col = d.color_bgr
    if d.kind == "coin":
        r = d.size_mm[0] / 2
        outline = _ellipse_local(r, r)
        _shadow(canvas, outline, d, project, off_mm, sh, scale)
        _fill(canvas, place(outline), _shade(col, 0.75))
        _fill(canvas, place(_ellipse_local(r * 0.9, r * 0.9)), col)
        _fill(canvas, place(_ellipse_local(r * 0.55, r * 0.5) + (-r * 0.2, r * 0.2)), _shade(col, 1.25), 0.6)
        _fill(canvas, place(_ellipse_local(r * 0.3, r * 0.3) + (r * 0.15, -r * 0.1)), _shade(col, 0.85), 0.5)
    elif d.kind == "pen":
        length, width = d.size_mm
        outline = _capsule_local(length, width)
        _shadow(canvas, outline, d, project, off_mm, sh, scale)
        _fill(canvas, place(outline), _shade(col, 0.7))
        _fill(canvas, place(_capsule_local(length * 0.98, width * 0.55) + (0, width * 0.1)), col)
        _fill(canvas, place(_capsule_local(length * 0.95, width * 0.15) + (0, width * 0.22)), _shade(col, 1.6), 0.7)
        tip = np.array([[length / 2 - 0.5, -width * 0.3], [length / 2 + width * 0.9, 0], [length / 2 - 0.5, width * 0.3]])
        _fill(canvas, place(tip), (150, 150, 150))
        clip = np.array([[-length * 0.4, width * 0.05], [-length * 0.15, width * 0.05],
                         [-length * 0.15, width * 0.3], [-length * 0.4, width * 0.3]])
        _fill(canvas, place(clip), (190, 190, 195))
    elif d.kind == "die":
        side = d.size_mm[0]
        outline = _rounded_rect_local(side, side, side * 0.18)
        _shadow(canvas, outline, d, project, off_mm, sh, scale)
        _fill(canvas, place(outline), _shade(col, 0.8))
        _fill(canvas, place(_rounded_rect_local(side * 0.88, side * 0.88, side * 0.15)), col)
        pip = (40, 40, 40) if sum(col) > 380 else (235, 235, 235)
        layout = {1: [(0, 0)], 2: [(-1, 1), (1, -1)], 3: [(-1, 1), (0, 0), (1, -1)], 4: [(-1, 1), (1, 1), (-1, -1), (1, -1)],
                  5: [(-1, 1), (1, 1), (0, 0), (-1, -1), (1, -1)], 6: [(-1, 1), (1, 1), (-1, 0), (1, 0), (-1, -1), (1, -1)]}
        for px, py in layout[max(1, min(6, d.value or 5))]:
            _fill(canvas, place(_ellipse_local(side * 0.08, side * 0.08, 16) + (px * side * 0.27, py * side * 0.27)), pip)
    elif d.kind == "note":
        w, h = d.size_mm
        outline = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
        _shadow(canvas, outline, d, project, off_mm, sh, scale)
        _fill(canvas, place(outline), col)
        glue = np.array([[-w / 2, h / 2 - h * 0.2], [w / 2, h / 2 - h * 0.2], [w / 2, h / 2], [-w / 2, h / 2]])
        _fill(canvas, place(glue), _shade(col, 0.94))
    else:  # eraser: a rounded block with a paper sleeve
        w, h = d.size_mm
        outline = _rounded_rect_local(w, h, min(w, h) * 0.15)
        _shadow(canvas, outline, d, project, off_mm, sh, scale)
        _fill(canvas, place(outline), col)
        sleeve = np.array([[-w * 0.15, -h / 2], [w / 2 - 1, -h / 2], [w / 2 - 1, h / 2], [-w * 0.15, h / 2]])
        _fill(canvas, place(sleeve), (200, 130, 40))
