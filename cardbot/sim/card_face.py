"""Card faces as real decks print them: white face, rounded corners, corner indices, pips, courts.

A face is drawn once per (code, style, size) at FACE_PX_PER_MM and cached with a small mip
pyramid, as BGRA (alpha = the rounded outline). Glyphs come from the committed atlas
(assets/glyph_atlas.*, made by tools/make_glyph_atlas.py from real fonts).

Face pixel convention: pixel (i, j) covers card mm [i/s, (i+1)/s] x [j/s, (j+1)/s] measured
from the card's top-left corner, x right and y down on the upright card (s = px per mm).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from cardbot.cards import RED_SUITS, parse_code
from cardbot.errors import CardbotError

ASSETS = Path(__file__).resolve().parent / "assets"
FACE_PX_PER_MM = 6.0  # base resolution of a face; a default-camera frame shows ~1.9 px/mm

RANK_STYLES = ("sans_bold", "sans_condensed", "serif_bold", "serif_regular", "serif_condensed",
               "free_serif_bold", "free_sans_bold", "sans_narrow")
SUIT_STYLES = ("dejavu", "free_serif")


class CardFaceError(CardbotError):
    """A card face cannot be drawn (bad style name, missing glyph atlas)."""

    exit_code = 2


@dataclass(frozen=True)
class FaceStyle:
    rank_font: str = "serif_bold"  # one of RANK_STYLES
    suit_font: str = "dejavu"  # one of SUIT_STYLES
    four_index: bool = False  # indices in all four corners (many casino decks) instead of two
    index_height_mm: float = 7.0  # cap height of the corner rank
    index_inset_mm: tuple[float, float] = (4.6, 3.6)  # index column centre from the left / rank top from the top
    pip_scale: float = 1.0  # pip size relative to a standard deck's
    paper_bgr: tuple[int, int, int] = (242, 245, 246)
    red_bgr: tuple[int, int, int] = (38, 30, 200)
    black_bgr: tuple[int, int, int] = (30, 28, 26)
    corner_radius_mm: float = 3.2
    court_seed: int = 0  # varies the court (J, Q, K) pictures between decks

    def __post_init__(self) -> None:
        if self.rank_font not in RANK_STYLES:
            raise CardFaceError(f"unknown rank font {self.rank_font!r}; use one of {', '.join(RANK_STYLES)}")
        if self.suit_font not in SUIT_STYLES:
            raise CardFaceError(f"unknown suit font {self.suit_font!r}; use one of {', '.join(SUIT_STYLES)}")


@lru_cache(maxsize=1)
def _atlas() -> tuple[np.ndarray, dict]:
    png, index = ASSETS / "glyph_atlas.png", ASSETS / "glyph_atlas.json"
    image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    if image is None or not index.exists():
        raise CardFaceError(f"glyph atlas missing under {ASSETS}; run tools/make_glyph_atlas.py")
    return image, json.loads(index.read_text())


def glyph(kind: str, style: str, key: str) -> np.ndarray:
    """A glyph's ink mask (uint8, 255 = ink) from the atlas; kind is 'rank' or 'suit'."""
    image, index = _atlas()
    x, y, w, h = index[f"{kind}_styles"][style]["glyphs"][key]
    return image[y : y + h, x : x + w]


def _cap_height(style: str) -> int:
    return glyph("rank", style, "K").shape[0]


@lru_cache(maxsize=512)
def _sized_glyph(kind: str, style: str, key: str, w: int, h: int, flip: bool) -> np.ndarray:
    """A glyph resized to (w, h) px (turned by 180 deg if flip); cached, as pips repeat."""
    mask = glyph(kind, style, key)
    m = cv2.resize(mask, (w, h), interpolation=cv2.INTER_AREA if w < mask.shape[1] else cv2.INTER_CUBIC)
    m = np.ascontiguousarray(m[::-1, ::-1]) if flip else m
    m.setflags(write=False)
    return m


