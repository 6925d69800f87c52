"""Render a Scene through a CameraModel into a BGR frame, with exact ground truth.

Pipeline: the ideal (undistorted) image is composed on a canvas large enough for the lens
distortion (table texture, distractors, card shadows and faces in z-order, lighting, glare),
then one cv2.remap with a cached map applies the distortion; blur, noise and JPEG follow.
Every warp uses OpenCV's pixel-centre convention (see camera_model), which is what makes
corners_px land exactly on the drawn corners.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from cardbot.cards import ALL_CODES

from cardbot.sim.camera_model import CameraModel
from cardbot.sim.card_face import SDF_PAD_PX, SDF_PER_PX, FaceLevel, face_pyramid
from cardbot.sim.distractors import draw_distractor, poly_mask
from cardbot.sim.scene import (CardPlacement, Scene, card_corners_mm, inside_card, rotation,
                               rounded_outline_local)
from cardbot.sim.textures import GRAIN, TableStyle, table_texture, texture_bounds, texture_to_table


@dataclass(frozen=True)
class CardTruth:
    code: str
    corners_mm: np.ndarray  # (4, 2) the face's TL, TR, BR, BL (the upright card's own corners), table frame
    corners_px: np.ndarray  # (4, 2) the same (sharp, un-rounded) corners in the image, distortion included
    center_mm: tuple[float, float]
    center_px: tuple[float, float]
    angle_deg: float
    visible_fraction: float  # share of the face visible after cards on top and the image edge
    occluded: bool  # another card overlaps it
    cut: bool  # part of it is outside the image
    covered_by: tuple[str, ...]  # codes of the cards lying over it, bottom to top
    z_index: int = 0  # position in the scene's z-order (0 = bottom)


@dataclass(frozen=True)
class Rendering:
    image_bgr: np.ndarray  # (H, W, 3) uint8
    cards: tuple[CardTruth, ...]  # in the scene's z-order
    camera: CameraModel

    def truth(self, code: str) -> CardTruth:
        for t in reversed(self.cards):
            if t.code == code:
                return t
        raise KeyError(code)


# --- camera-dependent caches ------------------------------------------------------------
@dataclass(frozen=True)
class _Canvas:
    origin_px: tuple[int, int]  # undistorted image coordinates of canvas pixel (0, 0)
    size: tuple[int, int]  # (w, h)
    map1: np.ndarray | None  # remap maps (fixed point) from output px to canvas px; None = no distortion
    map2: np.ndarray | None
    to_canvas: np.ndarray  # 3x3 table mm -> canvas px
    gain_grid: np.ndarray  # (gh, gw, 2) table mm at a coarse grid of canvas points, for lighting
    vignette_grid: np.ndarray  # (gh, gw) relative radius^2 in [0, 1] at the gain grid's points


@lru_cache(maxsize=16)
def _canvas(camera: CameraModel) -> _Canvas:
    w, h = camera.width_px, camera.height_px
    if camera.has_distortion:
        ux, uy = camera.undistort_maps()  # (h, w) each
        lo = np.floor([ux.min(), uy.min()]).astype(int) - 2
        hi = np.ceil([ux.max(), uy.max()]).astype(int) + 3
        origin = (int(lo[0]), int(lo[1]))
        size = (int(hi[0] - lo[0]), int(hi[1] - lo[1]))
        mx, my = ux - np.float32(origin[0]), uy - np.float32(origin[1])
        map1, map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
    else:
        origin, size, map1, map2 = (0, 0), (w, h), None, None
    shift = np.array([[1.0, 0, -origin[0]], [0, 1.0, -origin[1]], [0, 0, 1]])
    to_canvas = shift @ camera.homography_table_to_image()
    gw, gh = 33, 19
    gx, gy = np.meshgrid(np.linspace(0, size[0] - 1, gw), np.linspace(0, size[1] - 1, gh))
    pts = np.c_[gx.ravel(), gy.ravel(), np.ones(gx.size)] @ np.linalg.inv(to_canvas).T
    grid = (pts[:, :2] / pts[:, 2:3]).reshape(gh, gw, 2)
    cx, cy = camera.principal_px[0] - origin[0], camera.principal_px[1] - origin[1]
    vig = (((gx - cx) / (w / 2)) ** 2 + ((gy - cy) / (w / 2)) ** 2) / (1 + (h / w) ** 2)
    return _Canvas(origin, size, map1, map2, to_canvas, grid, vig)


def _apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    q = np.column_stack([pts, np.ones(len(pts))]) @ h.T
    return q[:, :2] / q[:, 2:3]


def _roi(poly_px: np.ndarray, pad: float, size: tuple[int, int]) -> tuple[int, int, int, int] | None:
    x0, y0 = np.floor(poly_px.min(axis=0) - pad).astype(int)
    x1, y1 = np.ceil(poly_px.max(axis=0) + pad).astype(int) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, size[0]), min(y1, size[1])
    return None if x1 <= x0 or y1 <= y0 else (int(x0), int(y0), int(x1), int(y1))


def _shadow(canvas: np.ndarray, poly_px: np.ndarray, offset_px: np.ndarray, blur_px: float, strength: float) -> None:
    """Darken the uint8 canvas under the polygon shifted by offset_px, with a soft edge (in place)."""
    if strength <= 0:
        return
    poly = poly_px + offset_px
    box = _roi(poly, 3 * blur_px + 2, (canvas.shape[1], canvas.shape[0]))
    if box is None:
        return
    x0, y0, x1, y1 = box
    mask = poly_mask(poly - (x0, y0), (y1 - y0, x1 - x0), strength)
    mask = soft(mask, blur_px)
    roi = canvas[y0:y1, x0:x1]
    roi[:] = cv2.multiply(roi, cv2.merge([1.0 - mask] * 3), dtype=cv2.CV_8U)


def soft(mask: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian-like blur; stack blur (O(1) per pixel) for wide kernels, where its shape is close enough."""
    if sigma_px <= 0.3:
        return mask
    if sigma_px < 2.0:
        return cv2.GaussianBlur(mask, (0, 0), sigma_px)
    k = 2 * int(round(1.7 * sigma_px)) + 1  # stack blur's std is about ksize / 3.4
    return cv2.stackBlur(mask, (k, k))


