"""Card-face masks: which pixels could belong to a card face, cut into regions along edges.

A card face is the brightest, least saturated thing on most tables, but on a white table it is
no brighter than the table, and touching cards merge into one bright blob. Intensity edges
(card borders, their shadows) separate both cases, so the face mask is cut along a dilated
edge map before regions are taken (see localise.py for what is done with them).
"""

from __future__ import annotations

from concurrent.futures import Future

import cv2
import numpy as np

from . import npfast
from .quad_fit import contour_areas

CHROMA_WEIGHT = 1.2  # how much colourfulness (max - min channel) counts against whiteness
MAX_CAST = 30.0  # the most colour cast (max - min channel) that a light gives a white card
CLIPPED_L = 245  # a grey level above which a white pixel has lost its tint to clipping
MAX_HOLE_FRAC = 0.25  # a hole in the face mask larger than this share of the frame is table, not a card's picture


def light_chroma(bgr: np.ndarray) -> np.ndarray:
    """(h, w, 2) uint8: lightness (grey level) and chroma (max - min of B, G, R) per pixel.

    A cheap stand-in for Lab (OpenCV's 8-bit Lab conversion costs several milliseconds)."""
    b, g, r = cv2.split(bgr)
    chroma = cv2.subtract(cv2.max(cv2.max(b, g), r), cv2.min(cv2.min(b, g), r))
    return cv2.merge([cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), chroma])  # (np.dstack: the same, slower)


def grey_blur_of(lab: np.ndarray) -> np.ndarray:
    """(h, w) uint8: the lightness smoothed by a 3x3 Gaussian (what the edge detectors take)."""
    return cv2.GaussianBlur(lab[:, :, 0], (3, 3), 0)


def white_cast(lab: np.ndarray) -> float:
    """Median chroma of the brightest tenth of the frame: the colour cast of its whites."""
    return _bright_chroma(lab, unclipped=False)


def unclipped_cast(lab: np.ndarray) -> float:
    """Median chroma of the brightest tenth of the frame's pixels that are not blown out.

    A coloured light tints a white card in proportion to its brightness, except where the
    card is so bright that every channel clips: there the tint is gone. When the light
    varies across the table, the brightest tenth (white_cast) can all be clipped while the
    cards in the dimmer part still carry the full tint."""
    return _bright_chroma(lab, unclipped=True)


def _bright_chroma(lab: np.ndarray, unclipped: bool) -> float:
    """Median chroma of the brightest tenth of a sparse sample of the frame (of its pixels under
    CLIPPED_L, if unclipped), at most MAX_CAST: a frame whose brightest parts are coloured has no
    white to read."""
    sub = lab[::4, ::4]  # a sparse sample is plenty for two percentiles
    light = sub[:, :, 0]
    ok = light < CLIPPED_L if unclipped else np.ones(light.shape, bool)
    if not np.any(ok):
        return 0.0
    bright = ok & (light > npfast.percentile(light[ok] if unclipped else light, 90))
    cast = float(np.median(sub[:, :, 1][bright])) if np.any(bright) else 0.0
    return min(cast, MAX_CAST)


