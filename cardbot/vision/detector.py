"""The card detector: every card in a frame with its outline, centre, angle, identity and flags.

    from cardbot.vision.detector import detect
    for d in detect(frame_bgr, image_to_table=H):   # H: 3x3 image px -> table mm, or None
        print(d.card, d.center_px, d.center_mm, d.angle_deg, d.confidence, d.flags)

Flags: "cut" (runs off the image: never pick it), "occluded" (another card lies on it or
part of it is hidden), "unreadable" (neither its index nor its face could be read surely:
card is "unknown").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..cards import UNKNOWN
from ..errors import BadInput, CardbotError
from .errors import check_bgr_image
from . import second_core
from .face_read import face_crop, joined_reading, load_face_reader
from .identify import CORNERS, Identifier, corner_crops, load_identifier, pool_reading
from .localise import CardQuad, find_card_quads
from .quad_fit import points_in_polygon
from .snap import NET_SURE

CARD_SIZE_MM = (63.0, 88.0)
SURE = 0.97  # a first corner read at least this confidently needs no second corner
FACE_SURE = 0.9  # a reading the whole face changes must be at least this sure (see _faces_read)
FACE_WEIGHT = 2.0  # the face's say against the corners' (an exponent on its probabilities; dev scenes)
# corner i's neighbours round a quad (indexing: np.roll's call costs more than the work here)
_IDX, _NEXT, _PREV, _OPPOSITE = np.arange(4), np.array([1, 2, 3, 0]), np.array([3, 0, 1, 2]), np.array([2, 3, 0, 1])


@dataclass(frozen=True, eq=False)
class Detection:
    card: str  # "10h", "Qs", ... or "unknown"
    corners_px: np.ndarray  # (4, 2) TL, TR, BR, BL of the upright card (top = the end nearer the image top)
    center_px: tuple[float, float]  # where the diagonals cross (the true centre under perspective)
    angle_deg: float  # counter-clockwise rotation from upright, in (-90, 90]; table frame when calibrated
    confidence: float  # 0..1: the corner indexes' reading (joined with the whole face's where they were unsure)
    flags: tuple[str, ...] = ()  # "cut", "occluded", "unreadable"
    center_mm: tuple[float, float] | None = None  # table mm, when an image->table homography is given

    def to_json(self) -> dict:
        """The `cardbot detect --json` object of this card."""
        obj = {"card": self.card,
               "center_px": [round(float(v), 2) for v in self.center_px],
               "corners_px": [[round(float(x), 2), round(float(y), 2)] for x, y in self.corners_px],
               "angle_deg": round(float(self.angle_deg), 2),
               "confidence": round(float(self.confidence), 4),
               "flags": list(self.flags)}
        if self.center_mm is not None:
            obj["center_mm"] = [round(float(v), 2) for v in self.center_mm]
        return obj


def check_homography(image_to_table: object, image_shape: tuple | None = None) -> np.ndarray | None:
    """The image->table map as a float (3, 3) homography, or raise BadInput saying why.

    Either a 3x3 array, or a callable mapping (N, 2) image px to (N, 2) table mm (for example
    a lens-aware calibration); a callable is sampled on a grid over the frame and fitted with
    the best homography, which the card-size checks use.
    """
    if image_to_table is None:
        return None
    if callable(image_to_table):
        if image_shape is None:
            raise BadInput("a callable image_to_table needs the frame size to be sampled")
        h_img, w_img = image_shape[:2]
        gu, gv = np.meshgrid(np.linspace(0, w_img - 1, 7), np.linspace(0, h_img - 1, 5))
        px = np.stack([gu.ravel(), gv.ravel()], axis=1)  # (35, 2)
        try:
            mm = np.asarray(image_to_table(px), dtype=np.float64).reshape(-1, 2)
        except (ValueError, TypeError, ArithmeticError, CardbotError) as e:
            raise BadInput(f"image_to_table could not map image points to the table ({e}); "
                           "check the calibration") from None
        h, _ = cv2.findHomography(px, mm, 0)
        if h is None:
            raise BadInput("image_to_table maps the frame onto no plane; check the calibration")
        image_to_table = h
    h = np.asarray(image_to_table, dtype=np.float64)
    if h.shape != (3, 3) or not np.all(np.isfinite(h)) or abs(np.linalg.det(h)) < 1e-12:
        raise BadInput(f"image_to_table must be a finite, invertible 3x3 homography (got shape {h.shape}); "
                       "run `cardbot calibrate` or pass None to detect without table coordinates")
    return h


def _apply(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(np.asarray(pts, np.float64).reshape(1, -1, 2), h)[0]


def diagonal_centre(quad: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals of a quad (4, 2): the projected centre of a rectangle."""
    p0, p1, p2, p3 = np.asarray(quad, np.float64)
    d1, d2 = p2 - p0, p3 - p1
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-12:
        return quad.mean(axis=0)
    t = ((p1[0] - p0[0]) * d2[1] - (p1[1] - p0[1]) * d2[0]) / den
    return p0 + t * d1