def _stamp(face: np.ndarray, which: tuple[str, str, str], centre: tuple[float, float], size: tuple[float, float],
           colour: tuple[int, int, int], flip: bool = False) -> None:
    """Blend glyph which = (kind, style, key), resized to size (w, h px) and centred at centre (px),
    into the BGR face in colour (in place)."""
    w, h = max(1, int(round(size[0]))), max(1, int(round(size[1])))
    m = _sized_glyph(*which, w, h, flip)
    x0, y0 = int(round(centre[0] - w / 2)), int(round(centre[1] - h / 2))
    fx0, fy0 = max(0, x0), max(0, y0)
    fx1, fy1 = min(face.shape[1], x0 + w), min(face.shape[0], y0 + h)
    if fx1 <= fx0 or fy1 <= fy0:
        return
    a = m[fy0 - y0 : fy1 - y0, fx0 - x0 : fx1 - x0].astype(np.float32) * (1.0 / 255.0)  # (h, w)
    roi = face[fy0:fy1, fx0:fx1]
    ink = np.empty_like(roi)
    ink[:] = colour
    roi[:] = cv2.blendLinear(ink, roi, a, 1.0 - a)


def _suit_mask_size(style: str, suit: str, height_px: float) -> tuple[float, float]:
    g = glyph("suit", style, suit)
    return height_px * g.shape[1] / g.shape[0], height_px


# Pip positions for 2..10 as (column, row): column in {-1, 0, 1}, row in [0, 1] down the pip area.
PIP_LAYOUTS: dict[str, tuple[tuple[float, float], ...]] = {
    "2": ((0, 0), (0, 1)),
    "3": ((0, 0), (0, 0.5), (0, 1)),
    "4": ((-1, 0), (1, 0), (-1, 1), (1, 1)),
    "5": ((-1, 0), (1, 0), (0, 0.5), (-1, 1), (1, 1)),
    "6": ((-1, 0), (1, 0), (-1, 0.5), (1, 0.5), (-1, 1), (1, 1)),
    "7": ((-1, 0), (1, 0), (0, 0.25), (-1, 0.5), (1, 0.5), (-1, 1), (1, 1)),
    "8": ((-1, 0), (1, 0), (0, 0.25), (-1, 0.5), (1, 0.5), (0, 0.75), (-1, 1), (1, 1)),
    "9": ((-1, 0), (1, 0), (-1, 1 / 3), (1, 1 / 3), (0, 0.5), (-1, 2 / 3), (1, 2 / 3), (-1, 1), (1, 1)),
    "10": ((-1, 0), (1, 0), (0, 1 / 6), (-1, 1 / 3), (1, 1 / 3), (-1, 2 / 3), (1, 2 / 3), (0, 5 / 6), (-1, 1), (1, 1)),
}


def _draw_index(face: np.ndarray, rank: str, suit: str, style: FaceStyle, colour, s: float) -> None:
    h_px, w_px = face.shape[:2]
    rank_mask = glyph("rank", style.rank_font, rank)
    rank_key, suit_key = ("rank", style.rank_font, rank), ("suit", style.suit_font, suit)
    scale = style.index_height_mm * s / _cap_height(style.rank_font)
    rw, rh = rank_mask.shape[1] * scale, rank_mask.shape[0] * scale
    max_w = 2 * (style.index_inset_mm[0] - 1.3) * s  # keep "10" off the card's edge
    if rw > max_w:
        rw = max_w
    cx, top = style.index_inset_mm[0] * s, style.index_inset_mm[1] * s
    suit_h = style.index_height_mm * 0.66 * s
    sw, sh = _suit_mask_size(style.suit_font, suit, suit_h)
    corners = [(False, False), (True, True)] + ([(True, False), (False, True)] if style.four_index else [])
    for mirror_x, mirror_y in corners:
        # A corner index is the top-left one rotated by 180 deg (bottom-right) or mirrored into place.
        x = w_px - cx if mirror_x else cx
        ry = top + rh / 2
        sy = top + style.index_height_mm * s + 0.9 * s + sh / 2
        flip = mirror_y
        if mirror_y:
            ry, sy = h_px - ry, h_px - sy
        _stamp(face, rank_key, (x, ry), (rw, rh), colour, flip)
        _stamp(face, suit_key, (x, sy), (sw, sh), colour, flip)


