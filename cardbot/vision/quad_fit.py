"""Quad geometry for the localiser: the hull's best quad, point-in-polygon tests, and snapping
a quad's sides onto sub-pixel image edges."""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np


def poly_area(pts: np.ndarray) -> float:
    return float(abs(cv2.contourArea(pts.astype(np.float32))))


def contour_areas(contours) -> np.ndarray:
    """(N,) float64: cv2.contourArea of every integer contour (K, 1, 2) of a list, in one pass
    (the shoelace sums of integer points are exact, so the values are the same; one call per
    contour costs more than the sum itself on a textured frame's thousands of specks)."""
    if not len(contours):
        return np.zeros(0)
    lens = np.fromiter(map(len, contours), np.intp, len(contours))  # (N,) points per contour
    pts = np.concatenate(contours).reshape(-1, 2).astype(np.int64)  # (M, 2)
    starts = np.zeros(len(lens), np.intp)
    np.cumsum(lens[:-1], out=starts[1:])
    nxt = np.arange(1, len(pts) + 1)
    nxt[starts + lens - 1] = starts  # each contour closes on its first point
    cross = pts[:, 0] * pts[nxt, 1] - pts[nxt, 0] * pts[:, 1]  # (M,) twice the signed area pieces
    return np.abs(np.add.reduceat(cross, starts)) * 0.5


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
    hull_pts = hull.reshape(-1, 2).astype(np.float64)
    hull_area = poly_area(hull_pts)
    centre = hull_pts.mean(axis=0)
    # every side of the polygon as a line (a, b, c) with a unit normal pointing into the hull
    # (indexing, not np.roll or np.stack: at this size their call overhead is most of the cost)
    q = poly[_NEXT[n]]
    lines = np.empty((n, 3))
    lines[:, 0] = poly[:, 1] - q[:, 1]
    lines[:, 1] = q[:, 0] - poly[:, 0]
    lines[:, 2] = poly[:, 0] * q[:, 1] - poly[:, 1] * q[:, 0]
    lines /= np.maximum(np.hypot(lines[:, 0], lines[:, 1]), 1e-12)[:, None]
    lines *= np.where(lines[:, :2] @ centre + lines[:, 2] >= 0, 1.0, -1.0)[:, None]
    dists = lines[:, :2] @ hull_pts.T + lines[:, 2:3]  # (n, P) signed distance of hull points
    tol = 0.025 * perim  # hull points may bulge past the approximated polygon by its epsilon
    ok_line = np.flatnonzero(dists.min(axis=1) > -tol)  # a side must have the whole hull on its inner side
    if len(ok_line) < 4:
        return None
    combos = ok_line[_COMBOS[len(ok_line)]]  # (C, 4) sides in polygon order
    nxt = combos[:, _NEXT[4]]
    # where every pair of lines meets (homogeneous u, v, w), looked up per combination
    a0, a1, a2 = lines[:, 0:1], lines[:, 1:2], lines[:, 2:3]  # (n, 1) each
    b0, b1, b2 = lines[:, 0], lines[:, 1], lines[:, 2]  # (n,) each
    w = (a0 * b1 - a1 * b0)[combos, nxt]  # (C, 4) corner k: sides k and k+1
    finite = (np.abs(w) >= 1e-9).all(1)  # (C,)
    w = np.where(np.abs(w) >= 1e-9, w, 1.0)
    cu = (a1 * b2 - a2 * b1)[combos, nxt] / w  # (C, 4)
    cv = (a2 * b0 - a0 * b2)[combos, nxt] / w
    cu1, cv1 = cu[:, _NEXT[4]], cv[:, _NEXT[4]]  # the next corner
    eu, ev = cu1 - cu, cv1 - cv  # (C, 4) edge k: corner k -> k+1
    turn = eu * ev[:, _NEXT[4]] - ev * eu[:, _NEXT[4]]  # (C, 4)
    convex = (turn > 0).all(1) | (turn < 0).all(1)
    area = 0.5 * np.abs((cu * cv1 - cu1 * cv).sum(1))  # (C,) shoelace
    good = finite & convex & (area <= 3.0 * hull_area)
    if not good.any():
        return None
    best = np.flatnonzero(good)[np.argmin(area[good])]
    return np.column_stack([cu[best], cv[best]])