def upright_corners(quad: np.ndarray, h_img_to_table: np.ndarray | None) -> np.ndarray:
    """Reorder a clockwise quad to TL, TR, BR, BL of the upright card.

    The short sides are the card's top and bottom (measured on the table when calibrated, as
    perspective can make a card look wider than tall); the top is the short side nearer the
    image's top, which puts the angle in (-90, 90].
    """
    q = np.asarray(quad, np.float64)
    pts = _apply(h_img_to_table, q) if h_img_to_table is not None else q
    sides = np.linalg.norm(pts - pts[_NEXT], axis=1)  # side i: corner i -> i+1
    start = 0 if sides[0] + sides[2] <= sides[1] + sides[3] else 1  # side start..start+1 is short
    q = q[(_IDX + start) % 4]  # sides 0 and 2 are now the short ones
    top_mid, bottom_mid = (q[0] + q[1]) / 2, (q[2] + q[3]) / 2
    if top_mid[1] > bottom_mid[1] + 1e-9 or (abs(top_mid[1] - bottom_mid[1]) <= 1e-9 and top_mid[0] > bottom_mid[0]):
        q = q[_OPPOSITE]
    return q


def card_angle_deg(corners: np.ndarray, h_img_to_table: np.ndarray | None) -> float:
    """CCW angle of the card's up axis from upright, in (-90, 90]; table frame when calibrated."""
    if h_img_to_table is not None:
        t = _apply(h_img_to_table, corners)
        up = (t[0] + t[1]) / 2 - (t[2] + t[3]) / 2  # table: y up
        angle = math.degrees(math.atan2(-up[0], up[1]))
    else:
        up = (corners[0] + corners[1]) / 2 - (corners[2] + corners[3]) / 2  # image: v down
        angle = math.degrees(math.atan2(-up[0], -up[1]))
    while angle <= -90.0:
        angle += 180.0
    while angle > 90.0:
        angle -= 180.0
    return angle


def _overlapping(quads: list[CardQuad]) -> list[list[int]]:
    """For each card, the other cards whose outlines overlap it by more than 2 % of its area
    (either may be on top)."""
    polys = [q.corners_px.astype(np.float32) for q in quads]
    areas = [cv2.contourArea(p) for p in polys]
    if not polys:
        return []
    lo = np.array([p.min(axis=0) for p in polys])  # (Q, 2) bounding boxes: outlines whose boxes
    hi = np.array([p.max(axis=0) for p in polys])  # are apart share nothing (no need to intersect)
    apart = ((lo[:, None] > hi[None]) | (hi[:, None] < lo[None])).any(axis=2)  # (Q, Q)
    return [[j for j in range(len(quads)) if j != i and not apart[i, j]
             and cv2.intersectConvexConvex(polys[i], polys[j])[0] > 0.02 * areas[i]] for i in range(len(quads))]


