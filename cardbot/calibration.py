"""Camera-to-arm calibration: compute from samples, save, load, find the newest.

Collect-then-compute: a walkthrough records samples (the image centre of a card placed under
the cup, and the cup's arm position); `compute_calibration` turns them into
image -> table (a homography) and table -> arm (a rigid 2-D transform), with the residual of
every point in mm. The table frame is defined here: origin at the centre of the sampled task
area, x along the image's rightward direction, y along the image's upward direction.

With camera intrinsics (cardbot.intrinsics, from the chessboard step) every pixel is undistorted
before the homography, so `image_to_table` maps undistorted px; the samples keep raw px.
`resolve_calibration` picks the calibration every other command uses.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CardbotError
from .geometry import DegenerateGeometry, Rigid2D, apply_homography, as_points, fit_homography
from .intrinsics import INTRINSICS_SUFFIX, Intrinsics
from .paths import data_dir, shipped_calibration_dir

FORMAT_VERSION = 2  # 2 added intrinsics and the card pitch; version 1 files still load
DEFAULT_MAX_RMS_MM = 2.0  # refuse to save a calibration worse than this
VIRTUAL_TABLETOP = "virtual-tabletop"  # the shipped calibration of the default virtual camera


class CalibrationError(CardbotError):
    """A calibration is missing, corrupt, or too inaccurate to trust."""

    exit_code = 4


@dataclass(frozen=True)
class Sample:
    center_px: tuple[float, float]  # detected centre of the card placed under the cup, raw image px
    arm_mm: tuple[float, float, float]  # the cup's position over the card, arm frame


@dataclass(frozen=True)
class Calibration:
    name: str
    created: str  # ISO 8601, UTC
    camera: str  # the camera source spec it was made with
    frame_size_px: tuple[int, int]  # (width, height)
    image_to_table: np.ndarray  # (3, 3) homography, undistorted image px -> table mm
    table_to_arm: Rigid2D  # table mm -> arm mm (x, y)
    table_z_mm: float  # arm z of the table surface (the cup touching a card)
    card_size_mm: tuple[float, float]  # (width, height)
    card_gap_mm: float  # the gap of a tidy layout; pitch = size + gap
    residuals_mm: tuple[float, ...]  # per sample, arm-frame distance of the mapped centre from the cup
    rms_mm: float
    task_area_mm: tuple[tuple[float, float], ...]  # polygon, table frame
    excluded: tuple[int, ...] = ()  # samples left out of the fit as outliers
    intrinsics: Intrinsics | None = None  # lens model; None = pixels are used as they are
    # when a point was left out: every point whose removal explains the data equally well (a
    # homography on few points cannot always tell which one is off); redo them all
    suspects: tuple[int, ...] = ()
    path: Path | None = field(default=None, compare=False)

    @property
    def pitch_mm(self) -> tuple[float, float]:
        return (self.card_size_mm[0] + self.card_gap_mm, self.card_size_mm[1] + self.card_gap_mm)

    def undistort_px(self, points_px) -> np.ndarray:
        pts = as_points(points_px)
        return pts if self.intrinsics is None else self.intrinsics.undistort_px(pts)

    def px_to_table(self, points_px) -> np.ndarray:
        """(N, 2) raw image px -> (N, 2) table mm."""
        return apply_homography(self.image_to_table, self.undistort_px(points_px))

    def table_to_px(self, points_mm) -> np.ndarray:
        """(N, 2) table mm -> (N, 2) raw image px."""
        und = apply_homography(np.linalg.inv(self.image_to_table), points_mm)
        return und if self.intrinsics is None else self.intrinsics.distort_px(und)

    def px_to_arm_mm(self, points_px) -> np.ndarray:
        return self.table_to_arm.apply(self.px_to_table(points_px))

    def table_to_arm_mm(self, points_mm) -> np.ndarray:
        return self.table_to_arm.apply(points_mm)

    def arm_to_table_mm(self, points_arm) -> np.ndarray:
        return self.table_to_arm.inverse().apply(points_arm)

    def to_json(self) -> dict:
        return {
            "format": FORMAT_VERSION, "name": self.name, "created": self.created, "camera": self.camera,
            "frame_size_px": list(self.frame_size_px), "image_to_table": self.image_to_table.tolist(),
            "table_to_arm": {"rotation": self.table_to_arm.rotation.tolist(),
                             "translation": self.table_to_arm.translation.tolist()},
            "table_z_mm": self.table_z_mm, "card_size_mm": list(self.card_size_mm), "card_gap_mm": self.card_gap_mm,
            "residuals_mm": list(self.residuals_mm), "rms_mm": self.rms_mm,
            "task_area_mm": [list(p) for p in self.task_area_mm], "excluded": list(self.excluded),
            "card_pitch_mm": list(self.pitch_mm), "suspects": list(self.suspects),
            "intrinsics": None if self.intrinsics is None else self.intrinsics.to_json(),
        }

    def summary(self) -> str:
        lens = "with lens correction" if self.intrinsics is not None else "no lens correction"
        return f"{self.name} ({self.created}, camera {self.camera}, RMS {self.rms_mm:.2f} mm, {lens})"


def compute_calibration(samples: list[Sample], *, name: str, camera: str, frame_size_px: tuple[int, int],
                        table_z_mm: float, card_size_mm=(63.0, 88.0), card_gap_mm: float = 10.0,
                        outlier_mm: float = 3.0, margin_mm: float = 20.0,
                        intrinsics: Intrinsics | None = None) -> Calibration:
    """Fit the transforms; with >= 5 samples, a single point far off the others' fit is left out."""
    px = as_points([s.center_px for s in samples])
    if intrinsics is not None:
        if tuple(intrinsics.frame_size_px) != (int(frame_size_px[0]), int(frame_size_px[1])):
            raise CalibrationError(f"the intrinsics are for {intrinsics.frame_size_px} frames but the samples are "
                                   f"{tuple(frame_size_px)}; calibrate the camera at this frame size")
        px = intrinsics.undistort_px(px)
    arm = as_points([s.arm_mm[:2] for s in samples])
    keep = np.arange(len(samples))
    suspects: list[int] = []
    if len(samples) >= 5:
        full_rms = _fit_rms_mm(px, arm)
        if full_rms > outlier_mm / 3.0:
            # One point is an outlier when the others agree far better without it than all do together.
            # With 6 points several such candidates can exist (5 points nearly pin an 8-parameter
            # homography, which can bend to absorb one bad point); the bent fits need a strong
            # perspective, so the candidate whose fit is the least projective wins (a camera over a
            # table changes scale only moderately across the image).
            rest = [np.delete(np.arange(len(samples)), i) for i in range(len(samples))]
            rest_rms = np.array([_fit_rms_mm(px[r], arm[r]) for r in rest])  # (N,)
            candidates = [i for i in range(len(samples)) if rest_rms[i] < full_rms / 3.0]
            if candidates:
                suspects = candidates
                best = min(candidates, key=lambda i: _perspective_strength(px[rest[i]], arm[rest[i]]))
                keep = rest[best]
    h_img_arm = fit_homography(px[keep], arm[keep])  # image px -> arm mm, on the table plane

    # The table frame: centred on the sampled area, axes along the image's right and up.
    origin = arm[keep].mean(axis=0)
    centre_px = px[keep].mean(axis=0)
    right = apply_homography(h_img_arm, [centre_px + [50.0, 0.0]])[0] - apply_homography(h_img_arm, [centre_px])[0]
    x_axis = right / np.linalg.norm(right)
    y_axis = np.array([-x_axis[1], x_axis[0]])  # +90 degrees: the arm frame is right-handed seen from above
    up = apply_homography(h_img_arm, [centre_px - [0.0, 50.0]])[0] - apply_homography(h_img_arm, [centre_px])[0]
    if float(up @ y_axis) <= 0:
        raise CalibrationError("the image looks mirrored relative to the arm (camera flipped?); "
                               "turn off the camera's mirror setting and calibrate again")
    table_to_arm = Rigid2D(np.column_stack([x_axis, y_axis]), origin)
    arm_to_table = table_to_arm.inverse()
    t_inv = np.eye(3)
    t_inv[:2, :2], t_inv[:2, 2] = arm_to_table.rotation, arm_to_table.translation
    image_to_table = t_inv @ h_img_arm
    image_to_table /= image_to_table[2, 2]

    mapped = table_to_arm.apply(apply_homography(image_to_table, px))
    residuals = np.sqrt(((mapped - arm) ** 2).sum(axis=1))
    rms = float(np.sqrt(np.mean(residuals[keep] ** 2)))
    table_pts = arm_to_table.apply(arm[keep])
    lo, hi = table_pts.min(axis=0) - margin_mm, table_pts.max(axis=0) + margin_mm
    area = ((lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1]))
    return Calibration(
        name=name, created=dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"), camera=camera,
        frame_size_px=(int(frame_size_px[0]), int(frame_size_px[1])), image_to_table=image_to_table,
        table_to_arm=table_to_arm, table_z_mm=float(table_z_mm), card_size_mm=tuple(map(float, card_size_mm)),
        card_gap_mm=float(card_gap_mm), residuals_mm=tuple(float(r) for r in residuals), rms_mm=rms,
        task_area_mm=tuple((float(x), float(y)) for x, y in area),
        excluded=tuple(int(i) for i in sorted(set(range(len(samples))) - set(keep.tolist()))),
        intrinsics=intrinsics, suspects=tuple(int(i) for i in suspects),
    )


