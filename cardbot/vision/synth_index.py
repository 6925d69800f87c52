"""Synthetic card corners in many more typefaces than the tabletop's decks (training data only).

Real decks print their indices in all kinds of faces (thin sans, bold serif, condensed), with
suits of varied proportions and pips close to the index. This draws the top strip of a card
face (BGRA at a given px/mm, like cardbot.sim.card_face) with: a rank in a random system
TrueType font (through Pillow when it is installed, else OpenCV's Hershey faces), a suit
drawn from geometric parts with random proportions, and, at random, pips or a court frame
near the index, in one or in all four corners.
"""

from __future__ import annotations

import glob
import math
from functools import lru_cache

import cv2
import numpy as np

FONT_GLOBS = ("/usr/share/fonts/truetype/*/*.ttf", "/usr/share/fonts/TTF/*.ttf", "/Library/Fonts/*.ttf",
              "C:/Windows/Fonts/*.ttf")
SKIP_FONTS = ("Mono", "Math", "ExtraLight")  # digits that no deck uses
HERSHEY = (cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_COMPLEX,
           cv2.FONT_HERSHEY_TRIPLEX, cv2.FONT_HERSHEY_PLAIN)


@lru_cache(maxsize=1)
def font_files() -> tuple[str, ...]:
    try:
        import PIL.ImageFont  # noqa: F401
    except ImportError:
        return ()
    files = sorted({f for g in FONT_GLOBS for f in glob.glob(g)})
    return tuple(f for f in files if not any(s in f for s in SKIP_FONTS))