def _draw_pips(face: np.ndarray, rank: str, suit: str, style: FaceStyle, colour, s: float, size_mm) -> None:
    w_mm, h_mm = size_mm
    mask = ("suit", style.suit_font, suit)
    if rank == "A":
        big = 0.42 * w_mm * style.pip_scale * (1.3 if suit == "s" else 1.0)
        pw, ph = _suit_mask_size(style.suit_font, suit, big * s)
        _stamp(face, mask, (w_mm * s / 2, h_mm * s / 2), (pw, ph), colour)
        return
    pip_h = 0.18 * w_mm * style.pip_scale * s
    pw, ph = _suit_mask_size(style.suit_font, suit, pip_h)
    col_dx = 0.215 * w_mm * s
    top, bottom = 0.215 * h_mm * s, 0.785 * h_mm * s
    for col, row in PIP_LAYOUTS[rank]:
        y = top + row * (bottom - top)
        _stamp(face, mask, (w_mm * s / 2 + col * col_dx, y), (pw, ph), colour, flip=row > 0.5 + 1e-6)


# Court palettes: the yellow / red / blue / black of traditional court cards.
_COURT_YELLOW, _COURT_RED, _COURT_BLUE, _COURT_BLACK = (40, 190, 240), (40, 40, 200), (150, 70, 30), (30, 30, 30)
_SKIN = (170, 205, 240)


