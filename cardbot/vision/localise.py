"""Find card outlines in a frame: bright low-saturation regions cut apart by edges, fitted with quads.

Why this design: a card face is the brightest, least saturated thing on most tables, but on a
white table it is no brighter than the table, and touching cards merge into one bright blob.
Intensity edges (card borders, their shadows) separate both cases, so the face mask is cut
along a dilated edge map before taking connected regions. Each region is fitted with the
smallest quad whose sides lie on its convex hull (this also rebuilds a corner hidden under
another card), and the quad is then refined at full resolution by fitting lines to sub-pixel
edge points sampled across each side (all quads of a frame in one batch, quad_fit.refine_quads).
With a calibration, what the regions leave unexplained (white cards touching or lying slightly
over one another, whose seams are too faint to cut the region) is searched once more for cards
of the known size along straight edges (line_hypotheses.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .quad_fit import (poly_area, quad_from_hull, side_ratio, touches_border, order_clockwise,
                       refine_quad, refine_quads)
from .segment import region_masks, white_cast, light_chroma

__all__ = ["CardQuad", "find_card_quads", "order_clockwise", "refine_quad"]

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
    # "line" (rebuilt along straight edges), "line2" (the same, on only two opposite sides)


def _dedupe(quads: list, merge_near: bool = False) -> list:
    """Keep the best of quads that describe the same card (or a fragment inside another)."""
    if not quads:
        return []
    areas = np.array([poly_area(q.corners_px) for q in quads])
    whole = areas[[q.fill >= GOOD_FILL for q in quads]]
    if len(whole):  # a partly filled quad much bigger than a whole card is several cards merged
        limit = 1.6 * float(np.median(whole))
        keep = [i for i, q in enumerate(quads) if q.fill >= GOOD_FILL or areas[i] <= limit]
        quads, areas = [quads[i] for i in keep], areas[keep]
    boxes = np.array([[q.corners_px[:, 0].min(), q.corners_px[:, 1].min(),
                       q.corners_px[:, 0].max(), q.corners_px[:, 1].max()] for q in quads])
    centres = np.array([q.corners_px.mean(axis=0) for q in quads])
    order = sorted(range(len(quads)), key=lambda i: -(quads[i].fill + 0.5 * quads[i].edge_support))
    kept: list[int] = []
    for i in order:
        clash = False
        for k in kept:
            if (boxes[i, 0] > boxes[k, 2] or boxes[k, 0] > boxes[i, 2]
                    or boxes[i, 1] > boxes[k, 3] or boxes[k, 1] > boxes[i, 3]):
                continue
            inter, _ = cv2.intersectConvexConvex(quads[i].corners_px.astype(np.float32),
                                                 quads[k].corners_px.astype(np.float32))
            iou = inter / max(areas[i] + areas[k] - inter, 1e-9)
            inside = inter / max(areas[i], 1e-9) if areas[i] <= areas[k] else 0.0  # i is a fragment of k
            # two readings of one card (say, long side across or along) share their centre
            near = merge_near and np.linalg.norm(centres[i] - centres[k]) < 0.3 * math.sqrt(min(areas[i], areas[k]))
            if max(iou, inside) >= 0.6 or near:
                clash = True
                break
        if not clash:
            kept.append(i)
    return [quads[i] for i in kept]


def find_card_quads(image_bgr: np.ndarray, h_img_to_table: np.ndarray | None = None,
                    card_size_mm: tuple[float, float] = (63.0, 88.0)) -> list[CardQuad]:
    """Every card-like outline in the frame, in full-resolution pixels, unsorted.

    With an image->table homography the known card size is used to reject what is not a
    card, to split regions of several touching cards and to complete partly hidden ones.
    """
    h, w = image_bgr.shape[:2]
    scale = min(1.0, WORK_LONG_SIDE_PX / max(h, w))
    small = cv2.resize(image_bgr, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA) \
        if scale < 1 else image_bgr
    sh, sw = small.shape[:2]
    lab = light_chroma(small)  # (sh, sw, 2)
    face, filled, masks = region_masks(lab)
    ctx = _Context(scale, (sw, sh), (w, h), face, filled, small, lab, white_cast(lab), h_img_to_table, card_size_mm)
    coarse: list[CardQuad] = []
    seen: list[tuple] = []  # (bounding box, area) of the regions already looked at
    for mask in masks:
        # CCOMP: cards inside a white table's region are holes of it, so take every outer boundary
        contours, hier = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        if hier is None:
            continue
        for cnt, hh in zip(contours, hier[0]):
            if hh[3] >= 0:
                continue
            area = cv2.contourArea(cnt)
            if area < MIN_AREA_FRAC * sh * sw or area > MAX_AREA_FRAC * sh * sw:
                continue  # (what _region_candidates would refuse first)
            # the masks mostly agree: a region another mask gave already adds nothing
            x, y, bw, bh = cv2.boundingRect(cnt)
            if any(abs(x - b[0]) <= 1 and abs(y - b[1]) <= 1 and abs(bw - b[2]) <= 1 and abs(bh - b[3]) <= 1
                   and abs(area - a) <= 0.02 * a for b, a in seen):
                continue
            seen.append(((x, y, bw, bh), area))
            coarse.extend(_region_candidates(cnt, ctx))
    coarse = _dedupe(coarse)
    if h_img_to_table is not None:
        # hole rectangles are guesses (several per hole): keep all that no clean region
        # candidate already explains, and let the refinement decide between them
        clean = [q for q in coarse if q.fill >= GOOD_FILL]
        coarse.extend(q for q in _court_candidates(ctx) if not any(_same_place(q, c) for c in clean))
    gray = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY)  # full res, for refinement
    refined: list[CardQuad] = []
    coarse = sorted(coarse, key=lambda c: -c.fill)
    for q, snap in zip(coarse, _snap_all(coarse, gray, ctx)):
        # a place already explained by a sharply outlined card needs no second guess
        if any(r.edge_support >= 1.0 and _same_place(q, r) for r in refined):
            continue
        r = _judge(q, *snap, ctx)
        if r is not None and _angles_ok(r.corners_px):
            refined.append(r)
    quads = _dedupe(refined, merge_near=True)
    if h_img_to_table is None:
        return _similar_sizes(quads)
    return _line_cards(quads, gray, ctx)


def _line_cards(found: list[CardQuad], gray: np.ndarray, ctx: _Context) -> list[CardQuad]:
    """found plus the cards the regions missed (merged with touching or overlapping
    neighbours), proposed along straight edges with the known card size and refined like the
    others. A weak outline (rebuilt from a corner, half its sides on edges) does not keep a
    proposal out; a proposal that refines onto three or more edges replaces it."""
    from .line_hypotheses import line_proposals, overlaps

    w, h = ctx.full_size
    weak = [q.kind == "partial" and q.edge_support <= 0.5 for q in found]
    strong = [q for q, wk in zip(found, weak) if not wk]
    weak_quads = [q for q, wk in zip(found, weak) if wk]
    out: list[CardQuad] = []
    props = [CardQuad(order_clockwise(quad), 0.9, touches_border(quad, w, h, 1.0), 0.0, "line2" if two else "line")
             for quad, two in line_proposals(ctx.lab[:, :, 0], ctx.filled, ctx.scale, ctx.h_img_to_table,
                                        ctx.card_size_mm, [q.corners_px for q in strong])]
    for q, snap in zip(props, _snap_all(props, gray, ctx)):
        r = _judge(q, *snap, ctx)
        if r is None or not _angles_ok(r.corners_px):
            continue
        taken = strong + out + ([] if r.edge_support >= 0.75 else weak_quads)
        if any(_same_place(r, o) for o in taken) or overlaps(r.corners_px, [o.corners_px for o in taken], 0.3):
            continue
        if r.edge_support >= 0.75:
            weak_quads = [o for o in weak_quads if not (_same_place(r, o) or overlaps(o.corners_px, [r.corners_px], 0.3))]
        # every side on an edge: nothing lies on it (the card on top of a pair)
        out.append(CardQuad(r.corners_px, 0.95 if r.edge_support >= 1.0 else 0.85, r.cut, r.edge_support, q.kind))
    return strong + weak_quads + out


def _same_place(a: CardQuad, b: CardQuad) -> bool:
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


def _angles_ok(quad: np.ndarray, lo: float = 40.0, hi: float = 140.0) -> bool:
    """Every corner of the quad between lo and hi degrees (a card seen up to ~45 deg oblique)."""
    for i in range(4):
        a, b, c = quad[i - 1], quad[i], quad[(i + 1) % 4]
        u, v = a - b, c - b
        cosang = float(u @ v / max(np.linalg.norm(u) * np.linalg.norm(v), 1e-9))
        if not lo <= math.degrees(math.acos(max(-1.0, min(1.0, cosang)))) <= hi:
            return False
    return True


def _similar_sizes(quads: list[CardQuad]) -> list[CardQuad]:
    """Uncalibrated frames: the cards on one table look about the same size, so drop outlines
    far smaller than the clean whole ones (fragments, pips, patches of pattern)."""
    whole = [poly_area(q.corners_px) for q in quads if q.fill >= GOOD_FILL and not q.cut]
    if len(whole) < 2:
        return quads
    ref = float(np.median(whole))
    return [q for q in quads if poly_area(q.corners_px) >= (0.2 if q.cut else 0.3) * ref]


@dataclass(frozen=True)
class _Context:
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

    def face_test(self, pts_px: np.ndarray) -> np.ndarray:
        p = np.round(np.asarray(pts_px) * self.scale).astype(int)
        sw, sh = self.work_size
        ok = (p[:, 0] >= 0) & (p[:, 0] < sw) & (p[:, 1] >= 0) & (p[:, 1] < sh)
        out = np.zeros(len(p), bool)
        out[ok] = self.face[p[ok, 1], p[ok, 0]] > 0
        return out


def _court_candidates(ctx: _Context) -> list[CardQuad]:
    """Cards seen through a large hole in the face mask: a court picture (centred on the card
    and aligned with it), or, on a pale table, the card itself ringed by its shadow. There the
    card's thin white margin is often cut apart by its glyphs' edges, but the hole stands out;
    the card is the known-size rectangle centred on it (refined onto the edges afterwards)."""
    from .size_prior import rect_corners, to_image, to_table

    wmm, hmm = ctx.card_size_mm
    holes = ctx.filled & ~ctx.face
    contours, _ = cv2.findContours(holes, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    h_inv = np.linalg.inv(ctx.h_img_to_table)
    out = []
    for c in contours:
        if cv2.contourArea(c) < 0.3 * MIN_AREA_FRAC * ctx.work_size[0] * ctx.work_size[1]:
            continue
        pts = to_table(ctx.h_img_to_table, c.reshape(-1, 2).astype(np.float64) / ctx.scale)
        (cx, cy), (ru, rv), theta = cv2.minAreaRect(pts.astype(np.float32))
        short, long_ = sorted((ru, rv))
        if not (0.4 * wmm <= short <= 1.2 * wmm and 0.4 * hmm <= long_ <= 1.2 * hmm):
            continue
        # the picture's outline need not show how the card lies (an octagon, a figure): take
        # the direction of the strongest straight edges around it as well, both ways round
        angles = {round(float(theta), 1)}
        edge_angle = _edge_direction_mm(c, ctx, h_inv)
        if edge_angle is not None:
            angles.add(round(edge_angle, 1))
        for ang in angles:
            t = np.deg2rad(ang)
            axis_u, axis_v = np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])
            for half_u, half_v in ((wmm / 2, hmm / 2), (hmm / 2, wmm / 2)):
                quad = to_image(h_inv, rect_corners((cx, cy), axis_u, axis_v, half_u, half_v))
                out.append(CardQuad(order_clockwise(quad), 0.94, touches_border(
                    quad, ctx.full_size[0], ctx.full_size[1], 1.0), 0.0, "hole"))
    return out


def _edge_direction_mm(hole: np.ndarray, ctx: _Context, h_inv: np.ndarray) -> float | None:
    """Angle (deg, table frame, mod 90) of the dominant straight edges in a window around a
    hole (working-scale contour), from a magnitude-weighted histogram of gradient angles."""
    x, y, bw, bh = cv2.boundingRect(hole)
    pad = max(bw, bh) // 2 + 4
    x0, y0 = max(x - pad, 0), max(y - pad, 0)
    x1, y1 = min(x + bw + pad, ctx.work_size[0]), min(y + bh + pad, ctx.work_size[1])
    patch = ctx.lab[y0:y1, x0:x1, 0].astype(np.float32)
    if patch.size < 16:
        return None
    gx = cv2.Sobel(patch, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(patch, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.hypot(gx, gy)
    # only the ring around the hole: a court picture's own stripes would swamp the card's edges
    inside = np.zeros(patch.shape, np.uint8)
    cv2.drawContours(inside, [hole - [x0, y0]], -1, 255, thickness=cv2.FILLED)
    mag[cv2.dilate(inside, np.ones((5, 5), np.uint8)) > 0] = 0
    strong = mag > max(20.0, float(np.percentile(mag, 85)))
    if strong.sum() < 20:
        return None
    ang = np.degrees(np.arctan2(gy[strong], gx[strong])) % 90.0
    hist, _ = np.histogram(ang, bins=45, range=(0, 90), weights=mag[strong])
    hist = hist + 0.5 * (np.roll(hist, 1) + np.roll(hist, -1))
    a_img = np.radians((np.argmax(hist) + 0.5) * 2.0)
    # carry the image direction onto the table at the hole's centre
    m = cv2.moments(hole)
    if m["m00"] <= 0:
        return None
    c = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]]) / ctx.scale
    pts = np.array([c, c + 20.0 * np.array([np.cos(a_img), np.sin(a_img)])])
    t = cv2.perspectiveTransform(pts.reshape(1, -1, 2), ctx.h_img_to_table)[0]
    d = t[1] - t[0]
    return float(np.degrees(np.arctan2(d[1], d[0])))


def _region_candidates(cnt: np.ndarray, ctx: _Context) -> list[CardQuad]:
    """Coarse card quads (full-res px, not yet refined) for one region."""
    sw, sh = ctx.work_size
    area = cv2.contourArea(cnt)
    if area < MIN_AREA_FRAC * sh * sw or area > MAX_AREA_FRAC * sh * sw:
        return []
    if ctx.h_img_to_table is not None:
        return _sized_candidates(cnt, ctx)
    quad = _coarse_quad(cnt, ctx)
    if quad is not None and quad.fill >= GOOD_FILL:
        return [quad]
    pieces = [q for c in _split_region(cnt, ctx.small_bgr)
              if (q := _coarse_quad(c, ctx)) is not None and q.fill >= GOOD_FILL]
    if len(pieces) >= 2:
        return pieces
    return [quad] if quad is not None else []  # one card with part of it hidden under another


def _sized_candidates(cnt: np.ndarray, ctx: _Context) -> list[CardQuad]:
    from .size_prior import classify_region, table_sides_mm

    cut = _region_cut(cnt, ctx)
    contour_px = cnt.reshape(-1, 2).astype(np.float64) / ctx.scale
    sized = classify_region(contour_px, ctx.h_img_to_table, ctx.card_size_mm, ctx.face_test)
    if sized.kind == "card":
        quad = _coarse_quad(cnt, ctx)  # the hull's quad follows perspective better than a rectangle
        if quad is not None:
            a, b = table_sides_mm(quad.corners_px, ctx.h_img_to_table)
            wmm, hmm = ctx.card_size_mm
            if abs(a / wmm - 1) < 0.15 and abs(b / hmm - 1) < 0.15:
                return [quad]
        q = order_clockwise(sized.quads_px[0])
        return [CardQuad(q, _coverage(q, contour_px), cut, 0.0)]
    if sized.kind == "grid":
        # touching cards are not hidden, but a grid cell only partly covered is no card
        return [CardQuad(order_clockwise(q), 1.0, cut, 0.0, "grid") for q in sized.quads_px
                if _coverage(q, contour_px) > 0.85]
    corners = _corner_candidates(contour_px, ctx, cut)
    if sized.kind == "partial":
        q = order_clockwise(sized.quads_px[0])
        visible = cv2.contourArea(contour_px.astype(np.float32)) / max(poly_area(q), 1e-9)
        return [CardQuad(q, float(min(visible, 0.9)), cut, 0.0, "partial")] + corners
    # an irregular region (cards overlapping at odd angles): try watershed pieces by size,
    # and cards rebuilt from the square corners of the region
    out = corners
    for c in _split_region(cnt, ctx.small_bgr):
        piece_px = c.reshape(-1, 2).astype(np.float64) / ctx.scale
        if cv2.contourArea(c) < MIN_AREA_FRAC * ctx.work_size[0] * ctx.work_size[1]:
            continue
        sub = classify_region(piece_px, ctx.h_img_to_table, ctx.card_size_mm, ctx.face_test)
        if sub.kind in ("card", "partial"):
            fill = 1.0 if sub.kind == "card" else 0.85
            out.append(CardQuad(order_clockwise(sub.quads_px[0]), fill, _region_cut(c, ctx), 0.0,
                                "region" if sub.kind == "card" else "partial"))
    return out


def _corner_candidates(contour_px: np.ndarray, ctx: _Context, cut: bool) -> list[CardQuad]:
    """Card rectangles built on the square corners of an irregular region (a card partly
    under others usually still shows a corner): for each corner of about 90 deg on the table
    with two long enough sides, the known-size card lying either way along them."""
    from .size_prior import to_image, to_table

    wmm, hmm = ctx.card_size_mm
    pts = to_table(ctx.h_img_to_table, contour_px)
    poly = cv2.approxPolyDP(pts.astype(np.float32).reshape(-1, 1, 2), 2.5, True).reshape(-1, 2).astype(np.float64)
    n = len(poly)
    if n < 3 or n > 16:
        return []
    region = pts.astype(np.float32).reshape(-1, 1, 2)
    h_inv = np.linalg.inv(ctx.h_img_to_table)
    out = []
    for k in range(n):
        prev, here, nxt = poly[k - 1], poly[k], poly[(k + 1) % n]
        ea, eb = prev - here, nxt - here
        la, lb = np.linalg.norm(ea), np.linalg.norm(eb)
        if la < 0.25 * wmm or lb < 0.25 * wmm:
            continue
        ua, ub = ea / la, eb / lb
        if abs(float(ua @ ub)) > 0.2:  # not within about 12 deg of square
            continue
        # a convex corner of the region: its inside lies between the two sides
        mid = here + 2.0 * (ua + ub)
        if cv2.pointPolygonTest(region, (float(mid[0]), float(mid[1])), False) < 0:
            continue
        for da, db in ((hmm, wmm), (wmm, hmm)):
            if la > da * 1.1 or lb > db * 1.1:
                continue
            rect = np.array([here, here + ub * db, here + ub * db + ua * da, here + ua * da])
            quad = order_clockwise(to_image(h_inv, rect))
            fill = _coverage(quad, contour_px)
            if fill >= 0.45:
                out.append(CardQuad(quad, float(min(fill, 0.9)), cut, 0.0, "partial"))
    return out


def _coverage(quad_px: np.ndarray, contour_px: np.ndarray) -> float:
    """Share of a quad (sampled on a 5 x 5 grid inside it) that lies within a region contour."""
    t = (np.arange(5) + 0.5) / 5
    a, b, c, d = quad_px
    u, v = np.meshgrid(t, t)
    pts = ((1 - u)[..., None] * (1 - v)[..., None] * a + u[..., None] * (1 - v)[..., None] * b
           + u[..., None] * v[..., None] * c + (1 - u)[..., None] * v[..., None] * d).reshape(-1, 2)
    region = contour_px.astype(np.float32).reshape(-1, 1, 2)
    inside = [cv2.pointPolygonTest(region, (float(x), float(y)), False) >= 0 for x, y in pts]
    return float(np.mean(inside))


def _region_cut(cnt: np.ndarray, ctx: _Context) -> bool:
    sw, sh = ctx.work_size
    x, y, bw, bh = cv2.boundingRect(cnt)
    return x <= 1 or y <= 1 or x + bw >= sw - 1 or y + bh >= sh - 1


def _coarse_quad(cnt: np.ndarray, ctx: _Context) -> CardQuad | None:
    """The hull quad of a region (full-res px) with its fill, or None if it is no card shape."""
    quad = quad_from_hull(cv2.convexHull(cnt))
    if quad is None:
        return None
    # the region lost about 1.5 working px to the dilated edges all round: allow for it
    qarea = poly_area(quad) - 1.5 * cv2.arcLength(quad.astype(np.float32), True)
    fill = min(cv2.contourArea(cnt) / max(qarea, 1e-9), 1.0)
    if fill < MIN_FILL or side_ratio(quad) < MIN_SIDE_RATIO:
        return None
    return CardQuad(order_clockwise(quad) / ctx.scale, float(fill), _region_cut(cnt, ctx), 0.0)


def _refine(q: CardQuad, gray: np.ndarray, ctx: _Context) -> CardQuad | None:
    """Snap a coarse quad onto the image edges; None when the result is no believable card."""
    return _judge(q, *_snap_all([q], gray, ctx)[0], ctx)


def _snap_all(qs: list[CardQuad], gray: np.ndarray, ctx: _Context) -> list[tuple]:
    """(refined (4, 2), support, locked side indices) for every coarse quad, the edge profiles
    of all of them sampled together at each step (see refine_quads)."""
    if not qs:
        return []
    w, h = ctx.full_size
    scale = ctx.scale
    quads = np.array([q.corners_px for q in qs], np.float64)  # (Q, 4, 2)
    skip = np.array([[q.cut and touches_border(np.array([q.corners_px[i], q.corners_px[(i + 1) % 4]]), w, h, 3.0 / scale)
                      for i in range(4)] for q in qs])  # (Q, 4)
    guess = np.array([q.kind in ("hole", "line", "line2") for q in qs])
    # the region sits about 2 working px inside the true edge: search past that, then finely
    # a rectangle guessed from a hole or a line sits off by up to its shadow's width: search wider
    search = np.where(guess, 6.0, 3.0) / scale + 2.0
    refined, support, locked = refine_quads(gray, quads, search, np.where(guess, 0.0, 2.0 / scale), skip)
    again = (support < 1.0) | (search > 6.0)  # a second, finer look (the first search was wide)
    if again.any():
        r2, s2, l2 = refine_quads(gray, refined[again], np.full(again.sum(), 2.0), np.zeros(again.sum()), skip[again])
        refined[again], support[again], locked[again] = r2, s2, l2
    wide = (support < 0.75) & ~guess  # sides that found no edge: look further out once
    if wide.any():
        nw = int(wide.sum())
        rw, sw_, _ = refine_quads(gray, quads[wide], np.full(nw, 8.0 / scale + 2.0), np.zeros(nw), skip[wide])
        r3, s3, l3 = refine_quads(gray, rw, np.full(nw, 2.0), np.zeros(nw), skip[wide])
        better = sw_ > support[wide]
        idx = np.flatnonzero(wide)[better]
        refined[idx], support[idx], locked[idx] = r3[better], s3[better], l3[better]
    return [(refined[i], float(support[i]), tuple(int(k) for k in np.flatnonzero(locked[i]))) for i in range(len(qs))]


def _judge(q: CardQuad, refined: np.ndarray, support: float, locked: tuple, ctx: _Context) -> CardQuad | None:
    """The refined card, or None when the result is no believable card."""
    w, h = ctx.full_size
    if ctx.h_img_to_table is not None and 0.25 < support < 1.0:
        refined = _complete_by_size(refined, locked, ctx)
    cut = q.cut or touches_border(refined, w, h, 1.0)
    out = CardQuad(order_clockwise(refined), q.fill, cut, support, q.kind)
    if ctx.h_img_to_table is not None:
        from .size_prior import table_sides_mm

        a, b = table_sides_mm(out.corners_px, ctx.h_img_to_table)
        wmm, hmm = ctx.card_size_mm
        if not cut and (abs(a / wmm - 1) > 0.2 or abs(b / hmm - 1) > 0.2):
            return None
    # a card has straight edges: a region that is no clean quad, a partly hidden card or a
    # rectangle guessed from the card size must sit on at least two of them, a grid cell
    # (touching cards, whose shared sides can be faint) on one; a clean quad region needs
    # none (a white card on a white table shows hardly any edge)
    guessed = q.kind in ("grid", "hole", "line", "line2")
    need = GRID_NEED if q.kind == "grid" else (0.5 if guessed or q.kind == "partial" or q.fill < GOOD_FILL else 0.0)
    # (a card cut by the image edge may show too few sides, but only a real region gets that
    # benefit: a guessed rectangle at the edge of the frame is as likely table as card)
    if support < need and not (cut and q.kind == "region"):
        return None
    if q.kind == "partial" and q.fill < 0.45:  # too little of it seen to place it
        return None
    if not _margin_is_card(out.corners_px, ctx, support, need_contrast=guessed or q.fill < GOOD_FILL):
        return None
    return out


def _complete_by_size(quad: np.ndarray, locked: tuple, ctx: _Context) -> np.ndarray:
    """Rebuild the sides that found no edge (hidden, or blurred into a neighbour) from a corner
    where two sides did, using the card's known size on the table."""
    from .size_prior import to_image, to_table

    t = to_table(ctx.h_img_to_table, quad)  # (4, 2) mm; side i runs from corner i to i+1
    wmm, hmm = ctx.card_size_mm
    for k in range(4):
        a, b = (k - 1) % 4, k  # the two sides meeting at corner k
        if a in locked and b in locked:
            along_b = t[(k + 1) % 4] - t[k]
            along_a = t[(k - 1) % 4] - t[k]
            lb, la = np.linalg.norm(along_b), np.linalg.norm(along_a)
            if lb < 1e-6 or la < 1e-6:
                return quad
            ub, ua = along_b / lb, along_a / la
            # which of the card's sides is which: the pairing closer to the measured lengths
            pair = (wmm, hmm) if abs(lb - wmm) + abs(la - hmm) <= abs(lb - hmm) + abs(la - wmm) else (hmm, wmm)
            rect = np.empty((4, 2))
            rect[k] = t[k]
            rect[(k + 1) % 4] = t[k] + ub * pair[0]
            rect[(k - 1) % 4] = t[k] + ua * pair[1]
            rect[(k + 2) % 4] = t[k] + ub * pair[0] + ua * pair[1]
            return to_image(np.linalg.inv(ctx.h_img_to_table), rect)
    return quad


