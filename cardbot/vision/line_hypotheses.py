"""Cards the regions missed, rebuilt from straight edges and the known card size (calibrated frames).

Why: white cards that touch or lie slightly over one another merge into one bright region, and
the seams between them are often too faint to cut it apart. Their outer sides, and the
shadowed edge of a card lying on another, are still straight edges. So every long straight
edge segment in the part of the card area that no found card explains proposes cards of the
known size (63 x 88 mm on the table) lying along it, on its brighter side, flush with either
end; each proposal is scored by how much of its outline sits on an edge of the right polarity
(brighter inward) and kept, best first, when at least three of its sides do and it overlaps no
better card much.
"""

from __future__ import annotations

import cv2
import numpy as np

from .size_prior import inverse, rect_corners, to_image, to_table

SIDE_POINTS = 12  # samples per side when scoring a proposal
SIDE_OK = 0.55  # share of a side's samples on an edge for the side to count as seen
EDGE_MIN = 24.0  # directional Sobel response (8-bit grey, 3x3) that counts as an edge
FAINT_EDGE_MIN = 10.0  # ... as a faint one (a card's rim on another white card)
MAX_SEGMENTS = 80  # longest segments kept (bounds the work on a busy frame)


def overlaps(q: np.ndarray, others: list[np.ndarray], share: float) -> bool:
    """Whether quad q (4, 2) shares more than `share` of its area with any of others."""
    q32 = np.asarray(q, np.float32)
    area = abs(cv2.contourArea(q32))
    return any(cv2.intersectConvexConvex(q32, np.asarray(o, np.float32))[0] > share * area for o in others)