def _pattern_fill(half: np.ndarray, poly: np.ndarray, base, ink, kind: int, s: float) -> None:
    """Fill a polygon with a base colour and a printed pattern (stripes, dots, zigzag, chevrons)."""
    bx, by, bw, bh = cv2.boundingRect(poly)
    bx, by = max(bx - 1, 0), max(by - 1, 0)
    bw, bh = min(bw + 2, half.shape[1] - bx), min(bh + 2, half.shape[0] - by)
    if bw <= 0 or bh <= 0:
        return
    sub = half[by : by + bh, bx : bx + bw]  # work in the polygon's box only
    poly = poly - np.array([bx, by], np.int32)
    h, w = sub.shape[:2]
    aa = cv2.LINE_AA
    layer = sub.copy()
    cv2.fillPoly(layer, [poly], base, aa)
    step = max(3, int(1.6 * s))
    lw = max(1, int(0.45 * s))
    if kind == 0:  # diagonal stripes
        for k in range(-h, w + h, 2 * step):
            cv2.line(layer, (k, 0), (k + h, h), ink, lw, aa)
    elif kind == 1:  # dots
        for y in range(step // 2, h, step):
            for x in range((y // step % 2) * step // 2, w, step):
                cv2.circle(layer, (x, y), max(1, lw), ink, -1, aa)
    elif kind == 2:  # zigzag bands
        for y in range(0, h + 2 * step, 2 * step):
            pts = np.array([[x, y + (step if (x // step) % 2 else 0)] for x in range(0, w + step, step)], np.int32)
            cv2.polylines(layer, [pts], False, ink, lw, aa)
    else:  # chevrons / scales
        for y in range(0, h + step, step):
            for x in range(0, w + step, 2 * step):
                cv2.ellipse(layer, (x + (step if (y // step) % 2 else 0), y), (step, step // 2 + 1), 0, 0, 180, ink, lw, aa)
    mask = np.zeros((h, w), np.uint8)
    cv2.fillPoly(mask, [poly], 255, aa)
    a = mask.astype(np.float32) * (1.0 / 255.0)
    sub[:] = cv2.blendLinear(layer, sub, a, 1.0 - a)


def _draw_court_half(half: np.ndarray, rank: str, suit: str, style: FaceStyle, colour, s: float, rng) -> None:
    """The upper half of a double-headed court picture, drawn into half (BGR, in place)."""
    h, w = half.shape[:2]
    aa = cv2.LINE_AA
    ol, olw = (25, 25, 25), max(1, int(round(s * 0.35)))  # black outlines, as printed courts have
    pal = [_COURT_YELLOW, _COURT_RED, _COURT_BLUE, _COURT_BLACK]
    order = [int(i) for i in rng.permutation(3)]
    c_a, c_b, c_c = pal[order[0]], pal[order[1]], pal[order[2]]
    hx = int(w * rng.uniform(0.44, 0.56))
    head_r = int(w * 0.12)
    head_y = int(h * 0.36)
    neck_y = head_y + int(head_r * 1.2)
    # the robe: panels of colour with printed patterns, outlined
    left = np.array([[0, h], [0, int(h * 0.7)], [int(w * 0.12), int(h * 0.6)], [hx - head_r, neck_y], [hx, neck_y + head_r], [hx, h]], np.int32)
    right = np.array([[hx, h], [hx, neck_y + head_r], [hx + head_r, neck_y], [int(w * 0.88), int(h * 0.6)], [w, int(h * 0.7)], [w, h]], np.int32)
    _pattern_fill(half, left, c_a, _COURT_BLACK if c_a != _COURT_BLACK else _COURT_YELLOW, int(rng.integers(4)), s)
    _pattern_fill(half, right, c_b, _COURT_YELLOW if c_b != _COURT_YELLOW else _COURT_RED, int(rng.integers(4)), s)
    front = np.array([[hx - int(head_r * 0.7), h], [hx - int(head_r * 0.5), neck_y + head_r // 2],
                      [hx + int(head_r * 0.5), neck_y + head_r // 2], [hx + int(head_r * 0.7), h]], np.int32)
    _pattern_fill(half, front, c_c, _COURT_YELLOW if c_c != _COURT_YELLOW else _COURT_BLUE, int(rng.integers(4)), s)
    for poly in (left, right, front):
        cv2.polylines(half, [poly], True, ol, olw, aa)
    # the collar
    collar = np.array([[hx - int(head_r * 1.9), neck_y + head_r // 3], [hx, neck_y + int(head_r * 1.2)],
                       [hx + int(head_r * 1.9), neck_y + head_r // 3], [hx + head_r, neck_y - head_r // 4],
                       [hx - head_r, neck_y - head_r // 4]], np.int32)
    cv2.fillPoly(half, [collar], _COURT_YELLOW if c_c != _COURT_YELLOW else (235, 235, 235), aa)
    cv2.polylines(half, [collar], True, ol, olw, aa)
    # hair, head and face
    hair = _COURT_YELLOW if rng.random() < 0.5 else (40, 60, 90)
    cv2.ellipse(half, (hx, head_y + int(head_r * 0.35)), (int(head_r * 1.3), int(head_r * 1.45)), 0, 0, 360, hair, -1, aa)
    cv2.ellipse(half, (hx, head_y + int(head_r * 0.35)), (int(head_r * 1.3), int(head_r * 1.45)), 0, 0, 360, ol, olw, aa)
    cv2.ellipse(half, (hx, head_y), (int(head_r * 0.85), head_r), 0, 0, 360, _SKIN, -1, aa)
    cv2.ellipse(half, (hx, head_y), (int(head_r * 0.85), head_r), 0, 0, 360, ol, olw, aa)
    eye = max(1, int(s * 0.4))
    for dx in (-head_r // 3, head_r // 3):
        cv2.ellipse(half, (hx + dx, head_y - head_r // 6), (eye * 2, eye), 0, 0, 360, ol, -1, aa)
    cv2.line(half, (hx, head_y - head_r // 8), (hx - head_r // 8, head_y + head_r // 3), ol, olw, aa)
    cv2.ellipse(half, (hx, head_y + head_r // 2), (head_r // 4, head_r // 10 + 1), 0, 0, 360, _COURT_RED, -1, aa)
    top = head_y - head_r
    if rank == "K":  # beard and a pointed crown with jewels
        cv2.ellipse(half, (hx, head_y + int(head_r * 0.7)), (int(head_r * 0.8), int(head_r * 0.6)), 0, 0, 180, hair, -1, aa)
        cv2.ellipse(half, (hx, head_y + int(head_r * 0.7)), (int(head_r * 0.8), int(head_r * 0.6)), 0, 0, 180, ol, olw, aa)
        pts = [[hx - head_r, top + 2]]
        for k in range(5):
            pts += [[hx - head_r + k * head_r // 2, top - int(head_r * 1.0)], [hx - head_r + k * head_r // 2 + head_r // 4, top - int(head_r * 0.4)]]
        pts[-1] = [hx + head_r, top + 2]
        crown = np.array(pts, np.int32)
        cv2.fillPoly(half, [crown], _COURT_YELLOW, aa)
        cv2.polylines(half, [crown], True, ol, olw, aa)
        for k in (-1, 0, 1):
            cv2.circle(half, (hx + k * head_r // 2, top - head_r // 5), max(1, int(s * 0.6)), _COURT_RED if k else _COURT_BLUE, -1, aa)
    elif rank == "Q":  # a rounded crown and a flower
        cv2.ellipse(half, (hx, top + head_r // 4), (int(head_r * 1.0), int(head_r * 0.75)), 0, 180, 360, _COURT_YELLOW, -1, aa)
        cv2.ellipse(half, (hx, top + head_r // 4), (int(head_r * 1.0), int(head_r * 0.75)), 0, 180, 360, ol, olw, aa)
        cv2.circle(half, (hx, top - head_r // 3), max(1, int(s * 0.7)), _COURT_RED, -1, aa)
        fx, fy = int(w * 0.8) if hx < w / 2 else int(w * 0.2), int(h * 0.5)
        cv2.line(half, (fx, fy), (hx, int(h * 0.8)), (40, 110, 40), max(1, int(s * 0.6)), aa)
        for a in range(0, 360, 60):
            p = (fx + int(s * 2 * np.cos(np.radians(a))), fy + int(s * 2 * np.sin(np.radians(a))))
            cv2.circle(half, p, int(s * 1.3), _COURT_RED, -1, aa)
            cv2.circle(half, p, int(s * 1.3), ol, max(1, olw // 2), aa)
        cv2.circle(half, (fx, fy), int(s * 1.0), _COURT_YELLOW, -1, aa)
    else:  # the jack's flat cap with a feather, and a halberd
        cap = np.array([[hx - int(head_r * 1.3), top + head_r // 3], [hx - head_r, top - head_r // 2],
                        [hx + head_r, top - head_r // 2], [hx + int(head_r * 1.3), top + head_r // 3]], np.int32)
        cv2.fillPoly(half, [cap], c_b, aa)
        cv2.polylines(half, [cap], True, ol, olw, aa)
        cv2.ellipse(half, (hx + head_r, top - head_r // 2), (int(head_r * 1.1), int(head_r * 0.3)), -25, 0, 360, _COURT_RED, -1, aa)
        cv2.ellipse(half, (hx + head_r, top - head_r // 2), (int(head_r * 1.1), int(head_r * 0.3)), -25, 0, 360, ol, olw, aa)
    # a sceptre / sword / halberd held across the robe
    sx = int(w * rng.uniform(0.1, 0.2)) if hx > w / 2 or rank != "Q" else int(w * 0.85)
    cv2.line(half, (sx, int(h * 0.12)), (sx + int(w * 0.1), h), ol, max(2, int(s * 0.9)), aa)
    cv2.line(half, (sx, int(h * 0.12)), (sx + int(w * 0.1), h), _COURT_YELLOW, max(1, int(s * 0.45)), aa)
    cv2.circle(half, (sx, int(h * 0.12)), int(s * 1.6), _COURT_YELLOW, -1, aa)
    cv2.circle(half, (sx, int(h * 0.12)), int(s * 1.6), ol, olw, aa)
    # the suit sign beside the head
    pw, ph = _suit_mask_size(style.suit_font, suit, 0.16 * h)
    px = int(w * 0.8) if hx < w * 0.5 else int(w * 0.2)
    _stamp(half, ("suit", style.suit_font, suit), (px, int(h * 0.17)), (pw, ph), colour)


def _draw_court(face: np.ndarray, rank: str, suit: str, style: FaceStyle, colour, s: float, size_mm, seed: int) -> None:
    w_mm, h_mm = size_mm
    x0, x1 = int(round(0.165 * w_mm * s)), int(round(0.835 * w_mm * s))
    y0, y1 = int(round(0.12 * h_mm * s)), int(round(0.88 * h_mm * s))
    h2 = (y1 - y0) // 2
    y1 = y0 + 2 * h2
    rng = np.random.default_rng(seed)
    half = cv2.merge([np.full((h2, x1 - x0), c, np.uint8) for c in style.paper_bgr])
    _draw_court_half(half, rank, suit, style, colour, s, rng)
    pic = np.vstack([half, half[::-1, ::-1]])  # double-headed: the lower half is the upper one turned
    face[y0:y1, x0:x1] = pic
    frame = (150, 70, 30) if rng.random() < 0.6 else colour
    cv2.rectangle(face, (x0, y0), (x1 - 1, y1 - 1), frame, max(1, int(s * 0.4)), cv2.LINE_AA)
    cv2.line(face, (x0, y0 + h2), (x1 - 1, y0 + h2), frame, max(1, int(s * 0.25)), cv2.LINE_AA)


def _rounded_alpha(w_px: int, h_px: int, radius_px: float) -> np.ndarray:
    """Alpha of a rounded rectangle filling the whole image, anti-aliased by distance (uint8)."""
    alpha = np.full((h_px, w_px), 255, np.uint8)
    r = int(np.ceil(radius_px))
    if r <= 0:
        return alpha
    yy, xx = np.mgrid[0:r, 0:r].astype(np.float32) + 0.5  # pixel centres of the top-left corner block
    d = np.hypot(radius_px - xx, radius_px - yy)
    cover = np.clip(radius_px - d + 0.5, 0.0, 1.0)
    cover[(xx >= radius_px) | (yy >= radius_px)] = 1.0
    block = (cover * 255 + 0.5).astype(np.uint8)  # (r, r)
    alpha[:r, :r] = block
    alpha[:r, -r:] = block[:, ::-1]
    alpha[-r:, :r] = block[::-1, :]
    alpha[-r:, -r:] = block[::-1, ::-1]
    return alpha


def draw_face(code: str, style: FaceStyle = FaceStyle(), size_mm: tuple[float, float] = (63.0, 88.0),
              px_per_mm: float = FACE_PX_PER_MM) -> np.ndarray:
    """The card's face, upright, as BGRA uint8 (H, W, 4); alpha (straight, not premultiplied)
    carries the rounded corners; the colour is paper right up to the edge."""
    bgr = _draw_face_bgr(code, style, size_mm, px_per_mm)
    alpha = _rounded_alpha(bgr.shape[1], bgr.shape[0], style.corner_radius_mm * px_per_mm)
    return cv2.merge([*cv2.split(bgr), alpha])


def _draw_face_bgr(code: str, style: FaceStyle, size_mm: tuple[float, float], px_per_mm: float) -> np.ndarray:
    """The face's colours, (H, W, 3) uint8, paper up to the edge (no alpha)."""
    card = parse_code(code)
    s = px_per_mm
    w_px, h_px = int(round(size_mm[0] * s)), int(round(size_mm[1] * s))
    face = cv2.merge([np.full((h_px, w_px), c, np.uint8) for c in style.paper_bgr])  # (memsets: fast)
    colour = style.red_bgr if card.suit in RED_SUITS else style.black_bgr
    if card.rank in ("J", "Q", "K"):
        # not hash(): str hashes are salted per process, and faces must not change between runs
        seed = ((card.index + 1) * 7919 + style.court_seed * 104729) & 0xFFFFFFFF
        _draw_court(face, card.rank, card.suit, style, colour, s, size_mm, seed)
    else:
        _draw_pips(face, card.rank, card.suit, style, colour, s, size_mm)
    _draw_index(face, card.rank, card.suit, style, colour, s)
    return face


SDF_PAD_PX = 4  # face levels are padded by this many pixels so the edge's distance field extends outside
SDF_PER_PX = 32.0  # distance code units per face pixel; code 128 = on the outline, larger = outside


@dataclass(frozen=True)
class FaceLevel:
    """One resolution of a face for warping: BGR + a signed-distance channel, padded."""

    image: np.ndarray  # (H + 2P, W + 2P, 4) uint8: paper-extended BGR, then 128 + SDF_PER_PX * distance (face px)
    px_per_mm: float  # face pixels per mm at this level (mean of both axes)
    size_px: tuple[int, int]  # the unpadded face (w, h)


@lru_cache(maxsize=64)
def _outline_code(w_px: int, h_px: int, size_mm: tuple[float, float], radius_mm: float) -> np.ndarray:
    """The distance-field channel (uint8 codes) of a padded face level; shared by all faces of a deck."""
    sdf = _outline_sdf(w_px, h_px, size_mm, radius_mm, SDF_PAD_PX)
    code = np.clip(128.0 + SDF_PER_PX * sdf + 0.5, 0, 255).astype(np.uint8)
    code.setflags(write=False)
    return code


def _outline_sdf(w_px: int, h_px: int, size_mm, radius_mm: float, pad: int) -> np.ndarray:
    """Signed distance (face px, > 0 outside) from each padded pixel centre to the rounded outline."""
    sx, sy = w_px / size_mm[0], h_px / size_mm[1]
    xs = (np.arange(-pad, w_px + pad, dtype=np.float32) + 0.5) / sx - size_mm[0] / 2  # mm from the centre
    ys = (np.arange(-pad, h_px + pad, dtype=np.float32) + 0.5) / sy - size_mm[1] / 2
    qx = np.abs(xs)[None, :] - (size_mm[0] / 2 - radius_mm)
    qy = np.abs(ys)[:, None] - (size_mm[1] / 2 - radius_mm)
    outside = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0))
    inside = np.minimum(np.maximum(qx, qy), 0)
    return (outside + inside - radius_mm) * (0.5 * (sx + sy))  # (H + 2P, W + 2P)


@lru_cache(maxsize=128)  # ~1.1 MB each: a closed loop's cards stay cached, a benchmark's decks pass through
def face_pyramid(code: str, style: FaceStyle, size_mm: tuple[float, float]) -> tuple[FaceLevel, ...]:
    """The face at the base resolution and halved repeatedly (INTER_AREA), finest first, each with
    an analytic distance field of its outline so the renderer can anti-alias the edge exactly."""
    bgr = [_draw_face_bgr(code, style, size_mm, FACE_PX_PER_MM)]
    while bgr[-1].shape[1] >= 48:
        f = bgr[-1]
        bgr.append(cv2.resize(f, (f.shape[1] // 2, f.shape[0] // 2), interpolation=cv2.INTER_AREA))
    levels = []
    for img in bgr:
        h_px, w_px = img.shape[:2]
        padded = cv2.copyMakeBorder(img, *(SDF_PAD_PX,) * 4, cv2.BORDER_REPLICATE)
        out = cv2.merge([*cv2.split(padded), _outline_code(w_px, h_px, size_mm, style.corner_radius_mm)])
        out.setflags(write=False)
        levels.append(FaceLevel(out, 0.5 * (w_px / size_mm[0] + h_px / size_mm[1]), (w_px, h_px)))
    return tuple(levels)
