"""The raw samples of a calibration, kept beside it so it can be recomputed offline.

Layout, in the calibration folder:
    NAME.json                 the calibration (cardbot.calibration)
    NAME.samples/samples.json what was measured: per point the arm pose and the detected centre,
                              plus camera, frame size, table height, card size, intrinsics
    NAME.samples/background.png   the empty table, taken first
    NAME.samples/point-01.png ... the frame of each point's card (arm parked)

`recompute(folder)` re-detects every card centre from the saved frames and fits again.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from .calibration import Calibration, CalibrationError, Sample, compute_calibration
from .intrinsics import Intrinsics

SAMPLES_FORMAT = 1


@dataclass(frozen=True)
class SampleSet:
    name: str
    camera: str
    frame_size_px: tuple[int, int]
    table_z_mm: float
    card_size_mm: tuple[float, float]
    card_gap_mm: float
    samples: tuple[Sample, ...]
    frames: tuple[Optional[np.ndarray], ...] = field(default=(), repr=False)  # (H, W, 3) per sample
    background: Optional[np.ndarray] = field(default=None, repr=False)
    intrinsics: Optional[Intrinsics] = None
    created: str = ""


def samples_dir_for(calibration_json: Path) -> Path:
    p = Path(calibration_json)
    return p.with_name(p.stem + ".samples")


def save_samples(sset: SampleSet, folder: Path) -> Path:
    """Write the sample set (PNG frames + samples.json) into folder; returns the folder."""
    import cv2

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    points = []
    for i, s in enumerate(sset.samples):
        frame_name = None
        if i < len(sset.frames) and sset.frames[i] is not None:
            frame_name = f"point-{i + 1:02d}.png"
            _write_png(cv2, folder / frame_name, sset.frames[i])
        points.append({"center_px": list(s.center_px), "arm_mm": list(s.arm_mm), "frame": frame_name})
    if sset.background is not None:
        _write_png(cv2, folder / "background.png", sset.background)
    meta = {"format": SAMPLES_FORMAT, "name": sset.name, "camera": sset.camera,
            "created": sset.created or dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
            "frame_size_px": list(sset.frame_size_px), "table_z_mm": sset.table_z_mm,
            "card_size_mm": list(sset.card_size_mm), "card_gap_mm": sset.card_gap_mm,
            "background": "background.png" if sset.background is not None else None,
            "intrinsics": None if sset.intrinsics is None else sset.intrinsics.to_json(), "points": points}
    (folder / "samples.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return folder


def _write_png(cv2, path: Path, image: np.ndarray) -> None:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise CalibrationError(f"could not encode {path.name} as PNG")
    path.write_bytes(data.tobytes())


def load_samples(folder: Path) -> SampleSet:
    """Read a samples folder (see the module docstring); CalibrationError when missing or corrupt."""
    import cv2

    folder = Path(folder)
    meta_path = folder / "samples.json"
    if not meta_path.is_file():
        raise CalibrationError(f"{folder} holds no samples.json; pass a calibration's NAME.samples folder")
    try:
        d = json.loads(meta_path.read_text(encoding="utf-8"))
        if d.get("format") != SAMPLES_FORMAT:
            raise ValueError(f"format {d.get('format')!r}, expected {SAMPLES_FORMAT}")
        samples, frames = [], []
        for pt in d["points"]:
            samples.append(Sample((float(pt["center_px"][0]), float(pt["center_px"][1])),
                                  tuple(float(v) for v in pt["arm_mm"][:3])))
            frames.append(_read_png(cv2, folder / pt["frame"]) if pt.get("frame") else None)
        background = _read_png(cv2, folder / d["background"]) if d.get("background") else None
        intr = Intrinsics.from_json(d["intrinsics"]) if d.get("intrinsics") else None
        return SampleSet(str(d["name"]), str(d["camera"]), (int(d["frame_size_px"][0]), int(d["frame_size_px"][1])),
                         float(d["table_z_mm"]), (float(d["card_size_mm"][0]), float(d["card_size_mm"][1])),
                         float(d["card_gap_mm"]), tuple(samples), tuple(frames), background, intr, str(d["created"]))
    except (ValueError, KeyError, TypeError, IndexError, UnicodeDecodeError) as e:
        what = e.args[0] if isinstance(e, KeyError) else e
        raise CalibrationError(f"samples in {folder} are corrupt ({what}); recalibrate or restore them") from None


def _read_png(cv2, path: Path) -> np.ndarray:
    data = np.fromfile(str(path), dtype=np.uint8) if path.is_file() else None
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data is not None and data.size else None
    if image is None:
        raise ValueError(f"frame {path.name} is missing or not a readable image")
    return image


def redetect(sset: SampleSet, intrinsics: Optional[Intrinsics] = None) -> tuple[Sample, ...]:
    """The samples with each centre measured again from its saved frame (where there is one)."""
    from .calibration_card import find_card_centres

    intr = intrinsics if intrinsics is not None else sset.intrinsics
    out = []
    for i, (s, frame) in enumerate(zip(sset.samples, sset.frames + (None,) * len(sset.samples))):
        if frame is None:
            out.append(s)
            continue
        found = find_card_centres(frame, sset.background, intr.undistort_px if intr else None,
                                  intr.distort_px if intr else None)
        if len(found.cards) != 1:
            raise CalibrationError(f"point {i + 1}: its saved frame shows {found.describe()}, not one card; "
                                   "delete that point from samples.json or recalibrate")
        out.append(Sample(found.cards[0].center_px, s.arm_mm))
    return tuple(out)


def recompute(folder: Path, *, name: Optional[str] = None, intrinsics: Optional[Intrinsics] = None,
              detect_again: bool = True) -> tuple[Calibration, SampleSet]:
    """Fit a calibration again from a samples folder (re-detecting the centres from the frames)."""
    sset = load_samples(folder)
    intr = intrinsics if intrinsics is not None else sset.intrinsics
    samples = redetect(sset, intr) if detect_again else sset.samples
    cal = compute_calibration(list(samples), name=name or sset.name, camera=sset.camera,
                              frame_size_px=sset.frame_size_px, table_z_mm=sset.table_z_mm,
                              card_size_mm=sset.card_size_mm, card_gap_mm=sset.card_gap_mm, intrinsics=intr)
    return cal, sset
