"""The virtual tabletop: a seeded, deterministic table with cards and an overhead camera.

This module is the public face of cardbot.sim's scene/camera/render modules:

    scene = random_scene(seed=7, n_cards=8, layout="grid")
    frame = render(scene, default_camera(), seed=7)     # frame.image_bgr, frame.cards (truth)
    scene = scene.moved("10h", (120.0, -40.0), 15.0)     # the card lifted and put down on top
    source = VirtualTableSource("sim:7", 7)              # statefully (cardbot.camera): source.read(), source.scene = ...

Ground truth: CardTruth.corners_px are the sharp (un-rounded) corners of each card face, TL, TR,
BR, BL of the upright card, projected with the lens distortion; the drawn outline's 50 % coverage
lies on them to within a few hundredths of a pixel (tests/test_tabletop.py measures it).
Speed: faces, table textures, distortion maps and noise are cached, so re-rendering a scene or
rendering many scenes through one camera is fast; a new CameraModel costs a new distortion map and
table texture (tens of ms), so for training data reuse a pool of random cameras.

Frames: table mm (x to the image's right, y to the image's top, origin at the workspace
centre); image px with OpenCV's pixel-centre convention (pixel (0, 0) is centred at (0, 0)).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cardbot.sim.camera_model import CameraModel, CameraModelError, default_camera, fit_focal_px, random_camera
from cardbot.sim.card_face import RANK_STYLES, SUIT_STYLES, CardFaceError, FaceStyle, draw_face
from cardbot.sim.render import Rendering, render
from cardbot.sim.truth import CardTruth, compute_truth
from cardbot.sim.scene import (DISTRACTOR_KINDS, CardPlacement, Distractor, GlareSpot, Lighting, Scene,
                               SceneError, ShadowStyle, card_corners_mm)
from cardbot.sim.scene_random import LAYOUTS, random_scene
from cardbot.sim.textures import PATTERN_KINDS, TABLE_KINDS, TableStyle, TextureError

__all__ = [
    "CameraModel", "CameraModelError", "CardFaceError", "CardPlacement", "CardTruth", "DISTRACTOR_KINDS",
    "Distractor", "FaceStyle", "GlareSpot", "LAYOUTS", "Lighting", "PATTERN_KINDS", "RANK_STYLES", "Rendering",
    "SUIT_STYLES", "Scene", "SceneError", "ShadowStyle", "TABLE_KINDS", "TableStyle", "TextureError",
    "card_corners_mm", "compute_truth", "contact_sheet", "default_camera", "draw_face", "draw_truth",
    "fit_focal_px", "random_camera", "random_scene", "reachable_deal", "render",
]


def draw_truth(rendering: Rendering) -> np.ndarray:
    """A copy of the frame with every card's outline, TL corner and code drawn (for looking)."""
    img = rendering.image_bgr.copy()
    for t in rendering.cards:
        colour = (0, 200, 255) if t.cut else ((255, 80, 255) if t.occluded else (0, 255, 0))
        pts = np.round(t.corners_px * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], True, colour, 1, cv2.LINE_AA, shift=4)
        cv2.circle(img, tuple(int(v) for v in np.round(t.corners_px[0])), 4, (0, 0, 255), -1, cv2.LINE_AA)
        label = f"{t.code} {t.visible_fraction:.2f}"
        org = (int(t.center_px[0]) - 30, int(t.center_px[1]))
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    return img


def contact_sheet(path: str | Path, seeds=range(6), layout: str = "random", cols: int = 3, random_cameras: bool = True,
                  overlay: bool = False, scale: float = 0.5) -> Path:
    """Render a few scenes side by side into one PNG (for looking at the renders)."""
    tiles = []
    for seed in seeds:
        camera = random_camera(seed) if random_cameras else default_camera()
        r = render(random_scene(seed, layout=layout, camera=camera), camera, seed)
        img = draw_truth(r) if overlay else r.image_bgr
        tiles.append(cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + cols]) for i in range(0, len(tiles), cols)]
    out = Path(path)
    cv2.imwrite(str(out), np.vstack(rows))
    return out


def reachable_deal(seed: int, cal, camera) -> Scene:
    """The seed's table with a few cards laid out as a person would for the arm: on slots one card
    pitch apart inside the calibration's task area, some slots left free, so "left of", "above"
    and the like have somewhere to go. cal: a Calibration (its task_area_mm and pitch_mm); the
    table `say` and `detect` show for `--camera sim:N` (`detect --whole-view` shows random_scene's)."""
    from cardbot.cards import ALL_CODES

    area = np.asarray(cal.task_area_mm, dtype=np.float64)  # (K, 2)
    lo, hi = area.min(axis=0), area.max(axis=0)
    centre, pitch = (lo + hi) / 2, np.asarray(cal.pitch_mm, dtype=np.float64)
    half_slots = np.floor((hi - lo) / 2 / pitch + 1e-9).astype(int)  # slots either side of the centre, per axis
    slots = [centre + pitch * np.array([i, j]) for i in range(-half_slots[0], half_slots[0] + 1)
             for j in range(-half_slots[1], half_slots[1] + 1)]
    if half_slots[1] == 0 and len(slots) < 4:  # a shallow area: one row
        slots = [centre + pitch * np.array([i, 0]) for i in range(-half_slots[0], half_slots[0] + 1)]
    if half_slots[1] >= 0 and (hi - lo)[1] >= pitch[1]:  # two rows fit: put them half a pitch either side
        slots = [centre + pitch * np.array([i, j - 0.5]) for i in range(-half_slots[0], half_slots[0] + 1)
                 for j in (0, 1)]
    rng = np.random.default_rng([seed, 0xDEA1])
    n = int(min(len(slots) - 2, rng.integers(3, 5))) if len(slots) > 3 else len(slots)
    chosen = rng.choice(len(slots), size=max(n, 1), replace=False)
    codes = rng.choice(len(ALL_CODES), size=len(chosen), replace=False)
    cards = [CardPlacement(ALL_CODES[int(k)], tuple(float(v) for v in slots[int(i)] + rng.uniform(-4, 4, 2)),
                           float(rng.normal(0.0, 3.0))) for i, k in zip(chosen, codes)]
    table = random_scene(seed, layout="scatter", camera=camera, cut_probability=0.0)
    return table.with_cards(cards)


if __name__ == "__main__":  # python -m cardbot.sim.tabletop [OUT.png [FIRST_SEED]]: a sheet of renders to look at
    import sys

    out = sys.argv[1] if len(sys.argv) > 1 else "/tmp/tabletop_sheet.png"
    first = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    print(contact_sheet(out, seeds=range(first, first + 9), overlay="--truth" in sys.argv))
