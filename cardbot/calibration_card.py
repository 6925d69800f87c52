"""Measure the centre of the one calibration card on an otherwise clear table, to sub-pixel precision.

Why not the general detector: calibration needs one centre per point, better than half a
millimetre, on any table colour, and no card identity. A frame of the empty table taken at the
start (the "background") makes finding the card trivial on any table: the card is what changed.
Its outline is then fitted precisely: edge points are searched across each side of a rough quad
(away from the rounded corners), undistorted when the lens is known, fitted with straight lines,
and the centre is where the diagonals of the four line intersections cross (the projected centre
of a rectangle, exact under perspective).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

PointMap = Callable[[np.ndarray], np.ndarray]  # (N, 2) px -> (N, 2) px

MIN_AREA_FRAC = 0.0008  # a card covers at least this share of the frame
MAX_AREA_FRAC = 0.25
SPECK_FRAC = 0.00015  # smaller changed regions are sensor noise
GROUP_GAP_FRAC = 0.012  # pieces of one card's outline lie closer than this share of the width
MIN_FILL = 0.15  # of its hull a changed region must cover (a broken white ring covers little)
MAX_EDGE_RMS_PX = 1.0  # a card's sides are straight: fitted edge points scatter ~0.1-0.3 px
LOOSE_SEARCH_PX = 9.0  # edge search either side of a loosely placed rough side
MIN_BRIGHTER = 6.0  # grey levels (after smoothing) a card must be brighter than the empty table


@dataclass(frozen=True)
class CardCentre:
    center_px: tuple[float, float]  # in the raw (distorted) frame
    corners_px: np.ndarray  # (4, 2) fitted corners, raw frame, clockwise
    area_px: float  # of the changed region
    edge_rms_px: float  # scatter of the edge points about the fitted lines (quality)


@dataclass(frozen=True)
class CardSearch:
    cards: tuple[CardCentre, ...]  # card-like regions found, largest first
    others: int  # changed regions that are not card-shaped (a hand, the arm, a shadow)

    def describe(self) -> str:
        extra = f" and {self.others} other change(s)" if self.others else ""
        return f"{len(self.cards)} card(s){extra}"


def find_card_centres(image_bgr: np.ndarray, background_bgr: Optional[np.ndarray] = None,
                      undistort: Optional[PointMap] = None, distort: Optional[PointMap] = None) -> CardSearch:
    """Every card-shaped region that differs from the background (or, with no background, every
    bright low-saturation region). `undistort`/`distort` map raw <-> undistorted px when the
    camera intrinsics are known, so the sides are fitted as straight lines where they are straight."""
    import cv2

    img = np.asarray(image_bgr)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 BGR image, got {img.shape} {img.dtype}")
    h, w = img.shape[:2]
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    grey = cv2.GaussianBlur(grey, (0, 0), 1.0)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    edges = (gx, gy, undistort, distort)
    if background_bgr is None:
        hsv = cv2.cvtColor(cv2.GaussianBlur(img, (0, 0), 1.5), cv2.COLOR_BGR2HSV)
        score = cv2.subtract(hsv[:, :, 2], hsv[:, :, 1])  # bright and unsaturated
        _, mask = cv2.threshold(score, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        return _search(mask, edges, loose=False)
    bg = np.asarray(background_bgr)
    if bg.shape != img.shape:
        raise ValueError(f"background {bg.shape} and frame {img.shape} differ in size")
    a = cv2.GaussianBlur(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), (0, 0), 1.5).astype(np.float32)
    b = cv2.GaussianBlur(cv2.cvtColor(bg, cv2.COLOR_BGR2GRAY), (0, 0), 1.5).astype(np.float32)
    change = a - b  # (H, W)
    limit = max(MIN_BRIGHTER, 5.0 * 1.4826 * float(np.median(np.abs(change))))  # above sensor noise
    # A card is brighter than the table it covers and its shadow is darker, so first only
    # "brighter" counts: the region is the card itself.
    found = _search((change > limit).astype(np.uint8), edges, loose=False)
    if found.cards:
        return found
    # On a table about as white as the card its margin barely changes; its print and its dark edge
    # do. Any change then counts; the shadow widens the region a little on one side, so the sides
    # are searched wider and the edges (not the region) place them.
    return _search((np.abs(change) > limit).astype(np.uint8), edges, loose=True)


def _search(mask: np.ndarray, edges, loose: bool) -> CardSearch:
    """The card-shaped regions of a change mask, each fitted to the image's edges."""
    import cv2

    gx, gy, undistort, distort = edges
    h, w = mask.shape
    # Open removes noise specks; a wide close joins a card's white margin into one ring even where
    # the print inside is darker than the table (a bright table), and the outer contour fills it.
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (11, 11)))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cards, others = [], 0
    for points, filled_area in _group_pieces(contours, (h, w)):
        if filled_area < MIN_AREA_FRAC * w * h:
            continue  # specks of noise
        rough = _rough_quad(points, filled_area)
        if filled_area > MAX_AREA_FRAC * w * h or rough is None or _touches_border(rough[0], w, h):
            others += 1
            continue
        quad, loose_quad = rough
        wide = loose or loose_quad
        fitted = _refine(quad, gx, gy, undistort, search_px=LOOSE_SEARCH_PX if wide else 5.0)
        if fitted is not None and wide:  # search again, narrowly, from the sides just found
            fitted = _refine(distort(fitted[0]) if distort is not None else fitted[0], gx, gy, undistort)
        if fitted is None or fitted[1] > MAX_EDGE_RMS_PX:
            others += 1  # its sides are not straight edges: a piece of the print, not a card's outline
            continue
        corners_u, rms = fitted
        centre_u = _diagonal_centre(corners_u)
        back = distort if distort is not None else (lambda p: p)
        corners_px = back(corners_u)
        centre_px = back(centre_u[None])[0]
        cards.append(CardCentre((float(centre_px[0]), float(centre_px[1])), corners_px, filled_area, rms))
    cards.sort(key=lambda c: -c.area_px)
    return CardSearch(tuple(cards), others)