def _occluded(quads: list[CardQuad], on_top: list[list[int]], maybe: list[list[int]]) -> list[bool]:
    """A card is occluded when part of its outline is hidden, a card lies on it (on_top), or a
    card may lie on it (maybe: the order is not known). Of two overlapping cards whose order
    the edges do not tell, both are flagged: a card under another must not look free, while the
    top one flagged by mistake is only read at every visible corner (on the development renders
    this was right more often, and missed fewer cards lying under others, than flagging the
    emptier one only)."""
    return [q.fill < 0.93 or bool(above) or bool(unsure) for q, above, unsure in zip(quads, on_top, maybe)]


EDGE_STEP_PX = 2.0  # how far either side of an outline the grey levels are compared
ON_TOP_RATIO = 1.5  # one card's outline must show this much more edge inside the other's to be on top,
ON_TOP_MARGIN = 2.0  # and at least this many grey levels more (two faint outlines tell nothing)


def _edge_inside(quad: np.ndarray, other: np.ndarray, gray: np.ndarray) -> float | None:
    """Median grey step across quad's outline where it runs inside other (a card's edge shows on
    whatever lies under it, and not at all through a card lying on it); None if it hardly does."""
    q = np.asarray(quad, np.float64)
    t = np.linspace(0.0, 1.0, 48, endpoint=False)
    a, b = q, q[_NEXT]
    pts = (a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]).reshape(-1, 2)  # (192, 2) along the sides
    d = (b - a) / np.maximum(np.linalg.norm(b - a, axis=1, keepdims=True), 1e-9)
    normal = np.repeat(np.stack([-d[:, 1], d[:, 0]], 1), len(t), axis=0)  # (192, 2)
    inside = points_in_polygon(pts, np.asarray(other, np.float64))
    if inside.sum() < 4:
        return None
    p, n = pts[inside], normal[inside]
    h, w = gray.shape
    def grey(xy):
        c = np.clip(np.rint(xy).astype(int), 0, [w - 1, h - 1])
        return gray[c[:, 1], c[:, 0]].astype(np.float32)
    # signed: a real edge steps the same way all along (the card on top is lighter, or casts a
    # shadow), while a picture or pips under the outline step either way
    return float(abs(np.median(grey(p + EDGE_STEP_PX * n) - grey(p - EDGE_STEP_PX * n))))


def _stacking(quads: list[CardQuad], touching: list[list[int]], gray: np.ndarray) -> tuple[list, list]:
    """(on_top, maybe): for each card, the overlapping cards known to lie on it (the top card's
    edge crosses the one under it, whose own edge does not show through) and those whose order
    the outlines do not tell."""
    on_top: list[list[int]] = [[] for _ in quads]
    maybe: list[list[int]] = [list(near) for near in touching]
    pairs = {(min(i, j), max(i, j)) for i, near in enumerate(touching) for j in near}  # (touching is not symmetric)
    for i, j in sorted(pairs):
        e_i = _edge_inside(quads[i].corners_px, quads[j].corners_px, gray)
        e_j = _edge_inside(quads[j].corners_px, quads[i].corners_px, gray)
        if e_i is None or e_j is None:
            continue
        top, under = ((i, j) if e_i > ON_TOP_RATIO * e_j + ON_TOP_MARGIN else
                      (j, i) if e_j > ON_TOP_RATIO * e_i + ON_TOP_MARGIN else (-1, -1))
        if top >= 0:
            on_top[under].append(top)
            maybe[under] = [k for k in maybe[under] if k != top]
            maybe[top] = [k for k in maybe[top] if k != under]
    return on_top, maybe


# where a corner index lies on the upright card (card mm from that corner: x across, y down),
# sampled to tell whether a card lying on top hides it
_INDEX_U, _INDEX_V = (g.ravel() for g in np.meshgrid(np.linspace(2.0, 12.0, 3), np.linspace(2.0, 26.0, 5)))
HIDDEN_SHARE = 0.2  # an index with this share of its area under another card is not read


