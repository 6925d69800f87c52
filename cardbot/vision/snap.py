"""Snap coarse outlines onto the image edges (all of a frame's quads in one batch) and judge
whether each result is a believable card: its size on the table, how many of its sides sit on
edges, and its grey, bright margin."""

from __future__ import annotations

import numpy as np

from .outline import GOOD_FILL, GRID_NEED, CardQuad, FrameContext, centre_and_short
from .quad_fit import order_clockwise, refine_quads, touches_border
from .size_prior import inverse, table_sides_mm, to_image, to_table

GUESS_KINDS = ("hole", "line", "line2", "vote", "net")  # rectangles laid out by size, not traced
NET_SURE = 0.6  # a finder proposal this sure stands without edges (a white card on a white table)
NET_DRIFT = 0.1  # a finder proposal's refinement may move its centre by this share of its short side


def snap_all(qs: list[CardQuad], gray: np.ndarray, ctx: FrameContext) -> list[tuple]:
    """(refined (4, 2), support, locked side indices) for every coarse quad, the edge profiles
    of all of them sampled together at each step (see refine_quads)."""
    if not qs:
        return []
    w, h = ctx.full_size
    scale = ctx.scale
    quads = np.array([q.corners_px for q in qs], np.float64)  # (Q, 4, 2)
    skip = np.array([[q.cut and touches_border(np.array([q.corners_px[i], q.corners_px[(i + 1) % 4]]), w, h, 3.0 / scale)
                      for i in range(4)] for q in qs])  # (Q, 4)
    guess = np.array([q.kind in GUESS_KINDS for q in qs])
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


def judge(q: CardQuad, refined: np.ndarray, support: float, locked: tuple, ctx: FrameContext) -> CardQuad | None:
    """The refined card, or None when the result is no believable card."""
    w, h = ctx.full_size
    if ctx.h_img_to_table is not None and 0.25 < support < 1.0:
        refined = _complete_by_size(refined, locked, ctx)
    if q.kind == "net" and _drift(q, refined) > NET_DRIFT:
        support = 0.0  # the refinement left the network's centre for a neighbour's edges: undo it
    cut = q.cut or touches_border(refined, w, h, 1.0)
    out = CardQuad(order_clockwise(refined), q.fill, cut, support, q.kind, q.net_score)
    if ctx.h_img_to_table is not None:
        a, b = table_sides_mm(out.corners_px, ctx.h_img_to_table)
        wmm, hmm = ctx.card_size_mm
        if not cut and (abs(a / wmm - 1) > 0.2 or abs(b / hmm - 1) > 0.2):
            return None
    # a card has straight edges: a region that is no clean quad, a partly hidden card or a
    # rectangle guessed from the card size must sit on at least two of them, a grid cell
    # (touching cards, whose shared sides can be faint) on one; a clean quad region needs
    # none (a white card on a white table shows hardly any edge)
    guessed = q.kind == "grid" or q.kind in GUESS_KINDS
    if q.kind == "net" and support < 0.5 and q.net_score >= NET_SURE:
        # the network saw a card where the edges say little: keep its outline as it laid it
        # out (a refinement onto no edges only drifts); it must still look like a card's margin
        out = CardQuad(order_clockwise(q.corners_px), q.fill, cut, support, q.kind, q.net_score)
        return out if margin_is_grey(out.corners_px, ctx) else None
    need = GRID_NEED if q.kind == "grid" else (0.5 if guessed or q.kind == "partial" or q.fill < GOOD_FILL else 0.0)
    if q.kind == "vote":  # voted for by three sides' edges: three of them must hold after refinement
        need = 0.75
    # (a card cut by the image edge may show too few sides, but only a real region gets that
    # benefit: a guessed rectangle at the edge of the frame is as likely table as card)
    if support < need and not (cut and q.kind == "region"):
        return None
    if q.kind == "partial" and q.fill < 0.45:  # too little of it seen to place it
        return None
    if not _margin_is_card(out.corners_px, ctx, support, need_contrast=guessed or q.fill < GOOD_FILL):
        return None
    return out


def _drift(q: CardQuad, after: np.ndarray) -> float:
    """How far outline q's centre moved to after's (4, 2), in q's short sides."""
    c, short = centre_and_short(q)
    return float(np.linalg.norm(np.mean(after, axis=0) - c) / max(short, 1e-9))


def _complete_by_size(quad: np.ndarray, locked: tuple, ctx: FrameContext) -> np.ndarray:
    """Rebuild the sides that found no edge (hidden, or blurred into a neighbour) from a corner
    where two sides did, using the card's known size on the table."""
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
            return to_image(inverse(ctx.h_img_to_table), rect)
    return quad


def _margin_is_card(quad_px: np.ndarray, ctx: FrameContext, support: float, need_contrast: bool) -> bool:
    """A card's white margin is grey (low chroma) and, unless its edges are sharp, brighter
    than what lies just outside it (paper, sticky notes and table patches fail this)."""
    inner, outer = _margin_samples(quad_px, ctx)
    if not _grey(inner, ctx):
        return False
    if not need_contrast:
        return True
    if support >= 0.5:
        return True
    return _median_u8(inner[:, 0]) - _median_u8(outer[:, 0]) > 10


def margin_is_grey(quad_px: np.ndarray, ctx: FrameContext) -> bool:
    """Whether the band just inside an outline (full px) is as grey as a card's white margin."""
    return _grey(_margin_samples(quad_px, ctx)[0], ctx)


def _grey(inner: np.ndarray, ctx: FrameContext) -> bool:
    cast = ctx.cast if ctx.margin_cast is None else max(ctx.cast, ctx.margin_cast)
    return _median_u8(inner[:, 1]) <= cast + 30


def _margin_samples(quad_px: np.ndarray, ctx: FrameContext) -> tuple[np.ndarray, np.ndarray]:
    """(36, 2) uint8 lightness and chroma just inside each side of an outline (full px), and
    (36, 2) just outside it."""
    q = np.asarray(quad_px) * ctx.scale  # (4, 2) working px
    centre = q.mean(axis=0)
    pts = q[:, None, :] + _MARGIN_T[None, :, None] * (q[[1, 2, 3, 0]] - q)[:, None, :]  # (4, 9, 2) along each side
    towards = (centre - pts).reshape(-1, 2)  # (36, 2)
    pts = pts.reshape(-1, 2)
    both = np.rint(np.concatenate([pts + 0.06 * towards, pts - 0.05 * towards])).astype(int)  # (72, 2) in, then out
    sw, sh = ctx.work_size
    cols = np.minimum(np.maximum(both[:, 0], 0), sw - 1)  # (72,) clamped onto the frame
    rows = np.minimum(np.maximum(both[:, 1], 0), sh - 1)
    vals = ctx.lab[rows, cols]  # (72, 2) uint8 lightness, chroma
    return vals[:36], vals[36:]


def _median_u8(x: np.ndarray) -> float:
    """np.median of uint8 values (a whole or half integer, so exact in any float type) from one
    partition: np.median costs ten times more on so few."""
    k = len(x) // 2
    part = np.partition(x, k)
    if len(x) % 2:
        return float(part[k])
    return (int(part[:k].max()) + int(part[k])) / 2


_MARGIN_T = np.linspace(0.15, 0.85, 9)