def _group_pieces(contours, shape_hw: tuple[int, int]) -> list[tuple[np.ndarray, float]]:
    """(points, filled area) per group of nearby changed regions. On a table nearly as white as the
    card only parts of its margin differ from the background, and the white ring can break into
    pieces; pieces closer than GROUP_GAP_FRAC of the frame width are one object."""
    import cv2

    h, w = shape_hw
    pieces = [c for c in contours if cv2.contourArea(c) >= SPECK_FRAC * w * h]
    if len(pieces) <= 1:
        return [(c.reshape(-1, 2), float(cv2.contourArea(c))) for c in pieces]
    filled = np.zeros((h, w), np.uint8)
    cv2.drawContours(filled, pieces, -1, 1, thickness=cv2.FILLED)
    gap = max(3, int(round(GROUP_GAP_FRAC * w)))
    bridged = cv2.dilate(filled, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * gap + 1, 2 * gap + 1)))
    _, labels = cv2.connectedComponents(bridged)
    groups: dict[int, list] = {}
    for c in pieces:
        u, v = c.reshape(-1, 2)[0]
        groups.setdefault(int(labels[v, u]), []).append(c)
    return [(np.concatenate([c.reshape(-1, 2) for c in cs]), float(sum(cv2.contourArea(c) for c in cs)))
            for cs in groups.values()]


def _rough_quad(points: np.ndarray, filled_area: float) -> Optional[tuple[np.ndarray, bool]]:
    """Four corners (clockwise) of a convex, card-shaped group of outline points and whether they are
    only loosely placed, or None when it is not card-shaped."""
    import cv2

    hull = cv2.convexHull(points.reshape(-1, 1, 2).astype(np.int32))
    hull_area = float(cv2.contourArea(hull))
    # On a table nearly as bright as the card only its white margin shows as "brighter": a ring,
    # maybe broken by the print, so its outline can be concave; the hull's shape decides instead.
    if hull_area <= 0 or filled_area / hull_area < MIN_FILL:
        return None  # mostly empty inside its hull: not one object
    perimeter = cv2.arcLength(hull, True)
    quad = None
    for eps in (0.01, 0.02, 0.03, 0.05, 0.08):
        approx = cv2.approxPolyDP(hull, eps * perimeter, True)
        if len(approx) == 4:
            quad = approx.reshape(4, 2).astype(np.float64)
            break
    loose = quad is None or cv2.contourArea(quad.astype(np.float32)) / hull_area < 0.85
    if loose:
        # A corner lost in a pale table cuts the hull there; the smallest enclosing rectangle still
        # sits within a few pixels of the card's sides, close enough for a wider edge search.
        box = cv2.boxPoints(cv2.minAreaRect(hull)).astype(np.float64)
        if hull_area / max(float(cv2.contourArea(box.astype(np.float32))), 1.0) < 0.75:
            return None
        quad = box
    sides = np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)
    short, long = min(sides[0] + sides[2], sides[1] + sides[3]), max(sides[0] + sides[2], sides[1] + sides[3])
    if short / long < 0.4:
        return None  # a pen, not a card
    centre = quad.mean(axis=0)
    angles = np.arctan2(quad[:, 1] - centre[1], quad[:, 0] - centre[0])
    return quad[np.argsort(angles)], loose  # clockwise in the image (v down)