def _visible_corners(upright: np.ndarray, covers: list[np.ndarray], size_mm: tuple[float, float]) -> tuple:
    """The corners (names of CORNERS) whose index no card in covers (their (4, 2) outlines)
    lies over; all of them when every one is covered (then the reading decides)."""
    if not covers:
        return CORNERS
    w, h = size_mm
    mm_of = {"tl": (_INDEX_U, _INDEX_V), "br": (w - _INDEX_U, h - _INDEX_V),
             "tr": (w - _INDEX_U, _INDEX_V), "bl": (_INDEX_U, h - _INDEX_V)}
    src = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
    card_to_px = cv2.getPerspectiveTransform(src, np.asarray(upright, np.float32))
    keep = []
    for name in CORNERS:
        u, v = mm_of[name]
        pts = cv2.perspectiveTransform(np.stack([u, v], 1).reshape(1, -1, 2).astype(np.float64), card_to_px)[0]
        hidden = np.zeros(len(pts), bool)
        for c in covers:
            hidden |= points_in_polygon(pts, c)
        if hidden.mean() < HIDDEN_SHARE:
            keep.append(name)
    return tuple(keep) if keep else CORNERS


def detect(image_bgr: np.ndarray, image_to_table=None, *,
           identifier: Identifier | None = None, min_confidence: float = 0.6,
           card_size_mm: tuple[float, float] = CARD_SIZE_MM, thorough: bool = False) -> list[Detection]:
    """Find and read every card in a BGR frame, sorted top-to-bottom then left-to-right.

    image_to_table: None, a 3x3 image px -> table mm homography, or a callable mapping (N, 2)
    px to (N, 2) mm; with it, the known card size helps to find cards and center_mm is set
    (through the callable itself when one is given, so lens distortion is respected).
    thorough (calibrated frames): also search the whole table for cards of the known size on
    straight edges (cards in piles, on pale tables); see benchmarks/results/detect*.md for what
    it finds and costs.
    """
    image = check_bgr_image(image_bgr)
    h_img_to_table = check_homography(image_to_table, image.shape)
    to_mm = image_to_table if callable(image_to_table) else None
    ident = identifier if identifier is not None else load_identifier()
    quads = find_card_quads(image, h_img_to_table, card_size_mm, thorough)
    touching = _overlapping(quads)
    if any(touching):
        on_top, maybe = _stacking(quads, touching, cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    else:
        on_top, maybe = [[] for _ in quads], touching
    covering = [a + b for a, b in zip(on_top, maybe)]
    occluded = _occluded(quads, on_top, maybe)
    uprights = [upright_corners(q.corners_px, h_img_to_table) for q in quads]

    # the top-left index first (all four corners when part of the card is hidden); the
    # opposite corner only where that first reading is not already sure (saves half the
    # network's work on a clear table). On a hidden card, no index that another card's outline
    # covers: it is hidden, or shows that card's own index (which lies on top is not always known)
    which = [_visible_corners(uprights[i], [quads[j].corners_px for j in covering[i]], card_size_mm) if occ
             else CORNERS[:1] for i, occ in enumerate(occluded)]
    crops = [corner_crops(image, c, card_size_mm, w) for c, w in zip(uprights, which)]
    readings, probs = _read(ident, crops, min_confidence, keep_probs=True)
    # the outlines that seemed to cover an index may be rough guesses: where the rest read
    # nothing, read every corner after all
    blind = [i for i, r in enumerate(readings) if r.card == UNKNOWN and which[i] != CORNERS and occluded[i]]
    if blind:
        again = _read(ident, [corner_crops(image, uprights[i], card_size_mm, CORNERS) for i in blind], min_confidence)
        for i, r in zip(blind, again):
            if r.card != UNKNOWN:
                readings[i], which[i] = r, CORNERS
    unsure = [i for i, r in enumerate(readings) if not occluded[i] and r.confidence < SURE]
    if unsure:
        # the first corner's probabilities are kept: only the opposite corner is new work
        more = [corner_crops(image, uprights[i], card_size_mm, CORNERS[1:2]) for i in unsure]
        _, extra = _read(ident, more, min_confidence, keep_probs=True)
        for i, (rank_p, suit_p) in zip(unsure, extra):
            first_rank, first_suit = probs[i]
            readings[i] = _pool(np.concatenate([first_rank, rank_p]), np.concatenate([first_suit, suit_p]),
                                min_confidence)
            which[i] = CORNERS[:2]
    # an almost square outline (a stretched photo, a steep view) may have its long side
    # wrong: where no index was seen, read the card turned by 90 degrees too
    retry = [i for i, r in enumerate(readings) if r.index_seen < 0.5]
    if retry:
        turned = {i: uprights[i][_PREV] for i in retry}
        again = _read(ident, [corner_crops(image, turned[i], card_size_mm, which[i]) for i in retry],
                      min_confidence)
        for i, r in zip(retry, again):
            if r.index_seen > readings[i].index_seen and r.confidence > readings[i].confidence:
                readings[i] = r
                uprights[i] = upright_corners_turned(turned[i])
    # a card the network marks may be outlined a few px off: where it read nothing, read it
    # again from outlines shifted and turned a little, and keep the surest reading if it is sure
    # (SURE: the best of 27 tries at a lower confidence was as often wrong as right on the
    # development scenes)
    for i in [i for i, (q, r) in enumerate(zip(quads, readings)) if r.card == UNKNOWN and q.kind == "net"]:
        got = _read(ident, [corner_crops(image, v, card_size_mm, which[i]) for v in _nudged(uprights[i])],
                    min_confidence)
        best = max(got, key=lambda r: r.confidence)
        if best.card != UNKNOWN and best.confidence >= SURE:
            readings[i] = best
    _faces_read(image, uprights, readings, card_size_mm, min_confidence)
    dets = []
    for q, corners, reading, occ in zip(quads, uprights, readings, occluded):
        if reading.card == UNKNOWN and _guessed(q):
            continue
        flags = tuple(f for f, on in (("cut", q.cut), ("occluded", occ), ("unreadable", reading.card == UNKNOWN)) if on)
        centre = diagonal_centre(corners)
        centre_mm = None
        if h_img_to_table is not None:
            c = (np.asarray(to_mm(centre[None]), np.float64).reshape(2) if to_mm is not None
                 else _apply(h_img_to_table, centre[None])[0])
            centre_mm = (float(c[0]), float(c[1]))
        corners.setflags(write=False)
        dets.append(Detection(reading.card, corners, (float(centre[0]), float(centre[1])),
                              card_angle_deg(corners, h_img_to_table), reading.confidence, flags, centre_mm))
    dets.sort(key=lambda d: (round(d.center_px[1] / 40.0), d.center_px[0]))
    return dets


def _faces_read(image: np.ndarray, uprights: list, readings: list, card_size_mm: tuple[float, float],
                min_confidence: float) -> None:
    """Where the corners are unsure (below SURE), join their reading with the whole face's
    (face_read.py), in place. A change of card must be FACE_SURE; a reading the face contradicts
    without being sure becomes unknown. Without the face reader's weights, nothing changes."""
    unsure = [i for i, r in enumerate(readings) if r.confidence < SURE]
    faces = load_face_reader() if unsure else None
    if faces is None:
        return
    rank_p, suit_p = faces.probabilities(np.stack([face_crop(image, uprights[i], card_size_mm) for i in unsure]))
    for k, i in enumerate(unsure):
        joined = joined_reading(readings[i], rank_p[k], suit_p[k], min_confidence, FACE_WEIGHT)
        if joined.card == readings[i].card or joined.confidence >= FACE_SURE:
            readings[i] = joined
        elif readings[i].card != UNKNOWN:  # two views that disagree: say so rather than guess
            readings[i] = replace(joined, card=UNKNOWN)


def _guessed(q: CardQuad) -> bool:
    """Whether an outline rests on little evidence: rebuilt from one corner of a region (a
    card under others, or a square patch of table cloth) or from two parallel edges, with no
    side on an image edge (cut by the frame or not), or guessed by size (along straight edges, or as a cell of a block
    of touching cards) and then found on only half its sides or fewer.
    Such an outline is reported only when its index can be read; a real card that is not
    read almost always shows a cleaner outline too (at least one sharp side and its region).
    A card the finder network is sure of is no guess, read or not (where the edges say little,
    its outline is the network's: snap.judge), nor is an outline where it marks such a card."""
    if q.net_score >= NET_SURE:  # the finder network's card, or an outline where it marks one
        return False
    if q.kind == "net":
        return True
    return (q.kind in ("partial", "line2", "vote") or q.edge_support == 0.0
            or (q.kind == "line" and q.edge_support <= 0.5) or (q.kind == "grid" and q.edge_support <= 0.5))


NUDGE_SHARE = 0.05  # of the short side: how far _nudged shifts an outline along each card axis
NUDGE_DEG = 2.0  # and how far it turns it


def _nudged(corners: np.ndarray) -> list[np.ndarray]:
    """The outline (4, 2) shifted by 0 and +-NUDGE_SHARE short sides along each of its axes and
    turned by 0 and +-NUDGE_DEG about its centre (27 outlines, the unchanged one among them)."""
    q = np.asarray(corners, np.float64)
    c = q.mean(axis=0)
    u, v = q[1] - q[0], q[3] - q[0]  # along the top side, down the left side
    step = NUDGE_SHARE * min(np.linalg.norm(u), np.linalg.norm(v))
    u, v = u / max(np.linalg.norm(u), 1e-9), v / max(np.linalg.norm(v), 1e-9)
    out = []
    for deg in (0.0, -NUDGE_DEG, NUDGE_DEG):
        a = np.radians(deg)
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        turned = (q - c) @ rot.T + c
        out.extend(turned + step * (i * u + j * v) for i in (0, -1, 1) for j in (0, -1, 1))
    return out


def upright_corners_turned(corners: np.ndarray) -> np.ndarray:
    """Corners read with the long side across: keep TL..BL as read, top nearer the image top."""
    q = np.asarray(corners, np.float64)
    top_mid, bottom_mid = (q[0] + q[1]) / 2, (q[2] + q[3]) / 2
    return q[_OPPOSITE] if top_mid[1] > bottom_mid[1] else q


def _read(ident: Identifier, crops: list[np.ndarray], min_confidence: float, keep_probs: bool = False):
    """One reading per card from its corner crops (K, H, W, 3), all cards in one forward pass;
    with keep_probs, also each card's (rank (K, 14), suit (K, 5)) probabilities."""
    if not crops:
        return ([], []) if keep_probs else []
    rank_p, suit_p = _probabilities(ident, np.concatenate(crops))
    out, probs, k = [], [], 0
    for c in crops:
        probs.append((rank_p[k:k + len(c)], suit_p[k:k + len(c)]))
        out.append(_pool(*probs[-1], min_confidence))
        k += len(c)
    return (out, probs) if keep_probs else out


SPLIT_CROPS = 4  # from this many crops, half are read on the second core (paired timing: less time from 4)


def _probabilities(ident: Identifier, crops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ident.probabilities(crops), the first half read on the detector's second core."""
    if len(crops) < SPLIT_CROPS or not second_core.enabled():
        return ident.probabilities(crops)
    half = len(crops) // 2
    first = second_core.submit(ident.probabilities, crops[:half])
    rank_b, suit_b = ident.probabilities(crops[half:])
    rank_a, suit_a = first.result()
    return np.concatenate([rank_a, rank_b]), np.concatenate([suit_a, suit_b])


def _pool(rank_p: np.ndarray, suit_p: np.ndarray, min_confidence: float):
    """One card's reading from its corners (K, 14), (K, 5): pooled, or, where the corners
    disagree, the one corner that reads sure when no other sure corner says otherwise (a
    corner may show a neighbour's index lying over it, or a shadow, and spoil the pool)."""
    pooled = pool_reading(rank_p, suit_p, min_confidence)
    if pooled.card != UNKNOWN or len(rank_p) < 2:
        return pooled
    singles = [pool_reading(rank_p[i:i + 1], suit_p[i:i + 1], min_confidence) for i in range(len(rank_p))]
    sure = [r for r in singles if r.confidence >= SURE]
    if sure and all(r.card == sure[0].card for r in sure):
        return max(sure, key=lambda r: r.confidence)
    return pooled
