"""Errors of the card detector."""

from __future__ import annotations

import numpy as np

from ..errors import CardbotError


class BadImage(CardbotError):
    """The frame given to the detector is not a usable BGR image."""

    exit_code = 2


class IdentifierWeightsError(CardbotError):
    """The card-identifier weights file is missing or does not describe a usable network."""

    exit_code = 2


def check_bgr_image(image_bgr: object) -> np.ndarray:
    """Return the frame as a contiguous (H, W, 3) uint8 array, or raise BadImage saying why."""
    if not isinstance(image_bgr, np.ndarray):
        raise BadImage(f"expected a numpy image array, got {type(image_bgr).__name__}; "
                       "load the frame with cv2.imread or a camera source")
    if image_bgr.ndim == 2:
        raise BadImage(f"expected a colour (H, W, 3) BGR image, got a grey {image_bgr.shape} one; "
                       "convert it with cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)")
    if image_bgr.ndim != 3 or image_bgr.shape[2] not in (3, 4):
        raise BadImage(f"expected an (H, W, 3) BGR image, got shape {image_bgr.shape}")
    if image_bgr.dtype != np.uint8:
        raise BadImage(f"expected 8-bit pixels (uint8), got {image_bgr.dtype}; scale to 0..255 and cast")
    h, w = image_bgr.shape[:2]
    if h < 64 or w < 64:
        raise BadImage(f"image of {w}x{h} px is too small to find cards in; use at least 64x64 px")
    if image_bgr.shape[2] == 4:
        image_bgr = image_bgr[:, :, :3]
    return np.ascontiguousarray(image_bgr)
