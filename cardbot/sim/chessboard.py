"""Chessboard views through a simulated camera (for the intrinsics step in simulation).

A simulated user holds a printed chessboard in front of the camera at a random pose. Each
output pixel's ray is traced through the camera's lens model (its own k1/k2 distortion) to the
board's plane, and the board's colour is read there, 2x2 supersampled; blur and sensor noise
follow the camera's settings. What cv2.calibrateCamera gets back is then a real estimate.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .camera_model import CameraModel


@lru_cache(maxsize=8)
def _rays(camera: CameraModel) -> np.ndarray:
    """(4, H, W, 3) camera-frame rays (z = 1) of 2x2 sub-pixel samples of every output pixel."""
    w, h = camera.width_px, camera.height_px
    cx, cy = camera.principal_px
    rays = []
    for du, dv in ((-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)):
        u, v = np.meshgrid(np.arange(w) + du, np.arange(h) + dv)  # (H, W)
        und = camera.undistort_px(np.column_stack([u.ravel(), v.ravel()]))  # (H*W, 2)
        x, y = (und[:, 0] - cx) / camera.focal_px, (und[:, 1] - cy) / camera.focal_px
        rays.append(np.stack([x, y, np.ones_like(x)], axis=1).reshape(h, w, 3))
    out = np.stack(rays)
    out.setflags(write=False)
    return out


def board_pose(rng: np.random.Generator, camera: CameraModel, board_mm: tuple[float, float],
               distance_mm: tuple[float, float] = (380.0, 650.0), max_tilt_deg: float = 40.0,
               margins: tuple[float, float] = (0.2, 0.2)) -> tuple[np.ndarray, np.ndarray]:
    """A random hand-held pose: (R (3, 3) board -> camera axes, t (3,) board origin in camera mm),
    with the board's centre at least `margins` (share of width, height) from the image edges."""
    z = float(rng.uniform(*distance_mm))
    mu, mv = (min(m, 0.5) for m in margins)
    u = rng.uniform(mu, 1.0 - mu) * camera.width_px
    v = rng.uniform(mv, 1.0 - mv) * camera.height_px
    cx, cy = camera.principal_px
    centre = np.array([(u - cx) / camera.focal_px * z, (v - cy) / camera.focal_px * z, z])
    ax, ay = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg, 2))
    az = math.radians(float(rng.uniform(-25, 25)))
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    rot = rz @ ry @ rx
    t = centre - rot @ np.array([board_mm[0] / 2, board_mm[1] / 2, 0.0])
    return rot, t


def render_chessboard(camera: CameraModel, rot: np.ndarray, t: np.ndarray, pattern: tuple[int, int] = (9, 6),
                      square_mm: float = 25.0, seed: int = 0) -> np.ndarray:
    """(H, W, 3) uint8 BGR view of a board with `pattern` inner corners, its first inner corner at
    board (0, 0), seen at pose (rot, t), on a grey background."""
    import cv2

    rays = _rays(camera)  # (4, H, W, 3)
    normal = rot[:, 2]
    s = (normal @ t) / np.maximum(rays @ normal, 1e-9)  # (4, H, W) distance along each ray to the plane
    hit = rays * s[..., None] - t  # (4, H, W, 3)
    board = hit @ rot  # (4, H, W, 3) board coordinates (rot is orthonormal: R^T p)
    bx, by = board[..., 0] / square_mm + 1.0, board[..., 1] / square_mm + 1.0  # squares from the outer corner
    cols, rows = pattern[0] + 1, pattern[1] + 1
    inside = (bx >= 0) & (bx < cols) & (by >= 0) & (by < rows)
    margin = (bx >= -0.6) & (bx < cols + 0.6) & (by >= -0.6) & (by < rows + 0.6)  # the paper's white border
    dark = inside & ((np.floor(bx).astype(int) + np.floor(by).astype(int)) % 2 == 0)
    value = np.where(dark, 25.0, np.where(margin, 235.0, 120.0)) * (s > 0)  # (4, H, W)
    grey = value.mean(axis=0)  # (H, W) 2x2 supersampled
    if camera.blur_sigma_px > 0:
        grey = cv2.GaussianBlur(grey, (0, 0), camera.blur_sigma_px)
    if camera.noise_sigma > 0:
        grey = grey + np.random.default_rng(seed).normal(0.0, camera.noise_sigma, grey.shape)
    img = np.clip(np.round(grey), 0, 255).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def chessboard_views(camera: CameraModel, n_views: int = 12, seed: int = 0, pattern: tuple[int, int] = (9, 6),
                     square_mm: float = 25.0) -> list[np.ndarray]:
    """n_views frames of the board held at random poses (the simulated user of `calibrate camera`)."""
    rng = np.random.default_rng([seed, 0xC4E55])
    size = ((pattern[0] + 1) * square_mm, (pattern[1] + 1) * square_mm)
    views = []
    for i in range(n_views):
        # Hold the board so it spans 30-45 % of the image width whatever the lens (a fixed distance
        # puts it half out of a long lens's view), and keep its centre far enough from the edges.
        frac = float(rng.uniform(0.30, 0.45))
        z_mm = camera.focal_px * size[0] / (frac * camera.width_px)
        half_w, half_h = frac / 2, frac * camera.width_px * size[1] / size[0] / camera.height_px / 2
        rot, t = board_pose(rng, camera, size, distance_mm=(z_mm, z_mm), margins=(half_w + 0.08, half_h + 0.08))
        views.append(render_chessboard(camera, rot, t, pattern, square_mm, seed=seed * 1000 + i))
    return views