def _touches_border(quad: np.ndarray, w: int, h: int, margin: float = 3.0) -> bool:
    return bool(np.any(quad[:, 0] < margin) or np.any(quad[:, 1] < margin)
                or np.any(quad[:, 0] > w - 1 - margin) or np.any(quad[:, 1] > h - 1 - margin))


def _refine(quad: np.ndarray, gx: np.ndarray, gy: np.ndarray, undistort: Optional[PointMap],
            search_px: float = 5.0) -> Optional[tuple[np.ndarray, float]]:
    """Fit a line to sub-pixel edge points along each side; corners are the lines' intersections."""
    lines, scatter = [], []
    centre = quad.mean(axis=0)
    for i in range(4):
        a, b = quad[i], quad[(i + 1) % 4]
        length = float(np.linalg.norm(b - a))
        if length < 12:
            return None
        along = (b - a) / length
        normal = np.array([-along[1], along[0]])
        if normal @ (centre - a) > 0:
            normal = -normal  # pointing out of the card
        ts = np.linspace(0.18, 0.82, max(8, int(length * 0.64 / 2)))  # away from the rounded corners
        offsets = np.arange(-search_px, search_px + 0.25, 0.5)  # (K,)
        base = a[None] + ts[:, None] * (b - a)[None]  # (M, 2)
        probe = base[:, None, :] + offsets[None, :, None] * normal[None, None, :]  # (M, K, 2)
        g = _sample(gx, probe) * normal[0] + _sample(gy, probe) * normal[1]  # (M, K) gradient across
        g = np.abs(g)
        k = np.argmax(g, axis=1)  # (M,)
        ok = (k > 0) & (k < len(offsets) - 1)
        rows = np.arange(len(k))[ok]
        k = k[ok]
        g0, g1, g2 = g[rows, k - 1], g[rows, k], g[rows, k + 1]
        den = g0 - 2 * g1 + g2
        sub = np.where(np.abs(den) > 1e-9, 0.5 * (g0 - g2) / np.where(np.abs(den) > 1e-9, den, 1.0), 0.0)
        strength_ok = g1 > 0.25 * np.median(g1) if len(g1) else np.zeros(0, bool)
        pts = base[rows] + ((offsets[k] + np.clip(sub, -0.5, 0.5) * 0.5) * 1.0)[:, None] * normal[None]
        pts = pts[strength_ok]
        if len(pts) < 6:
            return None
        if undistort is not None:
            pts = undistort(pts)
        line, rms = _fit_line(pts)
        if line is None:
            return None
        lines.append(line)
        scatter.append(rms)
    corners = []
    for i in range(4):
        p = _intersect(lines[i - 1], lines[i])
        if p is None:
            return None
        corners.append(p)
    return np.array(corners), float(np.sqrt(np.mean(np.square(scatter))))


def _sample(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples of img at (..., 2) points (u, v); outside the image reads 0."""
    h, w = img.shape
    u, v = pts[..., 0], pts[..., 1]
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    u0c, v0c = np.clip(u0, 0, w - 2), np.clip(v0, 0, h - 2)
    inside = (u0 >= 0) & (v0 >= 0) & (u0 < w - 1) & (v0 < h - 1)
    val = (img[v0c, u0c] * (1 - fu) * (1 - fv) + img[v0c, u0c + 1] * fu * (1 - fv)
           + img[v0c + 1, u0c] * (1 - fu) * fv + img[v0c + 1, u0c + 1] * fu * fv)
    return np.where(inside, val, 0.0)


def _fit_line(pts: np.ndarray) -> tuple[Optional[tuple[np.ndarray, np.ndarray]], float]:
    """Total-least-squares line (point, direction), refitted once without points > 3 sigma (and > 1 px) off."""
    keep = np.ones(len(pts), bool)
    for _ in range(3):
        sel = pts[keep]
        if len(sel) < 6:
            return None, float("inf")
        mean = sel.mean(axis=0)
        _, _, vt = np.linalg.svd(sel - mean)
        direction, normal = vt[0], vt[1]
        dist = (pts - mean) @ normal  # (N,)
        sigma = float(np.sqrt(np.mean(dist[keep] ** 2)))
        new_keep = np.abs(dist) <= max(3.0 * sigma, 1.0)
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return (mean, direction), sigma


def _intersect(l1, l2) -> Optional[np.ndarray]:
    (p, d), (q, e) = l1, l2
    den = d[0] * e[1] - d[1] * e[0]
    if abs(den) < 1e-6:
        return None
    t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / den
    return p + t * d


def _diagonal_centre(corners: np.ndarray) -> np.ndarray:
    p0, p1, p2, p3 = corners
    line = _intersect((p0, p2 - p0), (p1, p3 - p1))
    return corners.mean(axis=0) if line is None else line