def check_rms(cal: Calibration, max_rms_mm: float = DEFAULT_MAX_RMS_MM) -> Calibration:
    """The calibration, or CalibrationError when its RMS residual exceeds the limit (not to be saved)."""
    if not cal.rms_mm <= max_rms_mm:
        worst = int(np.argmax(cal.residuals_mm))
        raise CalibrationError(
            f"not saved: the RMS residual {cal.rms_mm:.2f} mm exceeds the limit {max_rms_mm:.2f} mm "
            f"(worst: point {worst + 1}, {cal.residuals_mm[worst]:.1f} mm); redo the points that are off "
            "(card centred under the cup, table clear), or raise --max-rms if you accept it")
    return cal


def _perspective_strength(px: np.ndarray, arm: np.ndarray) -> float:
    """Relative change of scale over 500 px of the image -> arm homography fitted to these points."""
    try:
        h = fit_homography(px, arm)
    except DegenerateGeometry:
        return float("inf")
    c = px.mean(axis=0)
    hc = h @ np.array([[1.0, 0.0, c[0]], [0.0, 1.0, c[1]], [0.0, 0.0, 1.0]])  # about the points' centre
    hc = hc / hc[2, 2]
    return float(np.hypot(hc[2, 0], hc[2, 1]) * 500.0)