def _margin_is_card(quad_px: np.ndarray, ctx: _Context, support: float, need_contrast: bool) -> bool:
    """A card's white margin is grey (low chroma) and, unless its edges are sharp, brighter
    than what lies just outside it (paper, sticky notes and table patches fail this)."""
    q = np.asarray(quad_px) * ctx.scale
    centre = q.mean(axis=0)
    t = np.linspace(0.15, 0.85, 9)
    band_in, band_out = [], []
    for i in range(4):
        p0, p1 = q[i], q[(i + 1) % 4]
        pts = p0 + np.outer(t, p1 - p0)  # (9, 2)
        band_in.append(pts + 0.06 * (centre - pts))
        band_out.append(pts - 0.05 * (centre - pts))
    sw, sh = ctx.work_size
    lab = ctx.lab

    def sample(pts):
        p = np.round(np.vstack(pts)).astype(int)
        p[:, 0] = np.clip(p[:, 0], 0, sw - 1)
        p[:, 1] = np.clip(p[:, 1], 0, sh - 1)
        return lab[p[:, 1], p[:, 0]].astype(np.float32)  # (N, 2)

    inner, outer = sample(band_in), sample(band_out)
    if np.median(inner[:, 1]) > ctx.cast + 30:
        return False
    if not need_contrast:
        return True
    contrast = float(np.median(inner[:, 0]) - np.median(outer[:, 0]))
    return support >= 0.5 or contrast > 10


def _split_region(cnt: np.ndarray, small_bgr: np.ndarray) -> list:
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
        n, labels, stats, _ = cv2.connectedComponentsWithStats(cores)
        big = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_core]
        if len(big) < 2:
            continue
        markers = np.zeros(region.shape, np.int32)
        for k, i in enumerate(big, start=1):
            markers[labels == i] = k
        markers[region == 0] = len(big) + 1  # outside the region: its own basin
        crop = np.ascontiguousarray(small_bgr[y0:y1, x0:x1])
        cv2.watershed(crop, markers)
        out = []
        for k in range(1, len(big) + 1):
            piece = ((markers == k) * 255).astype(np.uint8)
            cs, _ = cv2.findContours(piece, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            if cs:
                out.append(max(cs, key=cv2.contourArea) + [x0, y0])
        return out
    return []


