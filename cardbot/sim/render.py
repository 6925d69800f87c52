"""Render a Scene through a CameraModel into a BGR frame, with exact ground truth.

Pipeline: the ideal (undistorted) image is composed on a canvas large enough for the lens
distortion (table texture, distractors, card shadows and faces in z-order, lighting, glare),
then one cv2.remap with a cached map applies the distortion; blur, noise and JPEG follow.
Every warp uses OpenCV's pixel-centre convention (see camera_model), which is what makes
corners_px land exactly on the drawn corners.
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from cardbot.cards import ALL_CODES
from cardbot.sim.camera_model import CameraModel
from cardbot.sim.card_face import SDF_PAD_PX, SDF_PER_PX, FaceLevel, face_pyramid
from cardbot.sim.distractors import draw_distractor, poly_mask
from cardbot.sim.scene import CardPlacement, Scene, SceneError, card_corners_mm, rotation
from cardbot.sim.sensor import NOISE_PAD, apply_sensor, grain_bank
from cardbot.sim.textures import GRAIN, TableStyle, table_texture, texture_bounds, texture_to_table
from cardbot.sim.truth import CardTruth, compute_truth


@dataclass(frozen=True)
class Rendering:
    image_bgr: np.ndarray  # (H, W, 3) uint8
    cards: tuple[CardTruth, ...]  # in the scene's z-order
    camera: CameraModel

    def truth(self, code: str) -> CardTruth:
        """The top-most card with this code (SceneError if there is none)."""
        for t in reversed(self.cards):
            if t.code == code:
                return t
        raise SceneError(f"card {code} is not in this frame (cards: {', '.join(t.code for t in self.cards) or 'none'})")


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
    gw, gh = 65, 37  # fine enough for soft shadows and gradients, coarse enough to be cheap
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
    """Darken what is drawn so far under the polygon shifted by offset_px, softly (in place).

    Drawn when its card is, before the card itself: it falls on the table and the cards below,
    and cards drawn later (above) cover it, so the z-order of shadows comes for free."""
    if strength <= 0:
        return
    poly = poly_px + offset_px
    box = _roi(poly, 3 * blur_px + 2, (canvas.shape[1], canvas.shape[0]))
    if box is None:
        return
    x0, y0, x1, y1 = box
    keep = soft(poly_mask(poly - (x0, y0), (y1 - y0, x1 - x0), strength), blur_px)  # (h, w) darkening
    keep8 = cv2.convertScaleAbs(keep, alpha=-255.0, beta=255.0)  # 255 (1 - darkening), uint8
    roi = canvas[y0:y1, x0:x1]
    roi[:] = cv2.multiply(roi, cv2.merge([keep8, keep8, keep8]), scale=1.0 / 255.0)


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


def _draw_card(canvas, gloss, card: CardPlacement, scene: Scene, cv: _Canvas, scale_px_mm: float) -> None:
    """Composite one card: its shadow onto what lies below, then its face (finish baked in);
    gloss (None when the scene has no glare) records where glossy card surface lies."""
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
    style = scene.style_of(card.code)
    levels = face_pyramid(card.code, style, size)
    index = 0
    for k, lv in enumerate(levels):  # the coarsest level still finer than the image (no aliasing, little blur)
        if lv.px_per_mm >= scale_px_mm:
            index = k
    level = levels[index]
    finish = _finish_of(card, scene)
    image = level.image if finish == (1.0, 0.0, 0.0, 0.0) else _finished(card.code, style, size, index, finish)
    m = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1]]) @ cv.to_canvas @ _face_to_table(card, size, level)
    warped = cv2.warpPerspective(image, m, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 255))
    # coverage from the warped distance field: a one-pixel ramp centred exactly on the outline
    k_px = (scale_px_mm / level.px_per_mm) / SDF_PER_PX  # canvas px per distance code
    alpha = np.clip(warped[..., 3].astype(np.float32) * np.float32(-k_px) + np.float32(0.5 + 128.0 * k_px), 0.0, 1.0)
    roi = canvas[y0:y1, x0:x1]
    roi[:] = cv2.blendLinear(warped[..., :3], roi, alpha, 1.0 - alpha)
    if gloss is not None:
        np.maximum(gloss[y0:y1, x0:x1], alpha, out=gloss[y0:y1, x0:x1])


def _finish_of(card: CardPlacement, scene: Scene) -> tuple[float, float, float, float]:
    """(shade, slope x, slope y, edge shade) of one card: how its bend catches the light (gain and
    gain per card-local mm) and the grey of its cut edge. From the scene, so stable across frames."""
    if scene.card_curl == 0 and scene.card_edge_shade == 0:
        return (1.0, 0.0, 0.0, 0.0)
    rng = np.random.default_rng([scene.seed, ALL_CODES.index(card.code), 0xF1715])
    slope = rng.normal(0.0, scene.card_curl, 2) / (0.5 * scene.card_size_mm[1])
    shade = 1.0 + float(rng.uniform(-0.75, 0.75)) * scene.card_curl  # each card catches the light a little differently
    return (round(shade, 4), round(float(slope[0]), 6), round(float(slope[1]), 6), round(scene.card_edge_shade, 3))


EDGE_LINE_MM = 0.35  # width of the grey cut edge of the card stock


@lru_cache(maxsize=128)  # at most ~100 MB of close-up faces
def _finished(code: str, style, size_mm, level_index: int, finish) -> np.ndarray:
    """A face level with its finish (light slope across the card, grey cut edge) baked into the
    colour; the distance channel is kept. Cached: a scene's cards keep their finish."""
    level = face_pyramid(code, style, size_mm)[level_index]
    shade, gx, gy, edge = finish
    img = level.image
    hp, wp = img.shape[:2]
    s = level.px_per_mm
    xs = ((np.arange(wp, dtype=np.float32) + 0.5 - SDF_PAD_PX) / s - size_mm[0] / 2)[None, :]  # card-local mm
    ys = (size_mm[1] / 2 - (np.arange(hp, dtype=np.float32) + 0.5 - SDF_PAD_PX) / s)[:, None]
    gain = shade + np.float32(gx) * xs + np.float32(gy) * ys  # (hp, wp)
    if edge > 0:  # a quadratic fall-off inside the outline: the shape of a soft line
        inside_mm = np.maximum(128.0 - img[..., 3].astype(np.float32), 0.0) / (SDF_PER_PX * s)
        near = np.maximum(1.0 - inside_mm * (0.5 / EDGE_LINE_MM), 0.0)
        gain = gain * (1.0 - np.float32(edge) * near * near)
    bgr = cv2.multiply(img[..., :3], cv2.merge([gain.astype(np.float32)] * 3), dtype=cv2.CV_8U)
    out = cv2.merge([*cv2.split(bgr), img[..., 3]])
    out.setflags(write=False)
    return out


