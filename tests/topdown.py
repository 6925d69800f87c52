"""Constructed frames seen straight from above: table mm (y up, origin at the frame centre) to
image px at a fixed scale, and a card's corners in such a frame (shared by the vision tests)."""

from __future__ import annotations

import cv2
import numpy as np


def table_to_image(width_px: int, height_px: int, px_per_mm: float = 2.0) -> np.ndarray:
    """3x3 table mm -> image px of a camera looking straight down at the frame's centre."""
    return np.array([[px_per_mm, 0, width_px / 2], [0, -px_per_mm, height_px / 2], [0, 0, 1.0]])


def card_px(centre_mm, angle_deg: float, table_to_px: np.ndarray, size_mm=(63.0, 88.0)) -> np.ndarray:
    """(4, 2) image px corners of a card at centre_mm turned by angle_deg (CCW on the table)."""
    t = np.radians(angle_deg)
    u, v = np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])
    c, hw, hh = np.asarray(centre_mm, float), size_mm[0] / 2, size_mm[1] / 2
    mm = np.array([c - hw * u - hh * v, c + hw * u - hh * v, c + hw * u + hh * v, c - hw * u + hh * v])
    return cv2.perspectiveTransform(mm.reshape(1, -1, 2), table_to_px)[0]