def _face_mask(lab: np.ndarray, cast: float) -> tuple:
    """(mask, strict mask or None), (h, w) uint8 0/255: pixels bright and grey enough to be a
    card face. The strict mask (plain Otsu) is there when it differs much from the mask: on a
    pale table it keeps the whiter cards and drops the table."""
    l_chan = lab[:, :, 0].astype(np.float32)
    chroma = lab[:, :, 1].astype(np.float32)
    # Remove the global colour cast (cast: white_cast(lab); warm light makes white cards
    # yellowish) before the grey test.
    score = np.clip(l_chan - CHROMA_WEIGHT * np.maximum(chroma - cast, 0), 0, 255).astype(np.uint8)  # (h, w)
    otsu, _ = cv2.threshold(score, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    high = float(npfast.percentile(l_chan[::4, ::4], 99))
    # Otsu alone splits a white table from its cards; cap it relative to the brightest pixels.
    thr = min(otsu, 0.62 * high)
    # Uneven light: where the local white (a max filter over about a card) is darker than the
    # frame's, lower the threshold with it, so cards in a dim corner still count as white.
    h, w = score.shape
    tiny = cv2.resize(score, (max(1, w // 8), max(1, h // 8)), interpolation=cv2.INTER_AREA)
    local = cv2.GaussianBlur(cv2.dilate(tiny, np.ones((7, 7), np.uint8)), (0, 0), 2.0)
    local = cv2.resize(local, (w, h), interpolation=cv2.INTER_LINEAR)  # (h, w) uint8
    strict = ((score > otsu) * 255).astype(np.uint8) if otsu > thr + 25 else None
    return _above_local(score, local, thr), strict


def _above_local(score: np.ndarray, local: np.ndarray, thr: float) -> np.ndarray:
    """(h, w) uint8 0/255: score > min(thr, max(0.75 local, 0.35 thr)), the threshold taken in
    float32 per pixel. local is uint8, so the threshold has 256 values: one table of the
    least score that passes, and one compare (the same mask as the float32 arithmetic)."""
    levels = np.arange(256, dtype=np.float32)
    thr_of = np.minimum(thr, np.maximum(0.75 * levels, 0.35 * thr))  # (256,) float32, as per pixel
    least = np.floor(thr_of).astype(np.int64) + 1  # an integer score passes iff it is >= this
    if least.max() > 255:  # nothing passes there: no uint8 table holds that
        return ((score > thr_of[local]) * 255).astype(np.uint8)
    return cv2.compare(score, cv2.LUT(local, least.astype(np.uint8)), cv2.CMP_GE)


def fill_holes(mask: np.ndarray, max_area: float | None = None) -> np.ndarray:
    """The mask (h, w) uint8 0/255 with its enclosed dark holes (pips, court pictures) filled,
    each no larger than max_area px (a dark table ringed by pale surroundings is no card's hole).

    The rule is OpenCV's contour hierarchy's, the one every threshold here was chosen with: the
    holes' contours drawn filled together, so the dark inside an even number of them stays dark
    (the pip of a card lying in a hole). Floods of the dark from the frame's edge give the same
    (_odd_holes), where tracing a contour round every speck of table texture costs several times
    more; the contours are traced only where a hole may be larger than max_area.
    """
    padded = cv2.copyMakeBorder(mask, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    holes, enclosed = _odd_holes(padded)
    # a hole's contour runs through the mask pixels round it, so its area is at most that of the
    # hole and the islands in it dilated by one pixel: when all of those are within max_area,
    # each hole is
    if holes is not None and (max_area is None or
                              cv2.countNonZero(cv2.dilate(enclosed, np.ones((3, 3), np.uint8))) <= max_area):
        return mask | holes[1:-1, 1:-1]
    contours, hier = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    filled = mask.copy()
    if hier is None:
        return filled
    inner = [contours[i] for i in np.flatnonzero(hier[0][:, 3] >= 0)]  # contours with a parent
    areas = contour_areas(inner)
    top = np.inf if max_area is None else max_area
    cv2.drawContours(filled, [inner[i] for i in np.flatnonzero((areas > 0) & (areas <= top))], -1, 255,
                     thickness=cv2.FILLED)
    return filled


def _odd_holes(padded: np.ndarray, depth: int = 8) -> tuple:
    """(the dark inside an odd number of bright rings, all that any ring encloses), uint8 0/255,
    of a mask with a dark one-pixel frame; (None, ...) if rings nest deeper than `depth`.

    The holes are the dark a flood from the frame does not reach (4-connected, as the holes of
    8-connected regions are); the islands, the bright regions a second flood (8-connected) from
    there does not reach, lie in holes. The dark inside the islands' own odd rings is inside an
    even number of the mask's rings: E(mask) = holes(mask) minus E(islands)."""
    outside = padded.copy()
    cv2.floodFill(outside, None, (0, 0), 255, flags=4)  # 255: the mask and the dark reaching the frame
    holes = cv2.bitwise_not(outside)
    cv2.floodFill(outside, None, (0, 0), 128, flags=8)  # that dark and the bright regions touching it
    islands = cv2.compare(outside, 255, cv2.CMP_EQ)  # the bright regions left lie in holes
    if not cv2.countNonZero(islands):
        return holes, holes
    enclosed = cv2.compare(outside, 128, cv2.CMP_NE)  # the holes and their islands
    if depth == 0:
        return None, enclosed
    inner, _ = _odd_holes(islands, depth - 1)
    return (None if inner is None else holes & ~inner), enclosed


def edge_map(grey_blur: np.ndarray) -> np.ndarray:
    """(h, w) uint8 0/255: Canny edges of the smoothed lightness, with low thresholds so that a
    white card's border on a white table shows."""
    return cv2.Canny(grey_blur, 12, 36, L2gradient=True)


def region_masks(lab: np.ndarray, cast: float | None = None, grey_blur: np.ndarray | None = None,
                 edges: np.ndarray | Future | None = None) -> tuple:
    """(face mask, face mask with its holes filled, [masks of candidate card regions]), (h, w)
    uint8: the face mask cut along all edges, and the face mask with holes filled cut along
    edges that are not those of the holes (and the latter again for the strict face mask,
    when there is one). cast: white_cast(lab), grey_blur: grey_blur_of(lab), edges:
    edge_map(grey_blur) or its Future, when the caller has them already.

    The first mask is right for white tables; the second for court cards, whose thin white
    frame the first breaks into pieces (glyph edges near the border cut it), but it can leak on
    white tables where a glyph touches a border shadow. Quads from both are pooled and
    deduplicated.
    """
    face, strict = _face_mask(lab, white_cast(lab) if cast is None else cast)
    biggest = MAX_HOLE_FRAC * face.shape[0] * face.shape[1]
    kernel = np.ones((3, 3), np.uint8)
    filled = fill_holes(face, biggest)
    if isinstance(edges, Future):  # computed beside the face mask (localise.py)
        edges = edges.result()
    elif edges is None:
        edges = edge_map(grey_blur if grey_blur is not None else grey_blur_of(lab))
    holes = cv2.dilate(filled & ~face, kernel)
    outer_edges = edges & ~holes  # card borders and seams, not pips or court pictures
    # one Hough pass per frame: the seam segments serve every mask below
    seams = _seam_segments(outer_edges & cv2.erode(filled, kernel), edges.shape)
    out = _cut_masks(face, filled, edges | seams, outer_edges | seams, biggest)
    if strict is not None:
        strict_filled = fill_holes(strict, biggest)
        strict_holes = cv2.dilate(strict_filled & ~strict, kernel)
        out += _cut_masks(strict, strict_filled, edges | seams, (edges & ~strict_holes) | seams, biggest)[1:]
    return face, filled, out


def _cut_masks(face: np.ndarray, filled: np.ndarray, cuts: np.ndarray, outer_cuts: np.ndarray,
               max_hole: float) -> list:
    kernel = np.ones((3, 3), np.uint8)
    plain = face & ~cv2.dilate(cuts, kernel)
    # court cards: every hole filled (glyphs too), cut along the edges away from the holes,
    # and small breaks closed, so the frame line and the glyphs near the border cannot cut the
    # thin white margin apart (touching cards this merges are split again by size or shape)
    court = filled & ~cv2.dilate(outer_cuts, kernel)
    court = fill_holes(cv2.morphologyEx(court, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)), max_hole)
    return [cv2.morphologyEx(m, cv2.MORPH_OPEN, kernel) for m in (plain, court)]


def _seam_segments(inner: np.ndarray, shape: tuple) -> np.ndarray:
    """(h, w) uint8: straight segments drawn through dashed edges (inner: the edge pixels
    inside the face mask).

    Where two cards touch or one lies on another, the border between them is often only a
    faint, broken line; a probabilistic Hough transform joins its pieces so the cut is closed.
    """
    h, w = shape
    out = np.zeros(shape, np.uint8)
    min_len = max(12, int(0.03 * max(h, w)))
    segs = cv2.HoughLinesP(inner, 1, np.pi / 180, threshold=12, minLineLength=min_len, maxLineGap=8)
    if segs is None:
        return out
    # every segment as a two-point polyline: the same pixels as one cv2.line call each
    cv2.polylines(out, list(segs.reshape(-1, 2, 2)), False, 255, 1)
    return out
