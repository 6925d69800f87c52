"""Cards found through a large hole in the face mask (calibrated frames): a court picture, or
a card on a pale table ringed by its shadow; the card is the known-size rectangle centred on
the hole, aligned with the hole or with the strongest straight edges around it."""

from __future__ import annotations

import cv2
import numpy as np

from . import npfast
from .outline import MIN_AREA_FRAC, CardQuad, FrameContext
from .quad_fit import contour_areas, order_clockwise, touches_border
from .size_prior import inverse, rect_corners, to_image, to_table

def court_candidates(ctx: FrameContext) -> list[CardQuad]:
    """Cards seen through a large hole in the face mask: a court picture (centred on the card
    and aligned with it), or, on a pale table, the card itself ringed by its shadow. There the
    card's thin white margin is often cut apart by its glyphs' edges, but the hole stands out;
    the card is the known-size rectangle centred on it (refined onto the edges afterwards)."""
    wmm, hmm = ctx.card_size_mm
    holes = ctx.filled & ~ctx.face
    contours, _ = cv2.findContours(holes, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    h_inv = inverse(ctx.h_img_to_table)
    out = []
    big = contour_areas(contours) >= 0.3 * MIN_AREA_FRAC * ctx.work_size[0] * ctx.work_size[1]
    for c in (contours[i] for i in np.flatnonzero(big)):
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


def _edge_direction_mm(hole: np.ndarray, ctx: FrameContext, h_inv: np.ndarray) -> float | None:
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
    strong = mag > max(20.0, float(npfast.percentile(mag, 85)))
    if strong.sum() < 20:
        return None
    ang = np.degrees(np.arctan2(gy[strong], gx[strong])) % 90.0
    hist = npfast.histogram(ang, 45, 0, 90, mag[strong])  # (np.histogram's counts, exactly)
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
