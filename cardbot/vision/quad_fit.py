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


def refine_quad(gray: np.ndarray, quad: np.ndarray, search_px: float, outward_px: float = 0.0,
                skip_sides: tuple = ()) -> tuple:
    """Move each side onto the strongest nearby edge (sub-pixel) and re-intersect the sides.

    quad is clockwise in the image. A side with too few consistent edge points (a white card on a
    white table, a side hidden under another card) keeps its coarse line, pushed outward by
    outward_px (the segmentation region sits that far inside the true edge).
    Returns (refined (4, 2) corners, fraction of sides that locked onto an edge, the indices of
    those sides).
    """
    quad = np.asarray(quad, dtype=np.float64)
    p0 = quad  # (4, 2) side i runs from corner i to corner i+1
    p1 = np.roll(quad, -1, axis=0)
    length = np.linalg.norm(p1 - p0, axis=1)  # (4,)
    d = (p1 - p0) / np.maximum(length, 1e-9)[:, None]
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)  # (4, 2) inward normals (clockwise quad, v down)
    # the middle half of each side: the corner indices (glyphs near the edge) stay out of it
    t = np.linspace(0.25, 0.75, SIDE_SAMPLES)  # (m,)
    s = np.arange(-search_px, search_px + 1e-6, 0.5)  # (k,)
    pts = p0[:, None, :] + t[None, :, None] * (p1 - p0)[:, None, :]  # (4, m, 2)
    grid = pts[:, :, None, :] + s[None, None, :, None] * n[:, None, None, :]  # (4, m, k, 2)
    flat = grid.reshape(-1, grid.shape[2], 2).astype(np.float32)  # (4m, k, 2)
    prof = cv2.remap(gray, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).reshape(4, len(t), len(s)).astype(np.float32)  # (4, m, k)
    # signed: brighter going inward (a card is lighter than the table or its own shadow just
    # outside it), so the outer edge of a shadow or a darker neighbour's edge is not taken
    grad = np.maximum(np.diff(prof, axis=2), 0.0)  # (4, m, k-1)
    j = np.argmax(grad, axis=2)  # (4, m)
    g1 = np.take_along_axis(grad, j[..., None], 2)[..., 0]
    g0 = np.take_along_axis(grad, np.maximum(j - 1, 0)[..., None], 2)[..., 0]
    g2 = np.take_along_axis(grad, np.minimum(j + 1, grad.shape[2] - 1)[..., None], 2)[..., 0]
    ok = (g1 > 6.0) & (j > 0) & (j < grad.shape[2] - 1)  # (4, m)
    den = g0 - 2 * g1 + g2
    sub = np.where(np.abs(den) > 1e-6, 0.5 * (g0 - g2) / np.where(np.abs(den) > 1e-6, den, 1.0), 0.0)
    offset = s[0] + 0.5 * (j + 0.5 + np.clip(sub, -0.5, 0.5))  # (4, m) a diff sits between samples
    edge_pts = pts + offset[..., None] * n[:, None, :]  # (4, m, 2)
    lines, locked, sides_locked = [], 0, []
    for i in range(4):
        coarse = _line_through(p0[i] - outward_px * n[i], p1[i] - outward_px * n[i])
        if i in skip_sides or length[i] < 8 or ok[i].sum() < 0.5 * len(t):
            lines.append(coarse)
            continue
        line, inliers = _robust_line(edge_pts[i][ok[i]])
        if inliers < 0.4 * len(t):
            lines.append(coarse)
            continue
        locked += 1
        sides_locked.append(i)
        lines.append(line)
    corners = []
    for i in range(4):
        p = _intersect(lines[i - 1], lines[i])
        corners.append(quad[i] if p is None else p)
    out = np.array(corners)
    if np.max(np.linalg.norm(out - quad, axis=1)) > 3 * search_px + 2:
        return quad, 0.0, ()
    return out, locked / 4, tuple(sides_locked)


def _robust_line(pts: np.ndarray) -> tuple:
    """(homogeneous line, number of inliers) fitted to points, refitting without far points."""
    for _ in range(2):
        vx, vy, x0, y0 = cv2.fitLine(pts.astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        dist = np.abs((pts - [x0, y0]) @ np.array([-vy, vx]))
        keep = dist < 0.75
        if keep.sum() < 5 or keep.all():
            break
        pts = pts[keep]
    return np.array([-vy, vx, vy * x0 - vx * y0], dtype=np.float64), int(keep.sum())


def touches_border(quad: np.ndarray, w: int, h: int, margin: float) -> bool:
    return bool(np.any(quad[:, 0] < margin) or np.any(quad[:, 1] < margin)
                or np.any(quad[:, 0] > w - 1 - margin) or np.any(quad[:, 1] > h - 1 - margin))


def side_ratio(quad: np.ndarray) -> float:
    sides = np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)
    a, b = (sides[0] + sides[2]) / 2, (sides[1] + sides[3]) / 2
    return float(min(a, b) / max(a, b, 1e-9))