# How much of a glare spot's light a bare table reflects, relative to a glossy card.
TABLE_GLOSS = {"plain": 0.45, "wood": 0.4, "cloth": 0.12, "felt": 0.08, "pattern": 0.15}


def _lighting(canvas: np.ndarray, gloss: np.ndarray | None, scene: Scene, cv: _Canvas, scale_px_mm: float) -> np.ndarray:
    """Glare (added, mostly on the glossy cards), then exposure, gradient, vignette, a large soft
    shadow and white balance in one multiplication."""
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
        blob = np.outer(ys * np.float32(glare.strength * 255.0), xs)  # (h, w) float32
        tg = TABLE_GLOSS[scene.table.kind]
        reflect = cv2.addWeighted(gloss[y0:y1, x0:x1], 1.0 - tg, gloss[y0:y1, x0:x1], 0.0, tg)  # tg + (1 - tg) gloss
        light = cv2.multiply(blob, reflect, dtype=cv2.CV_8U)  # uint8: uint8 + uint8 is the fast saturating add
        roi = canvas[y0:y1, x0:x1]
        roi[:] = cv2.add(roi, cv2.merge([light, light, light]))
    g = cv.gain_grid  # (gh, gw, 2) table mm
    gain = li.brightness * (1.0 + li.gradient[0] * g[..., 0] / 100.0 + li.gradient[1] * g[..., 1] / 100.0)
    gain = gain * (1.0 - li.vignette * cv.vignette_grid)
    direction, offset, softness, strength = li.occluder
    if strength > 0:  # a smooth step across the penumbra
        a = math.radians(direction)
        t = np.clip(((g[..., 0] * math.cos(a) + g[..., 1] * math.sin(a)) - offset) / max(softness, 1.0) + 0.5, 0.0, 1.0)
        gain = gain * (1.0 - strength * t * t * (3.0 - 2.0 * t))
    gain3 = np.clip(gain, 0.05, 4.0)[..., None] * np.array(li.tint_bgr)  # (gh, gw, 3), tint per channel
    gain3 = cv2.resize(gain3.astype(np.float32), cv.size, interpolation=cv2.INTER_LINEAR)
    return cv2.multiply(canvas, gain3, dtype=cv2.CV_8U)