def _rank_mask(rank: str, height_px: int, rng: np.random.Generator) -> np.ndarray:
    """uint8 ink mask of the rank text, cropped to its ink, about height_px tall."""
    fonts = font_files()
    text = rank
    if fonts and rng.random() < 0.85:
        from PIL import Image, ImageDraw, ImageFont

        font = ImageFont.truetype(fonts[int(rng.integers(len(fonts)))], size=max(8, int(height_px * 1.4)))
        x0, y0, x1, y1 = font.getbbox(text)
        img = Image.new("L", (x1 - x0 + 4, y1 - y0 + 4), 0)
        ImageDraw.Draw(img).text((2 - x0, 2 - y0), text, fill=255, font=font)
        mask = np.asarray(img)
    else:
        face = HERSHEY[int(rng.integers(len(HERSHEY)))]
        scale = height_px / 22.0
        thick = max(1, int(round(scale * rng.uniform(1.5, 3.5))))
        (w, h), base = cv2.getTextSize(text, face, scale, thick)
        mask = np.zeros((h + base + 2 * thick + 4, w + 2 * thick + 4), np.uint8)
        cv2.putText(mask, text, (thick + 2, h + thick + 2), face, scale, 255, thick, cv2.LINE_AA)
    ys, xs = np.nonzero(mask > 40)
    if len(ys) == 0:
        return np.full((height_px, max(2, height_px // 2)), 255, np.uint8)
    return mask[ys.min():ys.max() + 1, xs.min():xs.max() + 1]


def _suit_mask(suit: str, height_px: int, rng: np.random.Generator) -> np.ndarray:
    """uint8 ink mask of a suit symbol of random proportions, height_px tall."""
    s = 4  # draw at 4x and shrink, for smooth edges
    h = max(4, height_px) * s
    aspect = {"d": rng.uniform(0.6, 0.9), "h": rng.uniform(0.85, 1.15), "s": rng.uniform(0.8, 1.05),
              "c": rng.uniform(0.9, 1.15)}[suit]
    w = int(h * aspect)
    m = np.zeros((h + 2 * s, w + 2 * s), np.uint8)
    cx, top, bot = (w + 2 * s) / 2, s, h + s
    if suit == "d":
        bulge = rng.uniform(-0.08, 0.05) * w  # straight or slightly concave sides
        pts = []
        for a, b in (((cx, top), (cx + w / 2, (top + bot) / 2)), ((cx + w / 2, (top + bot) / 2), (cx, bot)),
                     ((cx, bot), (cx - w / 2, (top + bot) / 2)), ((cx - w / 2, (top + bot) / 2), (cx, top))):
            for t in np.linspace(0, 1, 8, endpoint=False):
                px, py = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
                k = math.sin(math.pi * t) * bulge
                dx, dy = cx - px, (top + bot) / 2 - py
                n = math.hypot(dx, dy) or 1
                pts.append((px - k * dx / n, py - k * dy / n))
        cv2.fillPoly(m, [np.round(np.array(pts)).astype(np.int32)], 255, cv2.LINE_AA)
    elif suit in ("h", "s"):
        r = w / 4 * rng.uniform(0.95, 1.08)
        lobe_y = top + r if suit == "h" else bot - r - 0.28 * h
        tip_y = bot if suit == "h" else top
        lobes = [(cx - r * 0.98, lobe_y), (cx + r * 0.98, lobe_y)]
        for x, y in lobes:
            cv2.circle(m, (int(x), int(y)), int(r), 255, -1, cv2.LINE_AA)
        tri = [(cx - 2 * r, lobe_y + (0.25 * r if suit == "h" else -0.25 * r)),
               (cx + 2 * r, lobe_y + (0.25 * r if suit == "h" else -0.25 * r)), (cx, tip_y)]
        cv2.fillPoly(m, [np.round(np.array(tri)).astype(np.int32)], 255, cv2.LINE_AA)
        if suit == "s":
            stem = [(cx - 0.12 * w, lobe_y), (cx + 0.12 * w, lobe_y), (cx + 0.3 * w, bot), (cx - 0.3 * w, bot)]
            cv2.fillPoly(m, [np.round(np.array(stem)).astype(np.int32)], 255, cv2.LINE_AA)
    else:  # clubs: three balls and a stem
        r = w * rng.uniform(0.24, 0.28)
        side_y = top + r * rng.uniform(2.2, 2.5)
        for x, y in ((cx, top + r), (cx - (w / 2 - r), side_y), (cx + (w / 2 - r), side_y)):
            cv2.circle(m, (int(x), int(y)), int(r), 255, -1, cv2.LINE_AA)
        stem = [(cx - 0.05 * w, side_y - r), (cx + 0.05 * w, side_y - r), (cx + 0.2 * w, bot), (cx - 0.2 * w, bot)]
        cv2.fillPoly(m, [np.round(np.array(stem)).astype(np.int32)], 255, cv2.LINE_AA)
    small = cv2.resize(m, (max(2, m.shape[1] // s), max(2, m.shape[0] // s)), interpolation=cv2.INTER_AREA)
    ys, xs = np.nonzero(small > 40)
    return small[ys.min():ys.max() + 1, xs.min():xs.max() + 1] if len(ys) else small


def _stamp(img: np.ndarray, mask: np.ndarray, centre: tuple[float, float], size: tuple[float, float],
           colour: np.ndarray) -> None:
    """Paint colour through mask, resized to size (w, h) px, centred at centre (x, y), clipped."""
    w, h = max(1, int(round(size[0]))), max(1, int(round(size[1])))
    m = cv2.resize(mask, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    x0, y0 = int(round(centre[0] - w / 2)), int(round(centre[1] - h / 2))
    H, W = img.shape[:2]
    ax0, ay0, ax1, ay1 = max(x0, 0), max(y0, 0), min(x0 + w, W), min(y0 + h, H)
    if ax1 <= ax0 or ay1 <= ay0:
        return
    a = m[ay0 - y0:ay1 - y0, ax0 - x0:ax1 - x0, None]
    region = img[ay0:ay1, ax0:ax1, :3].astype(np.float32)
    img[ay0:ay1, ax0:ax1, :3] = (region * (1 - a) + colour * a).astype(np.uint8)


def synthetic_strip(rank: str, suit: str, rng: np.random.Generator, px_per_mm: float,
                    card_mm: tuple[float, float] = (63.0, 88.0), strip_mm: float = 34.0) -> tuple[np.ndarray, bool]:
    """(BGRA strip (strip_mm x card width), four_index) of a card face's top, index included."""
    s = px_per_mm
    w_px, h_px = int(round(card_mm[0] * s)), int(round(strip_mm * s))
    paper = np.clip(rng.uniform(205, 255) + rng.normal(0, 6, 3), 0, 255)
    img = np.zeros((h_px, w_px, 4), np.uint8)
    img[..., :3] = paper.astype(np.uint8)
    img[..., 3] = 255
    radius = rng.uniform(2.0, 4.5) * s  # rounded corners: transparent outside
    yy, xx = np.mgrid[0:h_px, 0:w_px].astype(np.float32)
    for cxr in (radius, w_px - radius):
        cyr = radius
        outside = ((xx - cxr) ** 2 + (yy - cyr) ** 2 > radius ** 2) & (np.abs(xx - cxr) <= radius) & (yy < cyr) \
            & (((xx < cxr) & (cxr < w_px / 2)) | ((xx > cxr) & (cxr > w_px / 2)))
        img[outside, 3] = 0
    red = suit in "dh"
    colour = (np.array([rng.uniform(0, 90), rng.uniform(0, 70), rng.uniform(140, 240)]) if red
              else np.array([rng.uniform(0, 60)] * 3) + rng.uniform(-8, 8, 3)).clip(0, 255)
    rank_h = rng.uniform(4.5, 9.5) * s
    rank_mask = _rank_mask(rank, int(rank_h), rng)
    squeeze = rng.uniform(0.7, 1.15)
    rank_w = min(rank_mask.shape[1] * rank_h / rank_mask.shape[0] * squeeze, rng.uniform(6.5, 9.0) * s)
    suit_h = rank_h * rng.uniform(0.5, 0.85)
    suit_mask = _suit_mask(suit, int(suit_h), rng)
    suit_w = suit_mask.shape[1] * suit_h / suit_mask.shape[0]
    col_x = max(rank_w, suit_w) / 2 + rng.uniform(1.2, 3.2) * s  # index column centre from the edge
    top = rng.uniform(2.0, 5.0) * s
    gap = rng.uniform(0.3, 1.8) * s
    four = bool(rng.random() < 0.5)
    for mirror in ((False, True) if four else (False,)):
        x = w_px - col_x if mirror else col_x
        _stamp(img, rank_mask, (x, top + rank_h / 2), (rank_w, rank_h), colour)
        _stamp(img, suit_mask, (x + rng.normal(0, 0.2) * s, top + rank_h + gap + suit_h / 2), (suit_w, suit_h), colour)
    extra = rng.random()
    if extra < 0.45:  # pips close to the index (many real decks)
        pip_h = rng.uniform(8.0, 14.0) * s
        pip = _suit_mask(suit, int(pip_h), rng)
        pip_w = pip.shape[1] * pip_h / pip.shape[0]
        px = rng.uniform(13.0, 20.0) * s + pip_w / 2 * rng.uniform(0, 1)
        py = rng.uniform(6.0, 22.0) * s
        _stamp(img, pip, (px, py), (pip_w, pip_h), colour)
        _stamp(img, pip, (w_px - px, py), (pip_w, pip_h), colour)
    elif extra < 0.7:  # a court card's frame around its picture
        inset_x, inset_y = rng.uniform(9.5, 14.0) * s, rng.uniform(5.0, 10.0) * s
        frame = tuple(int(v) for v in rng.uniform(0, 255, 3))
        cv2.rectangle(img, (int(inset_x), int(inset_y)), (int(w_px - inset_x), h_px + 10), frame + (255,),
                      max(1, int(rng.uniform(0.2, 0.8) * s)), cv2.LINE_AA)
        inner = np.array(img[int(inset_y) + 3:, int(inset_x) + 3:int(w_px - inset_x) - 3, :3], np.float32)
        noise = rng.uniform(0, 255, (max(1, inner.shape[0] // 8), max(1, inner.shape[1] // 8), 3)).astype(np.float32)
        blobs = cv2.resize(noise, (inner.shape[1], inner.shape[0]), interpolation=cv2.INTER_NEAREST)
        img[int(inset_y) + 3:, int(inset_x) + 3:int(w_px - inset_x) - 3, :3] = blobs.astype(np.uint8)
    return img, four
