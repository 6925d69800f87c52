"""Dev-only: rasterise card-index glyphs from real fonts into a small PNG atlas + JSON index.

The virtual tabletop (cardbot/sim/card_face.py) may use only numpy + OpenCV at run time, and
OpenCV has only Hershey fonts. This tool uses Pillow (not a runtime dependency) once, and the
result is committed under cardbot/sim/assets/:

    glyph_atlas.png   8-bit grey, ink = 255, every glyph cropped to its ink box
    glyph_atlas.json  {"rank_styles": {style: {"font": file, "glyphs": {rank: [x, y, w, h]}}},
                       "suit_styles": {style: {"font": file, "glyphs": {suit: [x, y, w, h]}}}}

Run:  /work/venv/bin/python tools/make_glyph_atlas.py  (needs fonts-dejavu, fonts-liberation,
fonts-freefont-ttf installed under /usr/share/fonts/truetype).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

FONT_DIR = Path("/usr/share/fonts/truetype")
OUT_DIR = Path(__file__).resolve().parent.parent / "cardbot" / "sim" / "assets"

RANKS = ("A", "2", "3", "4", "5", "6", "7", "8", "9", "10", "J", "Q", "K")
SUIT_CHARS = {"s": "\u2660", "c": "\u2663", "h": "\u2665", "d": "\u2666"}

# Index styles: a name and the font it comes from. Bold serif (Times-like) and bold sans
# faces are what most printed decks use for their corner indices.
RANK_FONTS = {
    "sans_bold": "dejavu/DejaVuSans-Bold.ttf",
    "sans_condensed": "dejavu/DejaVuSansCondensed-Bold.ttf",
    "serif_bold": "liberation/LiberationSerif-Bold.ttf",
    "serif_regular": "liberation/LiberationSerif-Regular.ttf",
    "serif_condensed": "dejavu/DejaVuSerifCondensed-Bold.ttf",
    "free_serif_bold": "freefont/FreeSerifBold.ttf",
    "free_sans_bold": "freefont/FreeSansBold.ttf",
    "sans_narrow": "liberation/LiberationSansNarrow-Bold.ttf",
}
# Suit shapes: DejaVu's and FreeSerif's black suit symbols differ in their curves.
SUIT_FONTS = {
    "dejavu": "dejavu/DejaVuSans.ttf",
    "free_serif": "freefont/FreeSerif.ttf",
}

RANK_PX = 96  # font size in px for rank glyphs (cap height ~70 px)
SUIT_PX = 160  # suit symbols are also used as big pips, so rasterise them larger
ATLAS_WIDTH = 1024
PAD = 2


def rasterise(font_path: Path, text: str, size_px: int) -> np.ndarray:
    """The text's ink, cropped to its bounding box, as uint8 (ink = 255)."""
    font = ImageFont.truetype(str(font_path), size_px)
    left, top, right, bottom = font.getbbox(text)
    canvas = Image.new("L", (right - left + 8, bottom - top + 8), 0)
    draw = ImageDraw.Draw(canvas)
    # "10" is set a little tighter, as decks do, so that it fits the index column.
    if text == "10":
        one_w = font.getlength("1")
        draw.text((4 - left, 4 - top), "1", fill=255, font=font)
        draw.text((4 - left + one_w * 0.86, 4 - top), "0", fill=255, font=font)
    else:
        draw.text((4 - left, 4 - top), text, fill=255, font=font)
    ink = np.asarray(canvas)
    rows = np.flatnonzero(ink.max(axis=1) > 8)
    cols = np.flatnonzero(ink.max(axis=0) > 8)
    if rows.size == 0:
        raise SystemExit(f"{font_path.name} has no ink for {text!r}")
    return ink[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]


def pack(glyphs: list[tuple[str, str, str, np.ndarray]]) -> tuple[np.ndarray, dict]:
    """Shelf-pack the glyphs into one atlas; returns (atlas, index)."""
    x = y = shelf_h = 0
    boxes: list[tuple[int, int]] = []
    for _, _, _, ink in glyphs:
        h, w = ink.shape
        if x + w + PAD > ATLAS_WIDTH:
            x, y, shelf_h = 0, y + shelf_h + PAD, 0
        boxes.append((x, y))
        x += w + PAD
        shelf_h = max(shelf_h, h)
    atlas = np.zeros((y + shelf_h, ATLAS_WIDTH), np.uint8)
    index: dict = {"rank_styles": {}, "suit_styles": {}}
    for (group, style, key, ink), (bx, by) in zip(glyphs, boxes):
        h, w = ink.shape
        atlas[by : by + h, bx : bx + w] = ink
        entry = index[group].setdefault(style, {"font": "", "glyphs": {}})
        entry["glyphs"][key] = [bx, by, w, h]
    return atlas, index


def main() -> int:
    glyphs = []
    fonts_used = {}
    for style, rel in RANK_FONTS.items():
        path = FONT_DIR / rel
        fonts_used[("rank_styles", style)] = path.name
        for rank in RANKS:
            glyphs.append(("rank_styles", style, rank, rasterise(path, rank, RANK_PX)))
    for style, rel in SUIT_FONTS.items():
        path = FONT_DIR / rel
        fonts_used[("suit_styles", style)] = path.name
        for suit, char in SUIT_CHARS.items():
            glyphs.append(("suit_styles", style, suit, rasterise(path, char, SUIT_PX)))
    atlas, index = pack(glyphs)
    for (group, style), name in fonts_used.items():
        index[group][style]["font"] = name
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    Image.fromarray(atlas).save(OUT_DIR / "glyph_atlas.png", optimize=True)
    (OUT_DIR / "glyph_atlas.json").write_text(json.dumps(index, indent=1) + "\n")
    size_kb = (OUT_DIR / "glyph_atlas.png").stat().st_size / 1024
    print(f"atlas {atlas.shape[1]}x{atlas.shape[0]} px, {size_kb:.0f} KB, {len(glyphs)} glyphs -> {OUT_DIR}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