def _face_to_table(card: CardPlacement, size_mm, level: FaceLevel) -> np.ndarray:
    """3x3 affine: padded face-level px (pixel-centre convention) -> table mm."""
    fw, fh = level.size_px
    sx, sy = fw / size_mm[0], fh / size_mm[1]
    p = SDF_PAD_PX
    local = np.array([[1 / sx, 0, (0.5 - p) / sx - size_mm[0] / 2], [0, -1 / sy, size_mm[1] / 2 - (0.5 - p) / sy], [0, 0, 1]])
    rot = np.eye(3)
    rot[:2, :2] = rotation(card.angle_deg)
    rot[:2, 2] = card.center_mm
    return rot @ local


def _draw_card(canvas, gloss, card: CardPlacement, scene: Scene, cv: _Canvas, scale_px_mm: float, shade: float) -> None:
    size = scene.card_size_mm
    corners = _apply_h(cv.to_canvas, card_corners_mm(card, size))  # (4, 2) canvas px
    sh = scene.shadow
    if sh.length_per_mm > 0:
        a = math.radians(sh.direction_deg)
        off_mm = np.array([math.cos(a), math.sin(a)]) * sh.length_per_mm * scene.card_lift_mm
        off_px = _apply_h(cv.to_canvas, np.array([card.center_mm, np.add(card.center_mm, off_mm)]))
        _shadow(canvas, corners, off_px[1] - off_px[0], sh.softness_mm * scale_px_mm, sh.strength)
    box = _roi(corners, 2, cv.size)
    if box is None:
        return
    x0, y0, x1, y1 = box
    levels = face_pyramid(card.code, scene.style_of(card.code), size)
    level = levels[0]
    for lv in levels:  # the coarsest level still finer than the image (no aliasing, little blur)
        if lv.px_per_mm >= scale_px_mm:
            level = lv
    m = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1]]) @ cv.to_canvas @ _face_to_table(card, size, level)
    warped = cv2.warpPerspective(level.image, m, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 255))
    # coverage from the warped distance field: a one-pixel ramp centred exactly on the outline
    canvas_px_per_face_px = scale_px_mm / level.px_per_mm
    dist_px = (warped[..., 3].astype(np.float32) - 128.0) * (canvas_px_per_face_px / SDF_PER_PX)
    alpha = np.clip(0.5 - dist_px, 0.0, 1.0)  # (h, w)
    roi = canvas[y0:y1, x0:x1]
    gain = _card_finish(card, scene, dist_px, (x0, y0), _apply_h(cv.to_canvas, np.array([card.center_mm]))[0], scale_px_mm, shade)
    face_bgr = cv2.multiply(warped[..., :3], cv2.merge([gain, gain, gain]), dtype=cv2.CV_8U)
    roi[:] = cv2.blendLinear(face_bgr, roi, alpha, 1.0 - alpha)
    np.maximum(gloss[y0:y1, x0:x1], alpha, out=gloss[y0:y1, x0:x1])