@lru_cache(maxsize=6)
def _table_canvas(table: TableStyle, camera: CameraModel) -> np.ndarray:
    """The bare table as the camera sees it (before lighting), uint8, read-only; cached in memory
    and on disk (the data directory's cache/, keyed by the table, the camera and this code), so
    the first frame of a new process does not rebuild the texture (a third of a second)."""
    path = _disk_cache_path("table", repr((table, camera)))
    if path is not None and path.is_file():
        out = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if out is not None and out.shape[:2] == _canvas(camera).size[::-1]:
            out.setflags(write=False)
            return out
    out = _build_table_canvas(table, camera)
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.stem + f".{os.getpid()}.png")
            if cv2.imwrite(str(tmp), out):
                os.replace(tmp, path)  # whole or not at all, even with two processes at once
        except OSError:
            pass  # a cache that cannot be written only costs time
    return out


@lru_cache(maxsize=1)
def _code_digest() -> str:
    """What the cached pixels depend on: the renderer's and the textures' source."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in ("render.py", "textures.py", "sensor.py", "camera_model.py"):
        h.update((here / name).read_bytes())
    return h.hexdigest()[:16]


def _disk_cache_path(kind: str, key: str) -> Path | None:
    try:
        from cardbot.paths import data_dir

        digest = hashlib.sha256((_code_digest() + key).encode()).hexdigest()[:24]
        return data_dir() / "cache" / "render" / f"{kind}-{digest}.png"
    except OSError:
        return None


def _build_table_canvas(table: TableStyle, camera: CameraModel) -> np.ndarray:
    cv = _canvas(camera)
    cw, ch = cv.size
    corners = np.array([[-1, -1], [cw, -1], [cw, ch], [-1, ch]], float)  # the whole (undistorted) canvas
    bounds = texture_bounds(table, _apply_h(np.linalg.inv(cv.to_canvas), corners))
    tex_res = float(np.clip(round(camera.px_per_mm_at((0.0, 0.0)) * 4) / 4, 0.5, 1.5))
    tex = table_texture(table, bounds, tex_res)
    m = cv.to_canvas @ texture_to_table(table, bounds, tex_res)
    out = cv2.warpPerspective(tex, m, cv.size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    if table.edge_mm is not None:
        out = _table_edge(out, table, cv)
    amp = GRAIN[table.kind] * table.roughness
    if amp > 0:  # pixel-level grain: fibres, paper tooth, pores
        grain = grain_bank(-(-cv.size[1] // 128) * 128, -(-cv.size[0] // 128) * 128)  # few distinct sizes
        rng = np.random.default_rng([table.seed, 0x62A1])
        dx, dy = (int(v) for v in rng.integers(0, NOISE_PAD + 1, 2))
        g = 1.0 + amp * grain[dy : dy + cv.size[1], dx : dx + cv.size[0]]
        out = cv2.multiply(out, cv2.merge([g, g, g]), dtype=cv2.CV_8U)
    out.setflags(write=False)
    return out


def _table_edge(canvas: np.ndarray, table: TableStyle, cv: _Canvas) -> np.ndarray:
    """Beyond the table top's edge: a dark, blurry background; along the edge, the top's rim."""
    x0, y0, x1, y1 = table.edge_mm
    top = _apply_h(cv.to_canvas, np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float))  # (4, 2) canvas px
    h, w = canvas.shape[:2]
    on_table = poly_mask(top, (h, w))  # (h, w) coverage of the table top
    rng = np.random.default_rng([table.seed, 0xED6E])
    back = np.empty_like(canvas)
    back[:] = table.background_bgr
    blotch = cv2.resize(rng.uniform(0.6, 1.3, (6, 10)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    back = cv2.multiply(back, cv2.merge([blotch] * 3), dtype=cv2.CV_8U)
    rim = np.clip(on_table * (1.0 - on_table) * 4.0, 0, 1)  # the anti-aliased edge band
    rim = cv2.GaussianBlur(rim, (0, 0), 2.0)
    dark = cv2.merge([1.0 - 0.5 * rim] * 3)
    mixed = cv2.blendLinear(canvas, back, on_table, 1.0 - on_table)
    return cv2.multiply(mixed, dark, dtype=cv2.CV_8U)


def render(scene: Scene, camera: CameraModel, seed: int = 0) -> Rendering:
    """The camera's BGR frame of the scene and every card's ground truth; deterministic for
    (scene, camera, seed). The seed only picks the sensor noise: everything else is the scene's,
    so the optics of the last scene are kept and a static table re-reads at the sensor's cost."""
    global _last_optics
    cached = _last_optics  # one tuple, read and replaced whole, so threads never see half of it
    if cached is None or cached[0] != (scene, camera):
        truth = compute_truth(scene, camera)
        for t in truth:  # shared by every read of this scene
            t.corners_mm.setflags(write=False)
            t.corners_px.setflags(write=False)
        cached = _last_optics = ((scene, camera), _optics(scene, camera), truth)
    optics = cached[1]
    frame = apply_sensor(optics, camera, seed)
    if frame is optics:
        frame = frame.copy()  # no sensor effects: never hand out the cached array
    return Rendering(frame, cached[2], camera)


