"""Frames to cards: run the detector and, when the camera is calibrated, put each card in table mm."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Optional

import numpy as np

from .camera import Frame, FrameSource
from .config import Settings

if TYPE_CHECKING:
    from .calibration import Calibration

ImageToTable = Callable[[np.ndarray], np.ndarray]  # (N, 2) px -> (N, 2) mm


@dataclass
class Perception:
    image_to_table: Optional[ImageToTable]  # None when the camera is not calibrated
    calibration_note: str  # said once to the user: which calibration is in use, or that there is none
    card_size_mm: tuple[float, float] = (63.0, 88.0)
    min_confidence: float = 0.6
    thorough: bool = False  # the detector's thorough search (Settings.thorough_for)
    calibration: Optional["Calibration"] = None  # the one image_to_table comes from, when there is one

    @property
    def calibrated(self) -> bool:
        return self.image_to_table is not None

    @classmethod
    def for_source(cls, source: FrameSource, settings: Settings, single_frame: bool = True) -> "Perception":
        """Use the calibration the settings name, the shipped one for the virtual tabletop, or the newest.
        single_frame: one frame is wanted, not a stream (the thorough search's "auto" is on)."""
        from .calibration import resolve_calibration

        cal, note = resolve_calibration(settings, source.spec)
        return cls(cal.px_to_table if cal is not None else None, note,
                   (settings.card_width_mm, settings.card_height_mm), settings.min_confidence,
                   settings.thorough_for(single_frame), cal)

    def detect(self, frame: Frame) -> list:
        """The cards in the frame; with a calibration the detector also uses the known card size,
        and each card gets its centre in table mm (lens distortion undone by the calibration)."""
        from .vision.detector import detect

        return detect(frame.image_bgr, self.image_to_table, min_confidence=self.min_confidence,
                      card_size_mm=self.card_size_mm, thorough=self.thorough)