def _fit_rms_mm(px: np.ndarray, arm: np.ndarray) -> float:
    """In-sample RMS (mm) of the image -> arm homography fitted to these points."""
    h = fit_homography(px, arm)
    return float(np.sqrt(np.mean(((apply_homography(h, px) - arm) ** 2).sum(axis=1))))


def calibration_dir() -> Path:
    return data_dir() / "calibration"


def save_calibration(cal: Calibration, folder: Path | None = None) -> Path:
    folder = Path(folder) if folder is not None else calibration_dir()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{cal.name}.json"
    path.write_text(json.dumps(cal.to_json(), indent=2) + "\n", encoding="utf-8")
    return path


def load_calibration(path: Path) -> Calibration:
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"calibration file {path} does not exist; run `cardbot calibrate` or pass another")
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
        if d.get("format") not in (1, FORMAT_VERSION):
            raise ValueError(f"format {d.get('format')!r}, expected {FORMAT_VERSION}")
        intr = Intrinsics.from_json(d["intrinsics"]) if d.get("intrinsics") else None
        h = np.asarray(d["image_to_table"], dtype=np.float64)
        rot = np.asarray(d["table_to_arm"]["rotation"], dtype=np.float64)
        trans = np.asarray(d["table_to_arm"]["translation"], dtype=np.float64)
        if h.shape != (3, 3) or rot.shape != (2, 2) or trans.shape != (2,):
            raise ValueError("transform matrices have the wrong shape")
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(rot)) and np.all(np.isfinite(trans))):
            raise ValueError("transforms contain non-finite numbers")
        if abs(abs(np.linalg.det(rot)) - 1.0) > 1e-6:
            raise ValueError("table_to_arm rotation is not a rotation")
        return Calibration(
            name=str(d["name"]), created=str(d["created"]), camera=str(d["camera"]),
            frame_size_px=(int(d["frame_size_px"][0]), int(d["frame_size_px"][1])), image_to_table=h,
            table_to_arm=Rigid2D(rot, trans), table_z_mm=float(d["table_z_mm"]),
            card_size_mm=(float(d["card_size_mm"][0]), float(d["card_size_mm"][1])),
            card_gap_mm=float(d["card_gap_mm"]), residuals_mm=tuple(float(r) for r in d["residuals_mm"]),
            rms_mm=float(d["rms_mm"]), task_area_mm=tuple((float(x), float(y)) for x, y in d["task_area_mm"]),
            excluded=tuple(int(i) for i in d.get("excluded", [])), intrinsics=intr,
            suspects=tuple(int(i) for i in d.get("suspects", [])), path=path,
        )
    except (ValueError, KeyError, TypeError, IndexError, UnicodeDecodeError) as e:
        what = e.args[0] if isinstance(e, KeyError) else e
        raise CalibrationError(f"calibration file {path} is corrupt ({what}); calibrate again or restore it") from None