def _card_finish(card: CardPlacement, scene: Scene, dist_px: np.ndarray, origin: tuple[int, int],
                 centre_px: np.ndarray, scale_px_mm: float, shade: float) -> np.ndarray:
    """(h, w) gain over a card: a slight slope of light across it (cards are never quite flat) and
    the thin grey line of the card stock's cut edge. Drawn from the scene, so stable across frames."""
    rng = np.random.default_rng([scene.seed, ALL_CODES.index(card.code), 0xF1715])
    slope = rng.normal(0.0, scene.card_curl, 2) / (0.5 * scene.card_size_mm[1] * scale_px_mm)  # relative gain per px
    h, w = dist_px.shape
    xs = np.arange(w, dtype=np.float32) + (origin[0] - centre_px[0])
    ys = np.arange(h, dtype=np.float32) + (origin[1] - centre_px[1])
    gain = (shade + np.float32(slope[0]) * xs)[None, :] + (np.float32(slope[1]) * ys)[:, None]  # (h, w)
    edge_w = max(0.6, 0.35 * scale_px_mm)  # px: about a third of a millimetre
    if scene.card_edge_shade > 0:
        inside = np.maximum(-dist_px, 0.0) / edge_w
        gain *= 1.0 - scene.card_edge_shade * np.exp(-inside * inside)
    return gain.astype(np.float32)


# How much of a glare spot's light a bare table reflects, relative to a glossy card.
TABLE_GLOSS = {"plain": 0.45, "wood": 0.4, "cloth": 0.12, "felt": 0.08, "pattern": 0.15}


def _lighting(canvas: np.ndarray, gloss: np.ndarray, scene: Scene, cv: _Canvas, scale_px_mm: float) -> np.ndarray:
    """Glare (added, mostly on the glossy cards), then exposure, gradient, vignette and tint."""
    li = scene.lighting
    for glare in scene.glare:
        c = _apply_h(cv.to_canvas, np.array([glare.center_mm]))[0]
        sigma = glare.radius_mm * scale_px_mm
        box = _roi(c[None], 3 * sigma, cv.size)
        if box is None:
            continue
        x0, y0, x1, y1 = box
        xs = np.exp(-0.5 * ((np.arange(x0, x1, dtype=np.float32) - c[0]) / sigma) ** 2)
        ys = np.exp(-0.5 * ((np.arange(y0, y1, dtype=np.float32) - c[1]) / sigma) ** 2)
        blob = ys[:, None] * xs[None, :] * (glare.strength * 255.0)
        table_gloss = TABLE_GLOSS[scene.table.kind]
        blob *= table_gloss + (1.0 - table_gloss) * gloss[y0:y1, x0:x1]
        roi = canvas[y0:y1, x0:x1]
        roi[:] = cv2.add(roi, cv2.merge([blob] * 3), dtype=cv2.CV_8U)
    g = cv.gain_grid  # (gh, gw, 2) table mm
    gain = li.brightness * (1.0 + li.gradient[0] * g[..., 0] / 100.0 + li.gradient[1] * g[..., 1] / 100.0)
    gain = gain * (1.0 - li.vignette * cv.vignette_grid)
    gain3 = np.clip(gain, 0.05, 4.0)[..., None] * np.array(li.tint_bgr)  # (gh, gw, 3)
    gain3 = cv2.resize(gain3.astype(np.float32), cv.size, interpolation=cv2.INTER_LINEAR)
    return cv2.multiply(canvas, gain3, dtype=cv2.CV_8U)


