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
of the known size along straight edges (line_hypotheses.py) and where the finder network marks
a card's centre (finder.py: it sees white cards on white tables and cards half under others).

The stages live in their own modules: segment.py (face masks and regions),
region_candidates.py and court_candidates.py (coarse outlines), snap.py (refinement and the
judgement of each outline), line_hypotheses.py; this module runs them and deduplicates.
"""

from __future__ import annotations

import dataclasses
import math
from concurrent.futures import Future

import cv2
import numpy as np

from . import second_core
from .court_candidates import court_candidates
from .finder import finder_proposals
from .line_hypotheses import line_proposals, overlaps
from .outline import (GOOD_FILL, MAX_AREA_FRAC, MIN_AREA_FRAC, WORK_LONG_SIDE_PX, CardQuad, FrameContext,
                      angles_ok, centre_and_short, same_place)
from .rect_votes import rect_proposals
from .quad_fit import contour_areas, order_clockwise, poly_area, refine_quad, touches_border
from .region_candidates import region_candidates
from .segment import edge_map, grey_blur_of, light_chroma, region_masks, unclipped_cast, white_cast
from .snap import NET_SURE, judge, snap_all

__all__ = ["CardQuad", "find_card_quads", "order_clockwise", "refine_quad"]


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
    corners = np.array([q.corners_px for q in quads], np.float64)  # (Q, 4, 2)
    boxes = np.concatenate([corners.min(axis=1), corners.max(axis=1)], axis=1)  # (Q, 4) u0, v0, u1, v1
    centres = corners.mean(axis=1)  # (Q, 2)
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
                    card_size_mm: tuple[float, float] = (63.0, 88.0), thorough: bool = False) -> list[CardQuad]:
    """Every card-like outline in the frame, in full-resolution pixels, unsorted.

    With an image->table homography the known card size is used to reject what is not a
    card, to split regions of several touching cards and to complete partly hidden ones;
    thorough also searches the whole table for card-size boxes on straight edges (more cards
    found in piles and on pale tables, for more time per frame).
    """
    h, w = image_bgr.shape[:2]
    scale = min(1.0, WORK_LONG_SIDE_PX / max(h, w))
    small = cv2.resize(image_bgr, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA) \
        if scale < 1 else image_bgr
    sh, sw = small.shape[:2]
    lab = light_chroma(small)  # (sh, sw, 2)
    blur = grey_blur_of(lab)
    # on the other core (OpenCV's calls and the network's convolutions release the GIL): the
    # edges while this one makes the face mask, then the finder network, which needs only the
    # working copy, while this one runs the region stages, then the full-resolution grey
    edges = second_core.submit(edge_map, blur)
    marked = second_core.submit(finder_proposals, small, h_img_to_table, card_size_mm, scale) \
        if h_img_to_table is not None else None
    grey = second_core.submit(cv2.cvtColor, image_bgr, cv2.COLOR_BGR2GRAY)
    cast = white_cast(lab)
    face, filled, masks = region_masks(lab, cast, blur, edges)
    ctx = FrameContext(scale, (sw, sh), (w, h), face, filled, small, lab, cast, h_img_to_table, card_size_mm, blur,
                       unclipped_cast(lab))
    coarse: list[CardQuad] = []
    seen: list[tuple] = []  # (bounding box, area) of the regions already looked at
    for mask in masks:
        # CCOMP: cards inside a white table's region are holes of it, so take every outer boundary
        contours, hier = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
        if hier is None:
            continue
        areas = contour_areas(contours)  # (N,) all at once: most are specks of table texture
        # outer boundaries only, of a card's size (what region_candidates would refuse first)
        sized = (hier[0][:, 3] < 0) & (areas >= MIN_AREA_FRAC * sh * sw) & (areas <= MAX_AREA_FRAC * sh * sw)
        for i in np.flatnonzero(sized):
            cnt, area = contours[i], float(areas[i])
            # the masks mostly agree: a region another mask gave already adds nothing
            x, y, bw, bh = cv2.boundingRect(cnt)
            if any(abs(x - b[0]) <= 1 and abs(y - b[1]) <= 1 and abs(bw - b[2]) <= 1 and abs(bh - b[3]) <= 1
                   and abs(area - a) <= 0.02 * a for b, a in seen):
                continue
            seen.append(((x, y, bw, bh), area))
            coarse.extend(region_candidates(cnt, ctx))
    coarse = _dedupe(coarse)
    if h_img_to_table is not None:
        # hole rectangles are guesses (several per hole): keep all that no clean region
        # candidate already explains, and let the refinement decide between them
        clean = [q for q in coarse if q.fill >= GOOD_FILL]
        coarse.extend(q for q in court_candidates(ctx) if not any(same_place(q, c) for c in clean))
    gray = grey.result()  # full res, for refinement
    refined: list[CardQuad] = []
    coarse = sorted(coarse, key=lambda c: -c.fill)
    for q, snap in zip(coarse, snap_all(coarse, gray, ctx)):
        # a place already explained by a sharply outlined card needs no second guess
        if any(r.edge_support >= 1.0 and same_place(q, r) for r in refined):
            continue
        r = judge(q, *snap, ctx)
        if r is not None and angles_ok(r.corners_px):
            refined.append(r)
    quads = _dedupe(refined, merge_near=True)
    if h_img_to_table is None:
        return _similar_sizes(quads)
    return _line_cards(quads, gray, ctx, thorough, marked)


def _line_cards(found: list[CardQuad], gray: np.ndarray, ctx: FrameContext, thorough: bool,
                marked_future: Future) -> list[CardQuad]:
    """found plus the cards the regions missed (merged with touching or overlapping
    neighbours), proposed along straight edges with the known card size and by the finder
    network (and, if thorough, voted for by edges anywhere: rect_votes.py), refined like the
    others. A weak outline (half its sides or fewer on edges, or placed elsewhere by a sure
    network centre) does not keep a proposal out; a proposal that refines onto three or more
    edges, or that the network is sure of, replaces it."""
    w, h = ctx.full_size
    # the cards the finder network marks (finder.py; None when its weights are not installed)
    marked = marked_future.result()
    nets = [CardQuad(order_clockwise(quad), 0.9, touches_border(quad, w, h, 1.0), 0.0, "net", score)
            for quad, score in marked or []]
    # an outline on half its sides or fewer (rebuilt from a corner, a cell of a touching group,
    # a picture frame, a region with faint edges), or one the network places elsewhere or does
    # not see at all, gives way to a proposal that refines onto more
    marks = _Marks(nets)
    weak = [q.edge_support <= 0.5 or marks.misplaced(q) or (marked is not None and marks.unseen(q)) for q in found]
    # an outline at a card the network marks carries the network's score (detector._guessed)
    strong = [marks.confirmed(q) for q, wk in zip(found, weak) if not wk]
    weak_quads = [q for q, wk in zip(found, weak) if wk]
    out: list[CardQuad] = []
    # the straight-edge proposals only where the network is missing or not shown to see this
    # frame's cards (it marks the clearly outlined ones): with it, none of them was kept on the
    # 200 development scenes (its cards take their places first), and they cost a fifth of the time
    trusted = marked is not None and any(q.edge_support >= 1.0 for q in found) and marks.agrees(found)
    lines = [] if trusted else [
        CardQuad(order_clockwise(quad), 0.9, touches_border(quad, w, h, 1.0), 0.0, "line2" if two else "line")
        for quad, two in line_proposals(ctx.lab[:, :, 0], ctx.filled, ctx.scale, ctx.h_img_to_table,
                                        ctx.card_size_mm, [q.corners_px for q in strong], blur=ctx.grey_blur)]
    # the network's cards first (those an outline already explains need no refinement): a line
    # proposal at the same place adds nothing to their refinement
    explained = np.zeros(len(nets), bool)
    for q in strong:
        explained |= marks.distances(q) < MISPLACED_SHARE
    props = [v for v, done in zip(nets, explained) if not done]
    props += [v for v in lines if not any(same_place(v, p) for p in nets)]
    if thorough:
        # card-size boxes voted for by the edges anywhere on the table, which need not end
        # at a card's corner nor lie on the face mask (a pile no region fits, a pale table)
        votes = [CardQuad(order_clockwise(quad), 0.9, touches_border(quad, w, h, 1.0), 0.0, "vote")
                 for quad in rect_proposals(ctx, [q.corners_px for q in found])]
        props += [v for v in votes if not any(same_place(v, p) for p in props)]
    for q, snap in zip(props, snap_all(props, gray, ctx)):
        r = judge(q, *snap, ctx)
        if r is None or not angles_ok(r.corners_px):
            continue
        # a proposal on three or more edges, or one the network is sure of, beats a weak outline
        firm = r.edge_support >= 0.75 or r.net_score >= NET_SURE
        taken = strong + out + ([] if firm else weak_quads)
        if any(same_place(r, o) for o in taken) or overlaps(r.corners_px, [o.corners_px for o in taken], 0.3):
            continue
        if firm:
            weak_quads = [o for o in weak_quads if not (same_place(r, o) or overlaps(o.corners_px, [r.corners_px], 0.3))]
        # every side on an edge: nothing lies on it (the card on top of a pair); nor on a card
        # of the network's that no other card it marks overlaps (a white card alone on a white
        # table shows no edges, but nothing covers it)
        whole = r.edge_support >= 1.0 or (q.kind == "net" and marks.alone(q, r))
        out.append(CardQuad(r.corners_px, 0.95 if whole else 0.85, r.cut, r.edge_support, q.kind, r.net_score))
    cards = strong + weak_quads + out
    # an outline not on all four edges where the network sees no card is none, on a frame where
    # the network marks the cards the edges show clearly (not, say, a deck unlike its renders)
    if marked is not None and marks.agrees(cards):
        cards = [q for q in cards if not marks.unseen(q)]
    return cards


MISPLACED_SHARE = 0.08  # of a card's short side: a sure network centre this far off an outline's centre ...
UNSEEN_SHARE = 0.2  # ... and the nearest network centre this far off: no card there (development
# renders: 99 % of the correct outlines lie within 0.11 short sides of a network centre)


class _Marks:
    """The network's cards as arrays (centres (N, 2) px, scores (N,)), for the tests below."""

    def __init__(self, nets: list[CardQuad]):
        self.nets = nets
        self.centres = np.array([centre_and_short(n)[0] for n in nets]).reshape(-1, 2)
        self.scores = np.array([n.net_score for n in nets])
        self.sure = self.scores >= NET_SURE

    def distances(self, q: CardQuad) -> np.ndarray:
        """(N,) distance of each centre from q's centre, in q's short sides."""
        c, short = centre_and_short(q)
        return np.hypot(self.centres[:, 0] - c[0], self.centres[:, 1] - c[1]) / max(short, 1e-9)

    def confirmed(self, q: CardQuad) -> CardQuad:
        """q with the best score of the network's cards it lies at (their centres within
        MISPLACED_SHARE short sides)."""
        at = self.distances(q) < MISPLACED_SHARE
        score = float(self.scores[at].max()) if at.any() else 0.0
        return dataclasses.replace(q, net_score=score) if score > q.net_score else q

    def unseen(self, q: CardQuad, strict: bool = False) -> bool:
        """Whether an outline not on all four edges (strict: any outline) has no network centre
        anywhere near its own (the patterns of a cloth, a patch of table between cards, a
        rectangle on the wrong edges)."""
        if (q.edge_support >= 1.0 and not strict) or q.kind == "net":
            return False
        return not (self.distances(q) < UNSEEN_SHARE).any()

    def misplaced(self, q: CardQuad) -> bool:
        """Whether an outline is probably the wrong rectangle (completed under a neighbour, a
        cell of a group, four sides on other cards' edges): a centre the network is sure of
        lies inside it, off its centre, and none lies at its centre."""
        d = self.distances(q)
        return not (d < MISPLACED_SHARE).any() and bool((self.sure & (d < 0.5)).any())

    def agrees(self, found: list[CardQuad]) -> bool:
        """Whether the network marks at least half of the outlines on all four edges (true when
        there are none: on a white table the edges show nothing clearly)."""
        clear = [q for q in found if q.edge_support >= 1.0 and q.kind != "net"]
        return not clear or 2 * sum(not self.unseen(q, strict=True) for q in clear) >= len(clear)

    def alone(self, net: CardQuad, r: CardQuad) -> bool:
        """Whether no other card the network marks (sure or not) overlaps r, the refined outline
        of its card `net`, or has its centre within 3/4 of r's long side (a card mostly under r)."""
        other = np.array([n is not net for n in self.nets], bool)
        c = r.corners_px
        long = max(math.hypot(*(c[1] - c[0])), math.hypot(*(c[2] - c[1])))
        near = np.hypot(*(self.centres[other] - c.mean(axis=0)).T) < 0.75 * long
        return not (near.any() or overlaps(c, [n.corners_px for n in self.nets if n is not net], 0.02))


def _similar_sizes(quads: list[CardQuad]) -> list[CardQuad]:
    """Uncalibrated frames: the cards on one table look about the same size, so drop outlines
    far smaller than the clean whole ones (fragments, pips, patches of pattern)."""
    whole = [poly_area(q.corners_px) for q in quads if q.fill >= GOOD_FILL and not q.cut]
    if len(whole) < 2:
        return quads
    ref = float(np.median(whole))
    return [q for q in quads if poly_area(q.corners_px) >= (0.2 if q.cut else 0.3) * ref]
