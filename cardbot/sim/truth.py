"""Ground truth of a scene seen by a camera: every card's corners, visibility and occlusion.

Computed from the geometry alone (no pixels), so it is exact and cheap; render() returns the same.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from cardbot.sim.camera_model import CameraModel
from cardbot.sim.scene import CardPlacement, Scene, card_corners_mm, inside_card, rotation, rounded_outline_local


@dataclass(frozen=True)
class CardTruth:
    code: str
    corners_mm: np.ndarray  # (4, 2) the face's TL, TR, BR, BL (the upright card's own corners), table frame
    corners_px: np.ndarray  # (4, 2) the same (sharp, un-rounded) corners in the image, distortion included
    center_mm: tuple[float, float]
    center_px: tuple[float, float]
    angle_deg: float
    visible_fraction: float  # share of the face visible after cards on top and the image edge
    occluded: bool  # another card lies on part of its face
    cut: bool  # part of it is outside the image
    covered_by: tuple[str, ...]  # codes of the cards lying over it, bottom to top
    z_index: int = 0  # position in the scene's z-order (0 = bottom)


def compute_truth(scene: Scene, camera: CameraModel, grid_step_mm: float = 1.0) -> tuple[CardTruth, ...]:
    """Every card's corners, visibility and occlusion (no pixels are rendered for this)."""
    size = scene.card_size_mm
    n = len(scene.cards)
    if n == 0:
        return ()
    polys = [card_corners_mm(c, size) for c in scene.cards]
    radii = [scene.style_of(c.code).corner_radius_mm for c in scene.cards]
    rots = [rotation(c.angle_deg) for c in scene.cards]
    outlines = [rounded_outline_local(size, r) @ rot.T + c.center_mm for c, r, rot in zip(scene.cards, radii, rots)]
    centres = np.array([c.center_mm for c in scene.cards])
    # one projection for the outlines, corners and centres of all cards
    counts = [len(a) for a in outlines] + [4] * n + [1] * n
    px = camera.table_to_image(np.vstack(outlines + polys + [centres]))
    parts = np.split(px, np.cumsum(counts)[:-1])
    out = []
    for i, card in enumerate(scene.cards):
        samples = _face_samples(size, radii[i], grid_step_mm) @ rots[i].T + card.center_mm  # (N, 2)
        cut = not bool(np.all(_px_in_image(camera, parts[i])))
        # a card whose outline is in the image lies wholly in it: project its samples only when cut
        visible = _px_in_image(camera, camera.table_to_image(samples)) if cut else np.ones(len(samples), bool)
        covered_by = []
        for j in range(i + 1, n):
            area, _ = cv2.intersectConvexConvex(polys[i].astype(np.float32), polys[j].astype(np.float32))
            if area > 0.5:  # mm^2: the rectangles overlap; covering means lying on some of the face
                under = inside_card(scene.cards[j], size, samples, radii[j])
                if under.any():  # (touching cards whose rounded corners only meet cover nothing)
                    covered_by.append(scene.cards[j].code)
                    visible &= ~under
        corners_px, centre_px = parts[n + i], parts[2 * n + i][0]
        out.append(CardTruth(card.code, polys[i], corners_px, card.center_mm, (float(centre_px[0]), float(centre_px[1])),
                             card.angle_deg, float(visible.mean()), bool(covered_by), cut, tuple(covered_by), i))
    return tuple(out)


@lru_cache(maxsize=32)
def _face_samples(size_mm: tuple[float, float], radius_mm: float, step_mm: float) -> np.ndarray:
    """(N, 2) sample points on a card's rounded face in its own frame (centre origin), read-only."""
    gx = np.arange(step_mm / 2, size_mm[0], step_mm) - size_mm[0] / 2
    gy = np.arange(step_mm / 2, size_mm[1], step_mm) - size_mm[1] / 2
    local = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
    local = local[inside_card(CardPlacement("As", (0.0, 0.0), 0.0), size_mm, local, radius_mm)]
    local.setflags(write=False)
    return local


def _px_in_image(camera: CameraModel, px: np.ndarray) -> np.ndarray:
    return (px[:, 0] >= -0.5) & (px[:, 0] <= camera.width_px - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= camera.height_px - 0.5)