@lru_cache(maxsize=6)
def _table_canvas(table: TableStyle, camera: CameraModel) -> np.ndarray:
    """The bare table as the camera sees it (before lighting), uint8, read-only; cached."""
    cv = _canvas(camera)
    cw, ch = cv.size
    corners = np.array([[-1, -1], [cw, -1], [cw, ch], [-1, ch]], float)  # the whole (undistorted) canvas
    bounds = texture_bounds(table, _apply_h(np.linalg.inv(cv.to_canvas), corners))
    tex_res = float(np.clip(round(camera.px_per_mm_at((0.0, 0.0)) * 4) / 4, 0.5, 1.5))
    tex = table_texture(table, bounds, tex_res)
    m = cv.to_canvas @ texture_to_table(table, bounds, tex_res)
    out = cv2.warpPerspective(tex, m, cv.size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    amp = GRAIN[table.kind] * table.roughness
    if amp > 0:  # pixel-level grain: fibres, paper tooth, pores
        grain = _grain_bank(-(-cv.size[1] // 128) * 128, -(-cv.size[0] // 128) * 128)  # few distinct sizes
        rng = np.random.default_rng([table.seed, 0x62A1])
        dx, dy = (int(v) for v in rng.integers(0, _NOISE_PAD + 1, 2))
        g = 1.0 + amp * grain[dy : dy + cv.size[1], dx : dx + cv.size[0]]
        out = cv2.multiply(out, cv2.merge([g, g, g]), dtype=cv2.CV_8U)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=4)
def _grain_bank(height: int, width: int) -> np.ndarray:
    """Unit-variance, slightly smoothed noise a little larger than the canvas (float32)."""
    rng = np.random.default_rng([height, width, 0x62A1])
    g = cv2.GaussianBlur(rng.standard_normal((height + _NOISE_PAD, width + _NOISE_PAD), np.float32), (0, 0), 0.7)
    g /= max(float(g.std()), 1e-6)
    g.setflags(write=False)
    return g


def render(scene: Scene, camera: CameraModel, seed: int = 0) -> Rendering:
    """The camera's BGR frame of the scene and every card's ground truth; deterministic."""
    cv = _canvas(camera)
    cw, ch = cv.size
    scale = camera.px_per_mm_at((0.0, 0.0))
    canvas = _table_canvas(scene.table, camera).copy()  # (ch, cw, 3) uint8
    gloss = np.zeros((ch, cw), np.float32)  # how glossy (card-covered) each pixel is, for glare
    sh = scene.shadow
    a = math.radians(sh.direction_deg)
    for d in scene.distractors:
        off_mm = np.array([math.cos(a), math.sin(a)]) * sh.length_per_mm * d.height_mm
        draw_distractor(canvas, d, lambda p: _apply_h(cv.to_canvas, np.asarray(p, float)), off_mm, sh, scale)
    rng = np.random.default_rng([seed, 0x5EED])
    for card in scene.cards:
        _draw_card(canvas, gloss, card, scene, cv, camera.px_per_mm_at(card.center_mm), float(rng.uniform(0.97, 1.03)))
    frame = _lighting(canvas, gloss, scene, cv, scale)
    if cv.map1 is not None:
        frame = cv2.remap(frame, cv.map1, cv.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    frame = _sensor(frame, camera, seed)
    return Rendering(frame, compute_truth(scene, camera), camera)


@lru_cache(maxsize=4)
def _noise_bank(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit Gaussian noise a little larger than the frame, times _NOISE_UNIT, split into its positive
    and negative parts (uint8 each): frames crop it at a seeded offset, scale it to their sigma
    and apply it with two saturating uint8 operations."""
    rng = np.random.default_rng([height, width, 0x9015E])
    noise = rng.standard_normal((height + _NOISE_PAD, width + _NOISE_PAD, 3), np.float32) * _NOISE_UNIT
    pos = np.clip(noise + 0.5, 0, 255).astype(np.uint8)
    neg = np.clip(0.5 - noise, 0, 255).astype(np.uint8)
    pos.setflags(write=False)
    neg.setflags(write=False)
    return pos, neg


_NOISE_UNIT = 32.0
_NOISE_PAD = 48


def _sensor(frame: np.ndarray, camera: CameraModel, seed: int) -> np.ndarray:
    if camera.blur_sigma_px > 0.05:
        frame = cv2.GaussianBlur(frame, (0, 0), camera.blur_sigma_px)
    if camera.noise_sigma > 0:
        h, w = frame.shape[:2]
        pos, neg = _noise_bank(h, w)
        rng = np.random.default_rng([seed, 0x9015E])
        dx, dy = (int(v) for v in rng.integers(0, _NOISE_PAD + 1, 2))
        pos, neg = pos[dy : dy + h, dx : dx + w], neg[dy : dy + h, dx : dx + w]
        if rng.random() < 0.5:  # twice as many noise fields from the same bank
            pos, neg = pos[::-1, ::-1], neg[::-1, ::-1]
        k = camera.noise_sigma / _NOISE_UNIT
        frame = cv2.subtract(cv2.add(frame, cv2.convertScaleAbs(pos, alpha=k)), cv2.convertScaleAbs(neg, alpha=k))
    if camera.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(camera.jpeg_quality)])
        frame = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return frame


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
            if area > 0.5:  # mm^2: touching cards do not count as covering
                covered_by.append(scene.cards[j].code)
                visible &= ~inside_card(scene.cards[j], size, samples, radii[j])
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


def _in_image(camera: CameraModel, points_mm: np.ndarray) -> np.ndarray:
    px = camera.table_to_image(points_mm)
    return (px[:, 0] >= -0.5) & (px[:, 0] <= camera.width_px - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= camera.height_px - 0.5)