_last_optics: tuple | None = None  # ((scene, camera), read-only optical frame, truth) of the last render


def _optics(scene: Scene, camera: CameraModel) -> np.ndarray:
    """The frame the lens forms on the sensor, before blur, noise and compression."""
    cv = _canvas(camera)
    cw, ch = cv.size
    scale = camera.px_per_mm_at((0.0, 0.0))
    canvas = _table_canvas(scene.table, camera).copy()  # (ch, cw, 3) uint8
    gloss = np.zeros((ch, cw), np.float32) if scene.glare else None  # card-covered (glossy) share, for glare
    sh = scene.shadow
    a = math.radians(sh.direction_deg)
    for d in scene.distractors:
        off_mm = np.array([math.cos(a), math.sin(a)]) * sh.length_per_mm * d.height_mm
        draw_distractor(canvas, d, lambda p: _apply_h(cv.to_canvas, np.asarray(p, float)), off_mm, sh, scale)
    for card in scene.cards:
        _draw_card(canvas, gloss, card, scene, cv, camera.px_per_mm_at(card.center_mm))
    frame = _lighting(canvas, gloss, scene, cv, scale)
    if cv.map1 is not None:
        frame = cv2.remap(frame, cv.map1, cv.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    frame.setflags(write=False)
    return frame


