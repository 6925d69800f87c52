"""Coarse card outlines for one connected region of the face mask (full-resolution px, not
yet refined): its hull's quad when it is one card; with a calibration, the region sorted by its
size on the table (one card, a grid of touching cards, a card partly hidden, or irregular:
watershed pieces and cards rebuilt from its square corners); otherwise split by watershed when
it is no clean quad."""

from __future__ import annotations

import cv2
import numpy as np

from .outline import GOOD_FILL, MAX_AREA_FRAC, MIN_AREA_FRAC, MIN_FILL, MIN_SIDE_RATIO, CardQuad, FrameContext
from .quad_fit import order_clockwise, points_in_polygon, poly_area, quad_from_hull, side_ratio
from .size_prior import TOO_SMALL, classify_region, inverse, table_sides_mm, to_image, to_table

def region_candidates(cnt: np.ndarray, ctx: FrameContext) -> list[CardQuad]:
    """Coarse card quads (full-res px, not yet refined) for one region."""
    sw, sh = ctx.work_size
    area = cv2.contourArea(cnt)
    if area < MIN_AREA_FRAC * sh * sw or area > MAX_AREA_FRAC * sh * sw:
        return []
    if ctx.h_img_to_table is not None:
        return _sized_candidates(cnt, ctx)
    quad = coarse_quad(cnt, ctx)
    if quad is not None and quad.fill >= GOOD_FILL:
        return [quad]
    pieces = [q for c in split_region(cnt, ctx.small_bgr)
              if (q := coarse_quad(c, ctx)) is not None and q.fill >= GOOD_FILL]
    if len(pieces) >= 2:
        return pieces
    return [quad] if quad is not None else []  # one card with part of it hidden under another


def _sized_candidates(cnt: np.ndarray, ctx: FrameContext) -> list[CardQuad]:
    cut = region_cut(cnt, ctx)
    contour_px = cnt.reshape(-1, 2).astype(np.float64) / ctx.scale
    sized = classify_region(contour_px, ctx.h_img_to_table, ctx.card_size_mm, ctx.face_test)
    if sized.kind == "card":
        quad = coarse_quad(cnt, ctx)  # the hull's quad follows perspective better than a rectangle
        if quad is not None:
            a, b = table_sides_mm(quad.corners_px, ctx.h_img_to_table)
            wmm, hmm = ctx.card_size_mm
            if abs(a / wmm - 1) < 0.15 and abs(b / hmm - 1) < 0.15:
                return [quad]
        q = order_clockwise(sized.quads_px[0])
        return [CardQuad(q, coverage(q, contour_px), cut, 0.0)]
    if sized.kind == "grid":
        # touching cards are not hidden, but a grid cell only partly covered is no card
        cells = np.array(sized.quads_px)  # (C, 4, 2)
        return [CardQuad(order_clockwise(q), 1.0, cut, 0.0, "grid")
                for q, share in zip(cells, coverages(cells, contour_px)) if share > 0.85]
    if sized.kind == "reject" and sized.area_cards < TOO_SMALL:
        # a pip, a glyph or a scrap of table: none of its pieces or corners can make a card
        return []
    corners = _corner_candidates(contour_px, ctx, cut)
    if sized.kind == "partial":
        q = order_clockwise(sized.quads_px[0])
        visible = cv2.contourArea(contour_px.astype(np.float32)) / max(poly_area(q), 1e-9)
        return [CardQuad(q, float(min(visible, 0.9)), cut, 0.0, "partial")] + corners
    # an irregular region (cards overlapping at odd angles): try watershed pieces by size,
    # and cards rebuilt from the square corners of the region
    out = corners
    for c in split_region(cnt, ctx.small_bgr):
        piece_px = c.reshape(-1, 2).astype(np.float64) / ctx.scale
        if cv2.contourArea(c) < MIN_AREA_FRAC * ctx.work_size[0] * ctx.work_size[1]:
            continue
        sub = classify_region(piece_px, ctx.h_img_to_table, ctx.card_size_mm, ctx.face_test)
        if sub.kind in ("card", "partial"):
            fill = 1.0 if sub.kind == "card" else 0.85
            out.append(CardQuad(order_clockwise(sub.quads_px[0]), fill, region_cut(c, ctx), 0.0,
                                "region" if sub.kind == "card" else "partial"))
    return out


def _corner_candidates(contour_px: np.ndarray, ctx: FrameContext, cut: bool) -> list[CardQuad]:
    """Card rectangles built on the square corners of an irregular region (a card partly
    under others usually still shows a corner): for each corner of about 90 deg on the table
    with two long enough sides, the known-size card lying either way along them."""
    wmm, hmm = ctx.card_size_mm
    pts = to_table(ctx.h_img_to_table, contour_px)
    poly = cv2.approxPolyDP(pts.astype(np.float32).reshape(-1, 1, 2), 2.5, True).reshape(-1, 2).astype(np.float64)
    n = len(poly)
    if n < 3 or n > 16:
        return []
    # every corner at once: its two sides (to the previous and the next vertex), mm on the table
    ea = np.concatenate([poly[-1:], poly[:-1]]) - poly  # (n, 2) to the previous vertex
    eb = np.concatenate([poly[1:], poly[:1]]) - poly  # ... and to the next
    la, lb = np.linalg.norm(ea, axis=1), np.linalg.norm(eb, axis=1)  # (n,)
    ua, ub = ea / np.maximum(la, 1e-9)[:, None], eb / np.maximum(lb, 1e-9)[:, None]
    square = (la >= 0.25 * wmm) & (lb >= 0.25 * wmm) & (np.abs((ua * ub).sum(1)) <= 0.2)  # within ~12 deg
    # a convex corner of the region: its inside lies between the two sides
    mid = poly + 2.0 * (ua + ub)
    square &= points_in_polygon(mid, pts.astype(np.float32))
    rects = []
    for k in np.flatnonzero(square):
        here = poly[k]
        for da, db in ((hmm, wmm), (wmm, hmm)):
            if la[k] > da * 1.1 or lb[k] > db * 1.1:
                continue
            rects.append([here, here + ub[k] * db, here + ub[k] * db + ua[k] * da, here + ua[k] * da])
    if not rects:
        return []
    quads = to_image(inverse(ctx.h_img_to_table), np.array(rects).reshape(-1, 2)).reshape(-1, 4, 2)  # (R, 4, 2)
    out = []
    for quad, fill in zip(quads, coverages(quads, contour_px)):
        if fill >= 0.45:
            out.append(CardQuad(order_clockwise(quad), float(min(fill, 0.9)), cut, 0.0, "partial"))
    return out


