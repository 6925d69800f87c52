"""Quad geometry for the localiser: homogeneous lines, the hull's best quad, and snapping a
quad's sides onto sub-pixel image edges."""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np

def _cross(a, b) -> tuple:
    """Cross product of two 3-vectors (plain floats: np.cross is slow for single vectors)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _line_through(p, q) -> tuple:
    """Homogeneous line (a, b, c) through two points."""
    return _cross((float(p[0]), float(p[1]), 1.0), (float(q[0]), float(q[1]), 1.0))


def _intersect(l1, l2) -> np.ndarray | None:
    x = _cross(l1, l2)
    if abs(x[2]) < 1e-9:
        return None
    return np.array([x[0] / x[2], x[1] / x[2]])


def poly_area(pts: np.ndarray) -> float:
    return float(abs(cv2.contourArea(pts.astype(np.float32))))


def quad_from_hull(hull: np.ndarray) -> np.ndarray | None:
    """The smallest convex quad whose four sides lie on hull edges and which contains the hull."""
    perim = cv2.arcLength(hull, True)
    poly = cv2.approxPolyDP(hull, 0.02 * perim, True).reshape(-1, 2).astype(np.float64)
    if len(poly) < 4:
        return None
    if len(poly) == 4:
        return poly
    if len(poly) > 8:  # keep the eight longest edges' polygon manageable
        poly = cv2.approxPolyDP(hull, 0.04 * perim, True).reshape(-1, 2).astype(np.float64)
        if len(poly) == 4:
            return poly
        if len(poly) < 4 or len(poly) > 8:
            return None
    n = len(poly)
    lines = [_line_through(poly[i], poly[(i + 1) % n]) for i in range(n)]
    hull_pts = hull.reshape(-1, 2).astype(np.float64)
    hull_area = poly_area(hull_pts)
    centre = hull_pts.mean(axis=0)
    # every line as a unit normal pointing into the hull: signed distance >= 0 inside
    unit = []
    for a, b, c in lines:
        norm = math.hypot(a, b) or 1.0
        sign = 1.0 if a * centre[0] + b * centre[1] + c >= 0 else -1.0
        unit.append(np.array([a, b, c]) * (sign / norm))
    dists = np.array([hull_pts @ u[:2] + u[2] for u in unit])  # (n, P) hull points vs lines
    tol = 0.025 * perim  # hull points may bulge past the approximated polygon by its epsilon
    ok_line = dists.min(axis=1) > -tol  # a side must have the whole hull on its inner side
    best, best_area = None, np.inf
    for combo in itertools.combinations([i for i in range(n) if ok_line[i]], 4):
        corners = []
        for a, b in zip(combo, combo[1:] + combo[:1]):
            p = _intersect(lines[a], lines[b])
            if p is None:
                break
            corners.append(p)
        if len(corners) != 4:
            continue
        quad = np.array(corners)
        if not cv2.isContourConvex(quad.astype(np.float32)):
            continue
        area = poly_area(quad)
        if area < best_area and area <= 3.0 * hull_area:
            best, best_area = quad, area
    return best


def order_clockwise(quad: np.ndarray) -> np.ndarray:
    """(4, 2) corners sorted clockwise in the image (v down), starting from any corner."""
    c = quad.mean(axis=0)
    ang = np.arctan2(quad[:, 1] - c[1], quad[:, 0] - c[0])
    return quad[np.argsort(ang)]


SIDE_SAMPLES = 14  # edge samples per side
EDGE_STEP = 3.0  # least grey-level rise per half pixel that counts as an edge (pale tables show little)


def refine_quad(gray: np.ndarray, quad: np.ndarray, search_px: float, outward_px: float = 0.0,
                skip_sides: tuple = ()) -> tuple:
    """Move each side onto the strongest nearby edge (sub-pixel) and re-intersect the sides.

    quad is clockwise in the image. A side with too few consistent edge points (a white card on a
    white table, a side hidden under another card) keeps its coarse line, pushed outward by
    outward_px (the segmentation region sits that far inside the true edge).
    Returns (refined (4, 2) corners, fraction of sides that locked onto an edge, the indices of
    those sides). One quad of refine_quads.
    """
    skip = np.zeros((1, 4), bool)
    skip[0, list(skip_sides)] = True
    out, support, locked = refine_quads(gray, np.asarray(quad, np.float64)[None], np.array([search_px]),
                                        np.array([outward_px]), skip)
    return out[0], float(support[0]), tuple(int(i) for i in np.flatnonzero(locked[0]))


def refine_quads(gray: np.ndarray, quads: np.ndarray, search_px: np.ndarray, outward_px: np.ndarray,
                 skip: np.ndarray) -> tuple:
    """refine_quad for many quads in one pass (one remap for all their edge profiles).

    quads (Q, 4, 2) clockwise; search_px, outward_px (Q,); skip (Q, 4) bool: sides to leave as
    they are (cut by the image edge). Returns (corners (Q, 4, 2), support (Q,), locked (Q, 4)).
    """
    quads = np.asarray(quads, np.float64)
    nq = len(quads)
    if nq == 0:
        return quads, np.zeros(0), np.zeros((0, 4), bool)
    p0 = quads  # (Q, 4, 2) side i runs from corner i to corner i+1
    p1 = np.roll(quads, -1, axis=1)
    length = np.linalg.norm(p1 - p0, axis=2)  # (Q, 4)
    d = (p1 - p0) / np.maximum(length, 1e-9)[..., None]
    n = np.stack([-d[..., 1], d[..., 0]], axis=2)  # (Q, 4, 2) inward normals (clockwise, v down)
    # the middle half of each side: the corner indices (glyphs near the edge) stay out of it
    t = _SIDE_T  # (m,)
    m = len(t)
    search = np.asarray(search_px, np.float64)
    k = int(np.floor(2 * search.max() / 0.5 + 1e-6)) + 1
    s = np.arange(k) * 0.5 - search[:, None]  # (Q, k) offsets along the normal, 0.5 px apart
    valid = s <= search[:, None] + 1e-6  # (Q, k) shorter searches use fewer samples
    pts = p0[:, :, None, :] + t[None, None, :, None] * (p1 - p0)[:, :, None, :]  # (Q, 4, m, 2)
    grid = pts[:, :, :, None, :] + s[:, None, None, :, None] * n[:, :, None, None, :]  # (Q, 4, m, k, 2)
    flat = grid.reshape(-1, k, 2).astype(np.float32)  # (Q*4*m, k, 2)
    prof = np.empty(flat.shape[:2], np.float32)  # (Q*4*m, k); remap takes fewer than 32767 rows
    for r0 in range(0, len(flat), 32000):
        blk = flat[r0:r0 + 32000]
        prof[r0:r0 + len(blk)] = cv2.remap(gray, blk[..., 0], blk[..., 1], cv2.INTER_LINEAR,
                                           borderMode=cv2.BORDER_REPLICATE)
    prof = prof.reshape(nq, 4, m, k)  # (Q, 4, m, k)
    # signed: brighter going inward (a card is lighter than the table or its own shadow just
    # outside it), so the outer edge of a shadow or a darker neighbour's edge is not taken
    grad = np.maximum(np.diff(prof, axis=3), 0.0)  # (Q, 4, m, k-1)
    grad *= (valid[:, 1:])[:, None, None, :]
    j = np.argmax(grad, axis=3)  # (Q, 4, m)
    last = (valid.sum(1) - 2)[:, None, None]  # (Q, 1, 1) index of the last usable difference
    g1 = np.take_along_axis(grad, j[..., None], 3)[..., 0]
    g0 = np.take_along_axis(grad, np.maximum(j - 1, 0)[..., None], 3)[..., 0]
    g2 = np.take_along_axis(grad, np.minimum(j + 1, k - 2)[..., None], 3)[..., 0]
    ok = (g1 > EDGE_STEP) & (j > 0) & (j < last)  # (Q, 4, m)
    den = g0 - 2 * g1 + g2
    safe = np.abs(den) > 1e-6
    sub = np.where(safe, 0.5 * (g0 - g2) / np.where(safe, den, 1.0), 0.0)
    offset = s[:, 0][:, None, None] + 0.5 * (j + 0.5 + np.clip(sub, -0.5, 0.5))  # (Q, 4, m) a diff sits between samples
    line_off, inliers = _robust_offsets(t, offset.reshape(-1, m), ok.reshape(-1, m))
    line_off, inliers = line_off.reshape(nq, 4, 2), inliers.reshape(nq, 4)
    locked = ~skip & (length >= 8) & (ok.sum(2) >= 0.5 * m) & (inliers >= 0.4 * m)  # (Q, 4)
    out_n = -np.asarray(outward_px, np.float64)[:, None, None] * n  # (Q, 4, 2) coarse lines, pushed out
    a_pt = np.where(locked[..., None], p0 + line_off[..., 0:1] * n, p0 + out_n)
    b_pt = np.where(locked[..., None], p1 + line_off[..., 1:2] * n, p1 + out_n)
    ones = np.ones(a_pt.shape[:2] + (1,))
    lines = np.cross(np.concatenate([a_pt, ones], 2), np.concatenate([b_pt, ones], 2))  # (Q, 4, 3)
    x = np.cross(np.roll(lines, 1, axis=1), lines)  # (Q, 4, 3) corner i: sides i-1 and i
    good = np.abs(x[..., 2]) >= 1e-9
    corners = np.where(good[..., None], x[..., :2] / np.where(good, x[..., 2], 1.0)[..., None], quads)
    moved = np.linalg.norm(corners - quads, axis=2).max(1) > 3 * search + 2  # (Q,) a runaway fit
    corners[moved] = quads[moved]
    locked[moved] = False
    return corners, locked.sum(1) / 4.0, locked


_SIDE_T = np.linspace(0.25, 0.75, SIDE_SAMPLES)


def _robust_offsets(t: np.ndarray, offset: np.ndarray, ok: np.ndarray) -> tuple:
    """Fit each side's edge offsets (along its normal) as a straight line of the position t
    along the side, ignoring far points: (offsets at t = 0 and t = 1 (R, 2), inliers (R,)).

    All R sides at once (offset, ok: (R, m)): a median start, then two least-squares fits, each keeping the
    points within 0.75 px of the line before it (the edge is straight; glyphs or a
    neighbour's edge are not on it)."""
    srt = np.sort(np.where(ok, offset, np.inf), axis=1)  # (R, m) the usable offsets first
    cnt = ok.sum(1)
    med = np.where(cnt > 0, srt[np.arange(len(srt)), np.maximum(cnt - 1, 0) // 2], 0.0)  # (R,) lower median
    keep = ok & (np.abs(offset - med[:, None]) < 1.5)  # (4, m)
    a, b = med, np.zeros(len(med))
    for _ in range(2):
        wgt = keep.astype(np.float64)  # (4, m)
        sw = wgt.sum(1) + 1e-9
        tm = (wgt * t).sum(1) / sw  # (4,)
        om = (wgt * offset).sum(1) / sw
        var = (wgt * (t - tm[:, None]) ** 2).sum(1)
        b = np.where(var > 1e-9, (wgt * (t - tm[:, None]) * (offset - om[:, None])).sum(1) / np.maximum(var, 1e-9), 0.0)
        a = om - b * tm
        fit = a[:, None] + b[:, None] * t  # (4, m)
        keep = ok & (np.abs(offset - fit) < 0.75)
    return np.stack([a, a + b], axis=1), keep.sum(1)


def touches_border(quad: np.ndarray, w: int, h: int, margin: float) -> bool:
    return bool(np.any(quad[:, 0] < margin) or np.any(quad[:, 1] < margin)
                or np.any(quad[:, 0] > w - 1 - margin) or np.any(quad[:, 1] > h - 1 - margin))


def side_ratio(quad: np.ndarray) -> float:
    sides = np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)
    a, b = (sides[0] + sides[2]) / 2, (sides[1] + sides[3]) / 2
    return float(min(a, b) / max(a, b, 1e-9))
