"""Drawing on frames: card outlines and labels (detect), and later heat maps and pick/place marks."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import BadInput

GREEN = (60, 200, 60)
ORANGE = (0, 140, 255)
RED = (40, 40, 230)


def draw_detections(image_bgr: np.ndarray, detections: Sequence) -> np.ndarray:
    """A copy of the frame with each card's outline, centre and label drawn (flagged cards in orange/red)."""
    import cv2

    canvas = image_bgr.copy()
    scale = max(1.0, canvas.shape[1] / 1280.0)
    thick = max(1, int(round(2 * scale)))
    for det in detections:
        colour = GREEN if not det.flags else (RED if "cut" in det.flags or det.card == "unknown" else ORANGE)
        corners = np.asarray(det.corners_px, dtype=np.float64).reshape(-1, 1, 2)
        cv2.polylines(canvas, [np.round(corners).astype(np.int32)], True, colour, thick, cv2.LINE_AA)
        u, v = (int(round(c)) for c in det.center_px)
        cv2.circle(canvas, (u, v), thick + 2, colour, -1, cv2.LINE_AA)
        label = f"{det.card} {det.confidence:.2f}" + (f" [{','.join(det.flags)}]" if det.flags else "")
        org = (u - 30, v - 10)
        cv2.putText(canvas, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
        cv2.putText(canvas, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, colour, thick, cv2.LINE_AA)
    return canvas


def write_image(path: Path, image_bgr: np.ndarray) -> None:
    """Write a PNG/JPEG, or raise BadInput naming the path."""
    import cv2

    path = Path(path)
    if path.suffix.lower() not in (".png", ".jpg", ".jpeg", ".bmp"):
        raise BadInput(f"overlay path {path}: use a .png or .jpg file name")
    if not path.parent.exists():
        raise BadInput(f"overlay path {path}: folder {path.parent} does not exist")
    ok, data = cv2.imencode(path.suffix.lower(), image_bgr)
    if not ok:
        raise BadInput(f"overlay path {path}: could not encode the image")
    try:
        path.write_bytes(data.tobytes())
    except OSError as e:
        raise BadInput(f"overlay path {path}: cannot write ({e.strerror})") from None