_NEXT = {k: np.r_[1:k, 0] for k in range(3, 9)}  # index of the next vertex round a k-gon
_COMBOS = {k: np.array(list(itertools.combinations(range(k), 4)), np.intp).reshape(-1, 4) for k in range(4, 9)}


def points_in_polygon(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(P,) bool: which points (P, 2) lie inside or on the border of a simple polygon (N, 2).

    The even-odd crossing rule for all points and edges at once (cv2.pointPolygonTest takes
    one point per call, which costs more than the test itself for a few dozen points)."""
    p = np.asarray(pts, np.float64).reshape(-1, 2)
    pu, pv = p[:, 0:1], p[:, 1:2]  # (P, 1) each; u and v apart: no (P, N, 2) temporaries
    a = np.asarray(poly, np.float64).reshape(-1, 2)  # (N, 2) edge k runs from a[k] to b[k]
    b = np.concatenate([a[1:], a[:1]])
    au, av, bv = a[:, 0], a[:, 1], b[:, 1]
    du, dv = b[:, 0] - au, bv - av  # (N,)
    ru, rv = pu - au, pv - av  # (P, N)
    cross = du * rv - dv * ru  # (P, N)
    # on an edge: collinear with it and between its ends
    dot = ru * du + rv * dv
    len2 = du * du + dv * dv  # (N,) a repeated vertex gives an edge of length 0: no edge
    on_edge = (np.abs(cross) <= 1e-9 * (np.abs(du) + np.abs(dv) + 1.0)) & (dot >= 0) & (dot <= len2) & (len2 > 0)
    # the horizontal ray to the right of each point crosses edge k when the edge straddles v
    straddle = (av > pv) != (bv > pv)  # (P, N)
    upward = dv > 0
    crosses = straddle & ((cross > 0) == upward)
    return (np.count_nonzero(crosses, axis=1) % 2 == 1) | on_edge.any(1)


def order_clockwise(quad: np.ndarray) -> np.ndarray:
    """(4, 2) corners sorted clockwise in the image (v down), starting from any corner."""
    if quad.shape == (4, 2) and quad.dtype == np.float64:
        # the mean as numpy sums a (4, 2) column (in order), without mean()'s call overhead
        cu = (((quad[0, 0] + quad[1, 0]) + quad[2, 0]) + quad[3, 0]) / 4
        cv = (((quad[0, 1] + quad[1, 1]) + quad[2, 1]) + quad[3, 1]) / 4
    else:
        cu, cv = quad.mean(axis=0)
    ang = np.arctan2(quad[:, 1] - cv, quad[:, 0] - cu)
    return quad[np.argsort(ang)]


def side_lengths(quad: np.ndarray) -> list[float]:
    """The four side lengths of a (4, 2) quad, side i from corner i to i + 1 (the same values
    as np.linalg.norm(quad - quad[[1, 2, 3, 0]], axis=1), with less overhead)."""
    d = quad - quad[_NEXT[4]]  # (4, 2)
    if d.dtype != np.float64:  # numpy works in that type: keep its values
        return list(np.linalg.norm(d, axis=1))
    return [math.sqrt(du * du + dv * dv) for du, dv in d.tolist()]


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
    search = np.asarray(search_px, np.float64)
    outward = np.asarray(outward_px, np.float64)
    k = np.floor(2 * search / 0.5 + 1e-6).astype(int) + 1  # (Q,) profile samples each needs
    if (k == k[0]).all():
        return _refine_batch(gray, quads, search, outward, skip)
    # a batch samples every profile as long as its longest search: group the quads by length
    corners, support, locked = np.empty_like(quads), np.empty(nq), np.empty((nq, 4), bool)
    for kk in np.unique(k):
        g = np.flatnonzero(k == kk)
        corners[g], support[g], locked[g] = _refine_batch(gray, quads[g], search[g], outward[g], skip[g])
    return corners, support, locked


def _refine_batch(gray: np.ndarray, quads: np.ndarray, search: np.ndarray, outward_px: np.ndarray,
                  skip: np.ndarray) -> tuple:
    """refine_quads for one batch, every profile sampled to the batch's longest search."""
    nq = len(quads)
    p0 = quads  # (Q, 4, 2) side i runs from corner i to corner i+1
    p1 = quads[:, _NEXT[4]]
    length = np.linalg.norm(p1 - p0, axis=2)  # (Q, 4)
    d = (p1 - p0) / np.maximum(length, 1e-9)[..., None]
    n = np.stack([-d[..., 1], d[..., 0]], axis=2)  # (Q, 4, 2) inward normals (clockwise, v down)
    # the middle half of each side: the corner indices (glyphs near the edge) stay out of it
    t = _SIDE_T  # (m,)
    m = len(t)
    k = int(np.floor(2 * search.max() / 0.5 + 1e-6)) + 1
    s = np.arange(k) * 0.5 - search[:, None]  # (Q, k) offsets along the normal, 0.5 px apart
    valid = s <= search[:, None] + 1e-6  # (Q, k) shorter searches use fewer samples
    pts = p0[:, :, None, :] + t[None, None, :, None] * (p1 - p0)[:, :, None, :]  # (Q, 4, m, 2)
    # the sample points, u and v apart (the same sums as on (Q, 4, m, k, 2), in contiguous
    # maps that remap takes without a copy)
    map_u = (pts[..., 0, None] + s[:, None, None, :] * n[:, :, None, None, 0]).astype(np.float32).reshape(-1, k)
    map_v = (pts[..., 1, None] + s[:, None, None, :] * n[:, :, None, None, 1]).astype(np.float32).reshape(-1, k)
    prof = np.empty(map_u.shape, np.float32)  # (Q*4*m, k); remap takes fewer than 32767 rows
    for r0 in range(0, len(prof), 32000):
        prof[r0:r0 + 32000] = cv2.remap(gray, map_u[r0:r0 + 32000], map_v[r0:r0 + 32000], cv2.INTER_LINEAR,
                                        borderMode=cv2.BORDER_REPLICATE)
    prof = prof.reshape(nq, 4, m, k)  # (Q, 4, m, k)
    # signed: brighter going inward (a card is lighter than the table or its own shadow just
    # outside it), so the outer edge of a shadow or a darker neighbour's edge is not taken
    grad = np.maximum(np.diff(prof, axis=3), 0.0)  # (Q, 4, m, k-1)
    grad *= (valid[:, 1:])[:, None, None, :]
    j = np.argmax(grad, axis=3)  # (Q, 4, m)
    last = (valid.sum(1) - 2)[:, None, None]  # (Q, 1, 1) index of the last usable difference
    # the steepest step and its two neighbours on every profile (one flat gather each)
    flat_grad, flat_j = grad.reshape(-1, k - 1), j.reshape(-1)  # (Q*4*m, k-1), (Q*4*m,)
    rows = np.arange(len(flat_j))
    g1 = flat_grad[rows, flat_j].reshape(j.shape)  # (Q, 4, m)
    g0 = flat_grad[rows, np.maximum(flat_j - 1, 0)].reshape(j.shape)
    g2 = flat_grad[rows, np.minimum(flat_j + 1, k - 2)].reshape(j.shape)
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
    lines = _cross3(np.concatenate([a_pt, ones], 2), np.concatenate([b_pt, ones], 2))  # (Q, 4, 3)
    x = _cross3(lines[:, _PREV4], lines)  # (Q, 4, 3) corner i: sides i-1 and i
    good = np.abs(x[..., 2]) >= 1e-9
    corners = np.where(good[..., None], x[..., :2] / np.where(good, x[..., 2], 1.0)[..., None], quads)
    moved = np.linalg.norm(corners - quads, axis=2).max(1) > 3 * search + 2  # (Q,) a runaway fit
    corners[moved] = quads[moved]
    locked[moved] = False
    return corners, locked.sum(1) / 4.0, locked


_SIDE_T = np.linspace(0.25, 0.75, SIDE_SAMPLES)
_PREV4 = np.array([3, 0, 1, 2])


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products along the last axis (..., 3) (np.cross costs more in its checks here)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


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
    lo, hi = quad.min(axis=0), quad.max(axis=0)  # (2,) each: one pass instead of four tests
    return bool(lo[0] < margin or lo[1] < margin or hi[0] > w - 1 - margin or hi[1] > h - 1 - margin)


def side_ratio(quad: np.ndarray) -> float:
    sides = side_lengths(quad)
    a, b = (sides[0] + sides[2]) / 2, (sides[1] + sides[3]) / 2
    return float(min(a, b) / max(a, b, 1e-9))