_GRID_T = (np.arange(5) + 0.5) / 5
_GRID_U, _GRID_V = (g.ravel()[:, None] for g in np.meshgrid(_GRID_T, _GRID_T))  # (25, 1) each


def coverages(quads_px: np.ndarray, contour_px: np.ndarray) -> np.ndarray:
    """(Q,) share of each quad (Q, 4, 2) (sampled on a 5 x 5 grid inside it) that lies within
    a region contour (N, 2)."""
    q = np.asarray(quads_px, np.float64)
    a, b, c, d = (q[:, i][:, None, :] for i in range(4))  # (Q, 1, 2) each
    u, v = _GRID_U, _GRID_V
    pts = (1 - u) * (1 - v) * a + u * (1 - v) * b + u * v * c + (1 - u) * v * d  # (Q, 25, 2)
    inside = points_in_polygon(pts.reshape(-1, 2), contour_px.astype(np.float32))
    return inside.reshape(len(q), -1).mean(1)


def coverage(quad_px: np.ndarray, contour_px: np.ndarray) -> float:
    """Share of a quad (4, 2) that lies within a region contour (see coverages)."""
    return float(coverages(np.asarray(quad_px)[None], contour_px)[0])


def region_cut(cnt: np.ndarray, ctx: FrameContext) -> bool:
    sw, sh = ctx.work_size
    x, y, bw, bh = cv2.boundingRect(cnt)
    return x <= 1 or y <= 1 or x + bw >= sw - 1 or y + bh >= sh - 1


def coarse_quad(cnt: np.ndarray, ctx: FrameContext) -> CardQuad | None:
    """The hull quad of a region (full-res px) with its fill, or None if it is no card shape."""
    quad = quad_from_hull(cv2.convexHull(cnt))
    if quad is None:
        return None
    # the region lost about 1.5 working px to the dilated edges all round: allow for it
    qarea = poly_area(quad) - 1.5 * cv2.arcLength(quad.astype(np.float32), True)
    fill = min(cv2.contourArea(cnt) / max(qarea, 1e-9), 1.0)
    if fill < MIN_FILL or side_ratio(quad) < MIN_SIDE_RATIO:
        return None
    return CardQuad(order_clockwise(quad) / ctx.scale, float(fill), region_cut(cnt, ctx), 0.0)


def split_region(cnt: np.ndarray, small_bgr: np.ndarray) -> list:
    """Contours of the pieces of a region that looks like several touching cards.

    The region's distance transform is cut at rising levels until it falls apart into two or
    more cores; a watershed on the image, seeded with the cores, then draws the borders
    between them along the image gradient (the touching edges).
    """
    x, y, bw, bh = cv2.boundingRect(cnt)
    pad = 3
    x0, y0 = max(x - pad, 0), max(y - pad, 0)
    x1, y1 = min(x + bw + pad, small_bgr.shape[1]), min(y + bh + pad, small_bgr.shape[0])
    region = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(region, [cnt - [x0, y0]], -1, 255, thickness=cv2.FILLED, offset=(0, 0))
    dist = cv2.distanceTransform(region, cv2.DIST_L2, 3)  # (bh', bw') float32
    peak = float(dist.max())
    min_core = 0.02 * cv2.contourArea(cnt)
    for level in (0.35, 0.5, 0.65, 0.8):
        cores = (dist > level * peak).astype(np.uint8)
        # label only the cores' bounding box (the same labels, in the same raster order), with
        # Grana's algorithm: several times faster than the default's statistics pass here
        cx, cy, cw, ch = cv2.boundingRect(cores)
        if cw == 0:
            continue
        n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
            cores[cy:cy + ch, cx:cx + cw], 8, cv2.CV_32S, cv2.CCL_GRANA)
        big = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_core]
        if len(big) < 2:
            continue
        lut = np.zeros(n, np.int32)  # core label -> watershed marker (0: unknown)
        lut[big] = np.arange(1, len(big) + 1)
        markers = np.zeros(region.shape, np.int32)
        markers[cy:cy + ch, cx:cx + cw] = lut[labels]
        markers[region == 0] = len(big) + 1  # outside the region: its own basin
        crop = np.ascontiguousarray(small_bgr[y0:y1, x0:x1])
        cv2.watershed(crop, markers)
        out = []
        for k in range(1, len(big) + 1):
            piece = cv2.compare(markers, k, cv2.CMP_EQ)  # (h, w) uint8 0/255
            cs, _ = cv2.findContours(piece, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            if cs:
                out.append(max(cs, key=cv2.contourArea) + [x0, y0])
        return out
    return []
