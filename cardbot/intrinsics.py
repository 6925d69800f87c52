"""Camera intrinsics from chessboard views: the lens's focal length, centre and radial distortion.

A wide-angle webcam bends straight lines; the table calibration is a homography, which only
holds between straight-line (undistorted) images. `calibrate_intrinsics(images)` finds the
chessboard's inner corners in each view (cv2.findChessboardCorners + cornerSubPix) and fits
K and the distortion (cv2.calibrateCamera, radial k1, k2; tangential and k3 held at zero, which
suits webcams and keeps the fit stable with a dozen views). `Intrinsics.undistort_px` and
`distort_px` map points between the raw frame and the undistorted one with the same K.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from .errors import CardbotError

DEFAULT_PATTERN = (9, 6)  # inner corners (columns, rows) of the printed chessboard
DEFAULT_SQUARE_MM = 25.0
MIN_VIEWS = 6
INTRINSICS_SUFFIX = ".intrinsics.json"


class IntrinsicsError(CardbotError):
    """The chessboard views cannot give intrinsics, or an intrinsics file is missing or corrupt."""

    exit_code = 4


@dataclass(frozen=True)
class Intrinsics:
    camera_matrix: np.ndarray  # (3, 3) K, px
    dist_coeffs: np.ndarray  # (5,) OpenCV order k1, k2, p1, p2, k3
    frame_size_px: tuple[int, int]  # (width, height) the views had
    rms_px: float  # reprojection error of the chessboard corners
    views: int  # chessboard views used
    camera: str = ""  # the camera source spec
    created: str = ""

    def _check_size(self, frame_size_px: Optional[tuple[int, int]]) -> None:
        if frame_size_px is not None and tuple(frame_size_px) != tuple(self.frame_size_px):
            raise IntrinsicsError(f"the intrinsics are for {self.frame_size_px[0]}x{self.frame_size_px[1]} frames, "
                                  f"not {frame_size_px[0]}x{frame_size_px[1]}; calibrate the camera at this size")

    def undistort_px(self, points_px) -> np.ndarray:
        """(N, 2) raw px -> (N, 2) undistorted px (same K)."""
        import cv2

        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 1, 2)
        if len(pts) == 0:
            return np.zeros((0, 2))
        out = cv2.undistortPoints(pts, self.camera_matrix, self.dist_coeffs, R=None, P=self.camera_matrix,
                                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10))
        return out.reshape(-1, 2)

    def distort_px(self, points_px) -> np.ndarray:
        """(N, 2) undistorted px -> (N, 2) raw px."""
        import cv2

        pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
        if len(pts) == 0:
            return np.zeros((0, 2))
        k = self.camera_matrix
        norm = np.column_stack([(pts[:, 0] - k[0, 2]) / k[0, 0], (pts[:, 1] - k[1, 2]) / k[1, 1], np.ones(len(pts))])
        out, _ = cv2.projectPoints(norm.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, self.dist_coeffs)
        return out.reshape(-1, 2)

    def undistort_image(self, image_bgr: np.ndarray) -> np.ndarray:
        import cv2

        h, w = image_bgr.shape[:2]
        self._check_size((w, h))
        return cv2.undistort(image_bgr, self.camera_matrix, self.dist_coeffs, None, self.camera_matrix)

    def to_json(self) -> dict:
        return {"camera_matrix": self.camera_matrix.tolist(), "dist_coeffs": self.dist_coeffs.tolist(),
                "frame_size_px": list(self.frame_size_px), "rms_px": self.rms_px, "views": self.views,
                "camera": self.camera, "created": self.created}

    @classmethod
    def from_json(cls, d: dict) -> "Intrinsics":
        k = np.asarray(d["camera_matrix"], dtype=np.float64)
        dist = np.asarray(d["dist_coeffs"], dtype=np.float64).reshape(-1)
        if k.shape != (3, 3) or dist.size not in (4, 5, 8) or not (np.all(np.isfinite(k)) and np.all(np.isfinite(dist))):
            raise ValueError("intrinsics: camera_matrix must be 3x3 and dist_coeffs 4, 5 or 8 finite numbers")
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ValueError("intrinsics: focal lengths must be positive")
        return cls(k, dist, (int(d["frame_size_px"][0]), int(d["frame_size_px"][1])), float(d["rms_px"]),
                   int(d.get("views", 0)), str(d.get("camera", "")), str(d.get("created", "")))


def find_chessboard(image_bgr: np.ndarray, pattern: tuple[int, int] = DEFAULT_PATTERN) -> Optional[np.ndarray]:
    """(cols*rows, 2) sub-pixel inner corners, or None when the whole board is not seen."""
    import cv2

    grey = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY) if image_bgr.ndim == 3 else image_bgr
    found, corners = cv2.findChessboardCorners(grey, pattern, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    corners = cv2.cornerSubPix(grey, corners, (7, 7), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-3))
    return corners.reshape(-1, 2).astype(np.float64)


def board_points_mm(pattern: tuple[int, int] = DEFAULT_PATTERN, square_mm: float = DEFAULT_SQUARE_MM) -> np.ndarray:
    """(cols*rows, 3) the inner corners on the board, row by row, z = 0 (the detector's order)."""
    cols, rows = pattern
    grid = np.array([(c * square_mm, r * square_mm, 0.0) for r in range(rows) for c in range(cols)])
    return grid.astype(np.float32)


def calibrate_intrinsics(images: Iterable[np.ndarray], pattern: tuple[int, int] = DEFAULT_PATTERN,
                         square_mm: float = DEFAULT_SQUARE_MM, camera: str = "") -> Intrinsics:
    """Fit K and k1, k2 from chessboard views; views without the whole board are skipped."""
    import cv2

    image_pts, size = [], None
    for image in images:
        h, w = image.shape[:2]
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise IntrinsicsError(f"chessboard views differ in size ({size} and {(w, h)}); use one camera mode")
        corners = find_chessboard(image, pattern)
        if corners is not None:
            image_pts.append(corners.astype(np.float32))
    if len(image_pts) < MIN_VIEWS:
        raise IntrinsicsError(f"the chessboard ({pattern[0]}x{pattern[1]} inner corners) was found in {len(image_pts)} "
                              f"view(s); need at least {MIN_VIEWS}: hold the whole board in view, at different "
                              "angles and places, and keep it still")
    object_pts = [board_points_mm(pattern, square_mm)] * len(image_pts)
    flags = cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3
    rms, k, dist, _, _ = cv2.calibrateCamera(object_pts, image_pts, size, None, None, flags=flags)
    if not np.isfinite(rms) or rms > 2.0:
        raise IntrinsicsError(f"the chessboard fit is poor (reprojection error {rms:.2f} px); retake the views "
                              "with the board flat and still, at several tilts")
    return Intrinsics(k, dist.reshape(-1), size, float(rms), len(image_pts), camera,
                      dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"))


def save_intrinsics(intr: Intrinsics, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(intr.to_json(), indent=2) + "\n", encoding="utf-8")
    return path


def load_intrinsics(path: Path) -> Intrinsics:
    path = Path(path)
    if not path.is_file():
        raise IntrinsicsError(f"intrinsics file {path} does not exist; run `cardbot calibrate camera` or pass another")
    try:
        return Intrinsics.from_json(json.loads(path.read_text(encoding="utf-8")))
    except (ValueError, KeyError, TypeError, IndexError, UnicodeDecodeError) as e:
        raise IntrinsicsError(f"intrinsics file {path} is corrupt ({e}); run `cardbot calibrate camera` again") from None


def newest_intrinsics(folder: Path, camera: str, frame_size_px: tuple[int, int]) -> Optional[Path]:
    """The newest intrinsics file in the folder made with this camera at this frame size, or None."""
    folder = Path(folder)
    if not folder.is_dir():
        return None
    best = None
    for path in sorted(folder.glob("*" + INTRINSICS_SUFFIX), key=lambda p: p.stat().st_mtime):
        intr = load_intrinsics(path)
        if intr.camera == camera and tuple(intr.frame_size_px) == tuple(frame_size_px):
            best = path
    return best