def line_proposals(gray_work: np.ndarray, filled_face: np.ndarray, scale: float, h_img_to_table: np.ndarray,
                   size_mm: tuple[float, float], known_px: list[np.ndarray],
                   blur: np.ndarray | None = None) -> list[tuple]:
    """[(coarse card quad (4, 2) in full-res image px, whether only two sides back it)], best
    first, for cards not in known_px.

    gray_work, filled_face: (h, w) uint8 working-scale grey image and face mask (holes filled);
    scale: working / full px; known_px: outlines already found (full-res px); blur: gray_work
    after a 3x3 Gaussian, when the caller has it (segment.grey_blur_of)."""
    h, w = gray_work.shape
    wmm, hmm = size_mm
    known_mask = np.zeros((h, w), np.uint8)
    for q in known_px:
        cv2.fillConvexPoly(known_mask, np.round(q * scale).astype(np.int32), 255)
    left = filled_face & ~cv2.dilate(known_mask, np.ones((5, 5), np.uint8))
    left = cv2.morphologyEx(left, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    card_px = _card_area_px(h_img_to_table, scale, (w, h), size_mm)
    if cv2.countNonZero(left) < 0.3 * card_px:
        return []  # (the early returns below too: nothing to propose)
    if blur is None:
        blur = cv2.GaussianBlur(gray_work, (3, 3), 0)
    edges = cv2.Canny(blur, 10, 30, L2gradient=True)
    edges &= cv2.dilate(left, np.ones((9, 9), np.uint8))
    min_len = max(10, int(0.45 * np.sqrt(card_px / (hmm / wmm))))  # about half a short side
    segs = cv2.HoughLinesP(edges, 1, np.pi / 180, threshold=max(10, min_len // 2), minLineLength=min_len, maxLineGap=4)
    if segs is None:
        return []
    segs = segs.reshape(-1, 4).astype(np.float64)
    lengths = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    segs = segs[np.argsort(-lengths)[:MAX_SEGMENTS]] / scale  # full-res px
    rects = _proposals_mm(segs, h_img_to_table, size_mm)
    if not len(rects):
        return []
    quads = to_image(inverse(h_img_to_table), rects.reshape(-1, 2)).reshape(-1, 4, 2)  # full px
    gx = cv2.Sobel(blur, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(blur, cv2.CV_32F, 0, 1, ksize=3)
    resp = _side_response(quads * scale, gx, gy)  # (P, 4, m)
    side_share = (resp > EDGE_MIN).mean(2)  # (P, 4)
    seen = side_share >= SIDE_OK
    # the end of a white card lying on another white card often shows only its faint rim
    faint = (resp > FAINT_EDGE_MIN).mean(2) >= SIDE_OK
    inside = _face_share(quads * scale, filled_face)  # (P,)
    three = ((seen.sum(1) >= 3) | ((seen.sum(1) >= 2) & ((seen | faint).sum(1) >= 3))) & (inside >= 0.85)
    # both long (or both short) sides sharp and nothing else: a card in a row of white cards
    # whose ends show no edge; where it lies along them is a guess (its ends are flush with
    # where the segments stop), so such a card is kept only if its index can be read
    strong = side_share >= 0.8
    two = ~three & ((strong[:, 0] & strong[:, 2]) | (strong[:, 1] & strong[:, 3])) & (inside >= 0.95)
    good = three | two
    order = np.argsort(-(side_share.sum(1) + inside + 2.0 * three))  # three-sided ones first
    # drop proposals on found cards and near-copies of better ones; which of two overlapping
    # proposals is the card is left to the refinement (a wrong one may score well coarsely)
    kept: list[np.ndarray] = []
    known = [q.astype(np.float32) for q in known_px]
    known_box = np.array([np.r_[o.min(axis=0), o.max(axis=0)] for o in known]).reshape(-1, 4)  # (K, 4)
    copies: list[np.ndarray] = []
    for i in order[good[order]]:  # (the same order, without visiting the rest)
        q = quads[i].astype(np.float32)
        area = abs(cv2.contourArea(q))
        # outlines whose bounding boxes are apart share no area: intersect only the others
        lo, hi = q.min(axis=0), q.max(axis=0)
        near = np.flatnonzero(~((known_box[:, :2] > hi) | (known_box[:, 2:] < lo)).any(axis=1))
        if any(cv2.intersectConvexConvex(q, known[k])[0] > 0.3 * area for k in near):
            continue
        if any(cv2.intersectConvexConvex(q, o)[0] > 0.8 * area for o in copies):
            continue
        kept.append((quads[i], bool(two[i])))
        copies.append(q)
    return kept


def _card_area_px(h_img_to_table, scale, work_wh, size_mm) -> float:
    """Area (working px) of a card at the middle of the frame."""
    w, h = work_wh
    c = to_table(h_img_to_table, np.array([[w / 2 / scale, h / 2 / scale]]))[0]
    rect = rect_corners(c, np.array([1.0, 0.0]), np.array([0.0, 1.0]), size_mm[0] / 2, size_mm[1] / 2)
    return abs(cv2.contourArea((to_image(inverse(h_img_to_table), rect) * scale).astype(np.float32)))


def _proposals_mm(segs_px: np.ndarray, h_img_to_table: np.ndarray, size_mm) -> np.ndarray:
    """(P, 4, 2) table-mm card rectangles: per segment, each card side it may be (short or
    long), on either side of it, flush with either end of it."""
    wmm, hmm = size_mm
    ends = to_table(h_img_to_table, segs_px.reshape(-1, 2)).reshape(-1, 2, 2)  # (S, 2, 2) mm
    a, b = ends[:, 0], ends[:, 1]
    length = np.linalg.norm(b - a, axis=1)
    out = []
    for side, other in ((wmm, hmm), (hmm, wmm)):
        ok = (length > 0.4 * side) & (length < 1.08 * side)
        if not ok.any():
            continue
        d = (b[ok] - a[ok]) / length[ok, None]  # (S', 2) along the segment
        nrm = np.stack([-d[:, 1], d[:, 0]], 1)
        for start, sign_d in ((a[ok], 1.0), (b[ok], -1.0)):  # flush with one end, running along
            for sign_n in (1.0, -1.0):
                p0 = start
                p1 = start + sign_d * side * d
                p2 = p1 + sign_n * other * nrm
                p3 = p0 + sign_n * other * nrm
                out.append(np.stack([p0, p1, p2, p3], 1))  # (S', 4, 2)
    return np.concatenate(out) if out else np.zeros((0, 4, 2))


def _side_response(quads_w: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """(P, 4, m) how steeply the grey level rises inward at samples along each side (working px)."""
    p = len(quads_w)
    centre = quads_w.mean(1, keepdims=True)  # (P, 1, 2)
    a = quads_w
    b = quads_w[:, [1, 2, 3, 0]]  # (P, 4, 2) side i: corner i -> i+1
    d = b - a
    ln = np.linalg.norm(d, axis=2, keepdims=True) + 1e-9
    nrm = np.stack([-d[..., 1], d[..., 0]], -1) / ln  # (P, 4, 2)
    mid = (a + b) / 2
    flip = np.sign(((centre - mid) * nrm).sum(-1, keepdims=True))  # point the normals inward
    nrm = nrm * np.where(flip == 0, 1.0, flip)
    t = np.linspace(0.12, 0.88, SIDE_POINTS)  # (m,)
    # the samples' u and v apart (contiguous maps for remap; the same sums as on (P, 4, m, 2))
    pu = a[:, :, None, 0] + t * d[:, :, None, 0]  # (P, 4, m)
    pv = a[:, :, None, 1] + t * d[:, :, None, 1]
    nu, nv = nrm[..., 0].reshape(-1, 1), nrm[..., 1].reshape(-1, 1)  # (P*4, 1)
    best = np.full((p, 4, SIDE_POINTS), -np.inf, np.float32)
    for off in (-1.5, 0.0, 1.5):  # a little slack across the side (coarse geometry)
        qu = (pu + off * nrm[:, :, None, 0]).astype(np.float32).reshape(-1, SIDE_POINTS)  # (P*4, m)
        qv = (pv + off * nrm[:, :, None, 1]).astype(np.float32).reshape(-1, SIDE_POINTS)
        sx, sy = _remap_rows(gx, qu, qv), _remap_rows(gy, qu, qv)  # (P*4, m)
        resp = (sx * nu + sy * nv).reshape(p, 4, SIDE_POINTS)
        best = np.maximum(best, resp)
    return best


def _remap_rows(img: np.ndarray, map_u: np.ndarray, map_v: np.ndarray) -> np.ndarray:
    """img sampled bilinearly at (map_u, map_v) (R, C) float32, edges replicated, in blocks
    of rows (cv2.remap takes maps of fewer than 32767 rows)."""
    out = np.empty(map_u.shape, np.float32 if img.dtype == np.float32 else img.dtype)
    for r0 in range(0, len(out), 32000):
        out[r0:r0 + 32000] = cv2.remap(img, map_u[r0:r0 + 32000], map_v[r0:r0 + 32000], cv2.INTER_LINEAR,
                                       borderMode=cv2.BORDER_REPLICATE)
    return out


def sample_bilinear(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """img sampled at pts (R, C, 2) float32 (x, y) -> (R, C), bilinear, edges replicated."""
    return _remap_rows(img, np.ascontiguousarray(pts[..., 0]), np.ascontiguousarray(pts[..., 1]))


def _face_share(quads_w: np.ndarray, face: np.ndarray) -> np.ndarray:
    """(P,) share of a 5 x 5 grid inside each quad (working px) that lies on the face mask."""
    t = (np.arange(5) + 0.5) / 5
    u, v = np.meshgrid(t, t)
    u, v = u.ravel()[None, :, None], v.ravel()[None, :, None]
    a, b, c, d = (quads_w[:, k][:, None, :] for k in range(4))
    pts = (1 - u) * (1 - v) * a + u * (1 - v) * b + u * v * c + (1 - u) * v * d  # (P, 25, 2)
    h, w = face.shape
    ix = np.clip(np.round(pts[..., 0]).astype(int), 0, w - 1)
    iy = np.clip(np.round(pts[..., 1]).astype(int), 0, h - 1)
    inb = (pts[..., 0] >= 0) & (pts[..., 0] < w) & (pts[..., 1] >= 0) & (pts[..., 1] < h)
    return ((face[iy, ix] > 0) & inb).mean(1)
