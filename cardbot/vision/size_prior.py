"""Use the known card size (when the image->table homography is known) on candidate regions.

On the table every card is the same rectangle (63 x 88 mm by default), so a region can be
sorted into: a whole card; several cards that touch in a row or grid (split it into cells);
a card partly hidden under another (extend it to full size away from its visible edges);
or not a card at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .quad_fit import points_in_polygon, side_lengths

SIZE_TOL = 0.14  # a whole card's sides are within this fraction of the nominal size
TOO_SMALL = 0.2  # a region smaller than this share of a card on the table holds no card


@dataclass(frozen=True)
class SizedRegion:
    kind: str  # "card", "grid", "partial", "reject"
    quads_px: tuple  # coarse quads (4, 2) in image px, one per card
    area_cards: float  # the region's area on the table, in card areas
    partial: bool = False  # True when a quad was extended past what is visible


_INVERSE: dict = {}  # the last homography inverted (one calibration per frame, many regions)


def inverse(h: np.ndarray) -> np.ndarray:
    """np.linalg.inv(h), remembered for the last h asked for (the same array every time)."""
    h = np.asarray(h)
    key = (h.dtype.str, h.shape, h.tobytes())
    got = _INVERSE.get(key)
    if got is None:
        got = np.linalg.inv(h)
        got.setflags(write=False)
        _INVERSE.clear()
        _INVERSE[key] = got
    return got


def to_table(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(np.asarray(pts, np.float64).reshape(1, -1, 2), h)[0]


_SIGN_U = np.array([-1.0, 1.0, 1.0, -1.0])[:, None]  # (4, 1) which way each corner lies along u
_SIGN_V = np.array([-1.0, -1.0, 1.0, 1.0])[:, None]


def rect_corners(centre, axis_u, axis_v, half_u: float, half_v: float) -> np.ndarray:
    """(4, 2) corners of the rectangle centre +- half_u axis_u +- half_v axis_v, in the order
    (-, -), (+, -), (+, +), (-, +); all four at once (c - a is c + (-1) a exactly)."""
    c = np.asarray(centre, np.float64)
    return c + _SIGN_U * (half_u * np.asarray(axis_u)) + _SIGN_V * (half_v * np.asarray(axis_v))


def classify_region(contour_px: np.ndarray, h_img_to_table: np.ndarray, size_mm: tuple[float, float],
                    face_test=None) -> SizedRegion:
    """Sort one region (contour in image px) by its size on the table.

    face_test(points_px (N, 2)) -> (N,) bool says whether image points lie on a card face; it
    decides which side of a partly hidden card continues under its neighbour.
    """
    w_mm, h_mm = size_mm
    pts = to_table(h_img_to_table, contour_px.reshape(-1, 2))
    pts32 = pts.astype(np.float32)
    area = abs(cv2.contourArea(pts32))
    card_area = w_mm * h_mm
    if area < TOO_SMALL * card_area:
        return SizedRegion("reject", (), area_cards=area / card_area)
    (cx, cy), (ru, rv), theta = cv2.minAreaRect(pts32)
    t = np.deg2rad(theta)
    cos_t, sin_t = np.cos(t), np.sin(t)
    axis_u, axis_v = np.array([cos_t, sin_t]), np.array([-sin_t, cos_t])
    h_inv = inverse(h_img_to_table)
    # which of the card's sides lies along the rect's u axis: pick the reading closest to cells
    best = None
    for cw, ch in ((w_mm, h_mm), (h_mm, w_mm)):
        nu, nv = max(1, round(ru / cw)), max(1, round(rv / ch))
        err = abs(ru / (nu * cw) - 1) + abs(rv / (nv * ch) - 1)
        if best is None or err < best[0]:
            best = (err, nu, nv, cw, ch)
    err, nu, nv, cw, ch = best
    fu, fv = ru / (nu * cw), rv / (nv * ch)
    if nu == 1 and nv == 1 and abs(fu - 1) <= SIZE_TOL and abs(fv - 1) <= SIZE_TOL:
        return SizedRegion("card", (to_image(h_inv, rect_corners((cx, cy), axis_u, axis_v, ru / 2, rv / 2)),),
                           area_cards=area / card_area)
    if (nu > 1 or nv > 1) and nu * nv <= 8 and abs(fu - 1) <= SIZE_TOL and abs(fv - 1) <= SIZE_TOL:
        quads = []
        cu, cv_ = ru / nu, rv / nv
        ii, jj = (g.ravel() for g in np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij"))
        centres = (np.array([cx, cy]) + ((ii + 0.5) * cu - ru / 2)[:, None] * axis_u
                   + ((jj + 0.5) * cv_ - rv / 2)[:, None] * axis_v)  # (nu * nv, 2) mm
        for centre in centres[points_in_polygon(centres, pts32)]:
            quads.append(to_image(h_inv, rect_corners(centre, axis_u, axis_v, cu / 2, cv_ / 2)))
        return SizedRegion("grid" if quads else "reject", tuple(quads), area_cards=area / card_area)
    # one side of card length, the other short: the card continues under a neighbour
    for (full, part, ax_full, ax_part) in ((ru, rv, axis_u, axis_v), (rv, ru, axis_v, axis_u)):
        for nominal_full, nominal_part in ((w_mm, h_mm), (h_mm, w_mm)):
            if abs(full / nominal_full - 1) <= SIZE_TOL and 0.3 * nominal_part <= part < (1 - SIZE_TOL) * nominal_part:
                missing = nominal_part - part
                centre = np.array([cx, cy])
                sign = _hidden_side(centre, ax_part, part, full, ax_full, h_inv, face_test)
                new_centre = centre + sign * (missing / 2) * ax_part
                corners = rect_corners(new_centre, ax_full, ax_part, nominal_full / 2, nominal_part / 2)
                return SizedRegion("partial", (to_image(h_inv, corners),), partial=True, area_cards=area / card_area)
    return SizedRegion("reject", (), area_cards=area / card_area)


def _hidden_side(centre, ax_part, part, full, ax_full, h_inv, face_test) -> float:
    """+1 or -1: the side (along ax_part) where the visible part borders another card face."""
    if face_test is None:
        return 1.0
    offs = np.linspace(-0.35, 0.35, 7)[:, None] * full * ax_full  # (7, 2) along the edge
    scores = []
    for sign in (1.0, -1.0):
        probe = centre + sign * (part / 2 + 4.0) * ax_part + offs  # 4 mm outside the edge
        scores.append(float(np.mean(face_test(to_image(h_inv, probe)))))
    return 1.0 if scores[0] >= scores[1] else -1.0


def to_image(h_inv: np.ndarray, pts_mm: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(np.asarray(pts_mm, np.float64).reshape(1, -1, 2), h_inv)[0]


def table_sides_mm(quad_px: np.ndarray, h_img_to_table: np.ndarray) -> tuple[float, float]:
    """(short, long) side of a quad on the table, mm (means of opposite sides)."""
    s = side_lengths(to_table(h_img_to_table, quad_px))
    a, b = (s[0] + s[2]) / 2, (s[1] + s[3]) / 2
    return (min(a, b), max(a, b))
