"""The camera sensor's part of a frame: optical blur, noise and JPEG; plus the surface-grain bank.

Noise comes from seeded banks a little larger than the frame, cropped at a per-frame offset:
generating fresh Gaussian noise for every 1280x720 frame would cost more than the rest of a render.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from cardbot.sim.camera_model import CameraModel

NOISE_PAD = 48  # the banks' extra rows and columns (the range of the per-frame offsets)


@lru_cache(maxsize=4)
def grain_bank(height: int, width: int) -> np.ndarray:
    """Unit-variance, slightly smoothed noise a little larger than the canvas (float32)."""
    rng = np.random.default_rng([height, width, 0x62A1])
    g = cv2.GaussianBlur(rng.standard_normal((height + NOISE_PAD, width + NOISE_PAD), np.float32), (0, 0), 0.7)
    g /= max(float(g.std()), 1e-6)
    g.setflags(write=False)
    return g


@lru_cache(maxsize=4)
def _noise_bank(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit Gaussian noise a little larger than the frame, times _NOISE_UNIT, split into its positive
    and negative parts (uint8 each): frames crop it at a seeded offset, scale it to their sigma
    and apply it with two saturating uint8 operations."""
    rng = np.random.default_rng([height, width, 0x9015E])
    noise = rng.standard_normal((height + NOISE_PAD, width + NOISE_PAD, 3), np.float32) * _NOISE_UNIT
    pos = np.clip(noise + 0.5, 0, 255).astype(np.uint8)
    neg = np.clip(0.5 - noise, 0, 255).astype(np.uint8)
    pos.setflags(write=False)
    neg.setflags(write=False)
    return pos, neg


_NOISE_UNIT = 32.0


@lru_cache(maxsize=4)
def _scaled_noise(height: int, width: int, sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The noise bank scaled to one camera's sigma (cached: a camera keeps its sigma): (positive,
    negative) parts, then both turned by 180 degrees, stored as they are read (OpenCV copies an
    array with negative strides first: 9 ms an operation at 720p, against 0.4 ms)."""
    pos, neg = _noise_bank(height, width)
    k = sigma / _NOISE_UNIT
    pos, neg = cv2.convertScaleAbs(pos, alpha=k), cv2.convertScaleAbs(neg, alpha=k)
    out = pos, neg, np.ascontiguousarray(pos[::-1, ::-1]), np.ascontiguousarray(neg[::-1, ::-1])
    for a in out:
        a.setflags(write=False)
    return out


def apply_sensor(frame: np.ndarray, camera: CameraModel, seed: int) -> np.ndarray:
    if camera.blur_sigma_px > 0.05:
        frame = cv2.GaussianBlur(frame, (0, 0), camera.blur_sigma_px)
    if camera.noise_sigma > 0:
        h, w = frame.shape[:2]
        pos, neg, pos_turned, neg_turned = _scaled_noise(h, w, round(camera.noise_sigma, 3))
        rng = np.random.default_rng([seed, 0x9015E])
        dx, dy = (int(v) for v in rng.integers(0, NOISE_PAD + 1, 2))
        if rng.random() < 0.5:  # twice as many noise fields from the same bank: the crop turned round
            # (the crop [dy:dy+h, dx:dx+w] turned is the turned bank's [PAD-dy:PAD-dy+h, PAD-dx:PAD-dx+w])
            pos, neg, dy, dx = pos_turned, neg_turned, NOISE_PAD - dy, NOISE_PAD - dx
        frame = cv2.subtract(cv2.add(frame, pos[dy : dy + h, dx : dx + w]), neg[dy : dy + h, dx : dx + w])
    if camera.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(camera.jpeg_quality)])
        frame = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return frame
