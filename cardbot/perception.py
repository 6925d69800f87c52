"""Frames to cards: run the detector and, when the camera is calibrated, put each card in table mm."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from .camera import Frame, FrameSource
from .config import Settings

ImageToTable = Callable[[np.ndarray], np.ndarray]  # (N, 2) px -> (N, 2) mm


@dataclass
class Perception:
    image_to_table: Optional[ImageToTable]  # None when the camera is not calibrated
    calibration_note: str  # said once to the user: which calibration is in use, or that there is none

    @property
    def calibrated(self) -> bool:
        return self.image_to_table is not None

    @classmethod
    def for_source(cls, source: FrameSource, settings: Settings) -> "Perception":
        """Use the calibration the settings name, the shipped one for the virtual tabletop, or the newest."""
        from .calibration import resolve_calibration

        cal, note = resolve_calibration(settings, source.spec)
        return cls(cal.px_to_table if cal is not None else None, note)

    def detect(self, frame: Frame) -> list:
        from .vision.detector import detect

        detections = detect(frame.image_bgr)
        if self.image_to_table is None or not detections:
            return detections
        centers_px = np.array([d.center_px for d in detections], dtype=np.float64)  # (N, 2)
        centers_mm = self.image_to_table(centers_px)  # (N, 2)
        return [
            dataclasses.replace(d, center_mm=(float(x), float(y)))
            for d, (x, y) in zip(detections, centers_mm)
        ]