def newest_calibration(folder: Path | None = None) -> Path | None:
    """The most recently created calibration file in the data directory, or None."""
    folder = Path(folder) if folder is not None else calibration_dir()
    files = sorted((p for p in folder.glob("*.json") if not p.name.endswith(INTRINSICS_SUFFIX)),
                   key=lambda p: p.stat().st_mtime) if folder.is_dir() else []
    return files[-1] if files else None


def virtual_tabletop_calibration_path() -> Path:
    return shipped_calibration_dir() / f"{VIRTUAL_TABLETOP}.json"


def resolve_calibration(settings, camera_spec: str) -> tuple[Calibration | None, str]:
    """The calibration a command should use for this camera, and one line to tell the user which.

    Order: the `calibration` setting (a file; an error if it is broken); else, for the virtual
    tabletop (`sim`, `sim:SEED`), the shipped virtual-tabletop calibration; else the newest file in
    the data directory's calibration folder; else none (the note says how to make one)."""
    from .camera import parse_sim_seed

    chosen = str(getattr(settings, "calibration", "") or "")
    if chosen:
        cal = load_calibration(Path(chosen).expanduser())
        return cal, f"calibration: {cal.summary()} (from the calibration setting)"
    if parse_sim_seed(str(camera_spec)) is not None and virtual_tabletop_calibration_path().is_file():
        cal = load_calibration(virtual_tabletop_calibration_path())
        return cal, f"calibration: {cal.summary()} (shipped for the virtual tabletop)"
    newest = newest_calibration()
    if newest is None:
        return None, (f"no calibration: none in {calibration_dir()}; table positions are unknown "
                      "(run `cardbot calibrate` to make one)")
    cal = load_calibration(newest)
    note = f"calibration: {cal.summary()} (the newest in {calibration_dir()})"
    if cal.camera != str(camera_spec):
        note += f"; note: it was made with camera {cal.camera!r}, not {camera_spec!r}"
    return cal, note
