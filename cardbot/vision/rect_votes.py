"""Cards of the known size found by voting on the table's straight edges (calibrated frames).

Why: where the face mask fails (a white table, a cluster of overlapping cards that forms one
region no card fits), the card borders still show as straight edges, brighter on the card's
side. Seen from above, every card is the same 63 x 88 mm rectangle, so the frame is warped to
a top view of the table at RES_PX_PER_MM, and for each direction the unexplained edges run in
(the peaks of their orientation histogram, modulo 90 deg) the view is turned so that such cards
are upright; there, the share of each side of a card-size box that lies on an edge of the
right polarity is a box filter of a polarity map, so every position is scored at once. Boxes
with three sides on edges (the fourth may be under another card) are proposed, best first;
refinement and the judge (snap.py) then decide, as for the other guessed outlines.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .outline import FrameContext
from .size_prior import inverse, rect_corners, to_image
from .snap import margin_is_grey

RES_PX_PER_MM = 0.5  # top view resolution: a card is 32 x 44 px (enough to vote on; refinement is exact)
EDGE_MIN = 16.0  # 3x3 Sobel response (8-bit grey) of a card border in the top view
SIDE_OK = 0.6  # share of a side (its middle 80 %: the corners are rounded) on an edge
MAX_ANGLES = 6  # edge directions tried per frame
MIN_DIRECTION_SIDES = 1.5  # a direction is tried when this many short card sides' worth of strong edge runs in it
MAX_OUT = 16  # proposals handed on to refinement, best first
MAX_VIEW_MM = 1500.0  # the top view covers at most this much table each way (very oblique frames)
SLACK_PX = 1  # edges are widened by this much across (calibration and size errors)
MIN_SCORE = 2.2  # summed graded side strength (0..4) of a proposal
MAX_CANDIDATES = 300  # best boxes compared with each other (bounds the work on a busy frame)


def rect_proposals(ctx: FrameContext, known_px: list[np.ndarray], max_out: int = MAX_OUT) -> list[np.ndarray]:
    """Coarse card quads (4, 2) in full-resolution px, best first, that no known outline
    (full px) explains (a calibrated frame: ctx.h_img_to_table)."""
    gray_work = ctx.grey_blur if ctx.grey_blur is not None else ctx.lab[:, :, 0]
    view = _top_view(gray_work, ctx.scale, ctx.h_img_to_table)
    if view is None:
        return []
    img, valid, px_to_view, view_to_mm = view
    # the known cards (their borders, pips and pictures) vote for nothing: a box reusing a known
    # border is no new card, and one lying much over a known card is refused later anyway
    known = np.zeros(img.shape, np.uint8)
    for q in known_px:
        pts = np.round(cv2.perspectiveTransform(np.asarray(q, np.float64).reshape(1, -1, 2), px_to_view)[0])
        cv2.fillConvexPoly(known, pts.astype(np.int32), 255)
        cv2.polylines(known, [pts.astype(np.int32)], True, 255, thickness=3)
    usable = (valid > 0) & (known == 0)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    strong = (cv2.magnitude(gx, gy) > 2.0 * EDGE_MIN) & usable
    angles = _edge_directions(gx[strong], gy[strong], MIN_DIRECTION_SIDES * min(ctx.card_size_mm) * RES_PX_PER_MM)
    wmm, hmm = ctx.card_size_mm
    usable_u8 = usable.astype(np.uint8) * 255
    found = []  # (score, centre in table mm (2,), the box's x axis on the table (2,), across mm, along mm)
    for ang in angles:
        turned, back = _turn(img, ang)
        inside = _turn(usable_u8, ang)[0] > 128
        sides = _polarity_maps(cv2.Sobel(turned, cv2.CV_32F, 1, 0, ksize=3),
                               cv2.Sobel(turned, cv2.CV_32F, 0, 1, ksize=3), inside)
        # the turned view's x axis is the view's (cos, sin); the view's v runs down the table's y
        ux = np.array([math.cos(ang), -math.sin(ang)])
        for across_mm, along_mm in ((wmm, hmm), (hmm, wmm)):
            peaks = _peaks(*_box_votes(sides, across_mm * RES_PX_PER_MM, along_mm * RES_PX_PER_MM),
                           min(across_mm, along_mm) * RES_PX_PER_MM)
            if len(peaks):
                centres = cv2.transform(peaks[None, :, 1:3][..., ::-1].astype(np.float64), back)  # (1, P, 2) view x, y
                centres_mm = cv2.perspectiveTransform(centres, view_to_mm)[0]
                found.extend((sc, c, ux, across_mm, along_mm) for sc, c in zip(peaks[:, 0], centres_mm))
    if not found:
        return []
    found.sort(key=lambda t: -t[0])
    rects = [rect_corners(c_mm, ux, np.array([ux[1], -ux[0]]), across_mm / 2, along_mm / 2)
             for _, c_mm, ux, across_mm, along_mm in found[:MAX_CANDIDATES]]
    known_mm = [cv2.perspectiveTransform(np.asarray(q, np.float64).reshape(1, -1, 2), ctx.h_img_to_table)[0]
                for q in known_px]
    kept: list[np.ndarray] = []
    for rect in rects:
        if any(_overlap_share(rect, o) > 0.5 for o in kept) or any(_overlap_share(rect, o) > 0.5 for o in known_mm):
            continue
        kept.append(rect)
        if len(kept) >= max_out:
            break
    if not kept:
        return []
    quads = to_image(inverse(ctx.h_img_to_table), np.array(kept).reshape(-1, 2)).reshape(-1, 4, 2)
    # a card's margin is grey: boxes on a coloured cloth's stripes are not cards
    return [q for q in quads if margin_is_grey(q, ctx)]


def _top_view(gray_work: np.ndarray, scale: float, h_img_to_table: np.ndarray) -> tuple | None:
    """(view uint8, valid mask, full px -> view px 3x3, view px -> table mm 3x3) of the table
    the frame shows, or None."""
    h, w = gray_work.shape
    box = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64) / scale
    mm = cv2.perspectiveTransform(box.reshape(1, -1, 2), h_img_to_table)[0]
    if not np.all(np.isfinite(mm)):
        return None
    lo = np.maximum(mm.min(axis=0), -MAX_VIEW_MM)
    hi = np.minimum(mm.max(axis=0), MAX_VIEW_MM)
    if np.any(hi - lo < 20):
        return None
    r = RES_PX_PER_MM
    mm_to_view = np.array([[r, 0, -r * lo[0]], [0, -r, r * hi[1]], [0, 0, 1]], np.float64)  # view v runs down -y
    px_to_view = mm_to_view @ h_img_to_table
    work_to_view = px_to_view @ np.diag([1 / scale, 1 / scale, 1.0])
    size = (int(math.ceil((hi[0] - lo[0]) * r)), int(math.ceil((hi[1] - lo[1]) * r)))
    view = cv2.warpPerspective(gray_work, work_to_view, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    valid = cv2.warpPerspective(np.full_like(gray_work, 255), work_to_view, size, flags=cv2.INTER_NEAREST,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    valid = cv2.erode(valid, np.ones((5, 5), np.uint8))  # no votes from the frame's own border
    return view, valid, px_to_view, np.linalg.inv(mm_to_view)


def _edge_directions(gx: np.ndarray, gy: np.ndarray, min_px: float) -> list[float]:
    """Up to MAX_ANGLES directions (rad, in [0, pi/2)), modulo 90 deg, in which at least min_px
    more edge pixels run (within +-2 deg) than run in a typical direction (texture runs every way)."""
    if len(gx) < min_px:
        return []
    deg = np.degrees(np.arctan2(gy, gx)) % 90.0
    hist = np.bincount(np.minimum(deg.astype(int), 89), minlength=90).astype(np.float64)
    hist = np.convolve(np.r_[hist[-2:], hist, hist[:2]], np.ones(5), mode="valid")  # circular, +-2 deg
    excess = hist - np.median(hist)
    out = []
    for _ in range(MAX_ANGLES):
        k = int(np.argmax(excess))
        if excess[k] < min_px:
            break
        idx = np.arange(k - 2, k + 3)  # the peak's centre of mass (sub-degree)
        wts = hist[idx % 90]
        out.append(math.radians((float((idx * wts).sum() / max(wts.sum(), 1e-9)) + 0.5) % 90.0))
        excess[np.arange(k - 4, k + 5) % 90] = -np.inf
    return out


def _turn(img: np.ndarray, ang: float):
    """img turned by -ang (so edges at ang become axis-aligned) on a canvas that holds it all,
    and the 2x3 map from turned px back to img px."""
    h, w = img.shape
    c, s = math.cos(ang), math.sin(ang)
    nw, nh = int(math.ceil(w * abs(c) + h * abs(s))), int(math.ceil(w * abs(s) + h * abs(c)))
    fwd = cv2.getRotationMatrix2D((w / 2, h / 2), math.degrees(ang), 1.0)
    fwd[:, 2] += ((nw - w) / 2, (nh - h) / 2)
    turned = cv2.warpAffine(img, fwd, (nw, nh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return turned, cv2.invertAffineTransform(fwd)


def _polarity_maps(gx: np.ndarray, gy: np.ndarray, inside: np.ndarray) -> list[tuple]:
    """Per side of an upright box (left, right, top, bottom): (hit, graded, vertical) float32
    maps of edges brightening towards the box's inside: hit 0/1 (widened by SLACK_PX across),
    graded 0..1 (the response over 2 EDGE_MIN, so that votes peak on the edge itself)."""
    k = np.ones((1, 2 * SLACK_PX + 1), np.uint8)
    out = []
    for g, sign, vertical in ((gx, 1.0, True), (gx, -1.0, True), (gy, 1.0, False), (gy, -1.0, False)):
        resp = g * sign  # a copy: g is shared by two sides
        resp[~inside] = 0.0
        hit = cv2.dilate((resp > EDGE_MIN).view(np.uint8), k if vertical else k.T).astype(np.float32)
        graded = np.clip(resp * (0.5 / EDGE_MIN), 0.0, 1.0)
        out.append((hit, graded, vertical))
    return out


def _box_votes(sides: list[tuple], across: float, along: float):
    """(score, sides seen) maps: for a box `across` px wide (x) and `along` px tall (y) centred
    at each pixel, the summed graded strength of its four sides (0..4), and how many sides have
    at least SIDE_OK of their middle on an edge."""
    lv, lh = max(3, int(0.8 * along)) | 1, max(3, int(0.8 * across)) | 1
    dx, dy = int(round(across / 2)), int(round(along / 2))
    h, w = sides[0][0].shape
    score = np.zeros((h, w), np.float32)
    seen = np.zeros((h, w), np.uint8)
    for (hit, graded, vertical), (sr, sc) in zip(sides, ((0, -dx), (0, dx), (-dy, 0), (dy, 0))):
        size = (1, lv) if vertical else (lh, 1)
        share = cv2.boxFilter(hit, -1, size, normalize=True, borderType=cv2.BORDER_CONSTANT)
        strength = cv2.boxFilter(graded, -1, size, normalize=True, borderType=cv2.BORDER_CONSTANT)
        # the side of the box centred at (r, c) lies at (r + sr, c + sc)
        score += _shift(strength, -sr, -sc)
        seen += _shift(share, -sr, -sc) >= SIDE_OK
    return score, seen


def _shift(a: np.ndarray, dr: int, dc: int) -> np.ndarray:
    """out[r, c] = a[r - dr, c - dc] (zeros shifted in)."""
    out = np.zeros_like(a)
    h, w = a.shape
    r0, r1 = max(dr, 0), h + min(dr, 0)
    c0, c1 = max(dc, 0), w + min(dc, 0)
    if r1 > r0 and c1 > c0:
        out[r0:r1, c0:c1] = a[r0 - dr:r1 - dr, c0 - dc:c1 - dc]
    return out


def _peaks(score: np.ndarray, seen: np.ndarray, short_px: float) -> np.ndarray:
    """(P, 3) [score, row, col] of the local maxima among boxes with three or more sides on edges."""
    s = np.where(seen >= 3, score, 0).astype(np.float32)
    if not s.any():
        return np.zeros((0, 3))
    win = max(3, int(0.3 * short_px)) | 1
    top = cv2.dilate(s, np.ones((win, win), np.uint8))
    rows, cols = np.nonzero((s >= MIN_SCORE) & (s >= top))
    return np.stack([s[rows, cols], rows, cols], axis=1).astype(np.float64)


def _overlap_share(a: np.ndarray, b: np.ndarray) -> float:
    """The share of convex polygon a's area that convex polygon b covers."""
    inter, _ = cv2.intersectConvexConvex(a.astype(np.float32), b.astype(np.float32))
    return inter / max(abs(cv2.contourArea(a.astype(np.float32))), 1e-9)
