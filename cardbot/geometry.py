"""Frames and transforms: homographies (image <-> table), rigid 2-D fits (table <-> arm), board units.

Arrays of points are (N, 2) float64. Every fit refuses degenerate input with a DegenerateGeometry
error instead of returning a silently useless transform.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import CardbotError

BOARD_PITCHES_PER_UNIT = 6.0  # one card pitch = 1/6 board unit (the Blocks corpus's block pitch)


class DegenerateGeometry(CardbotError):
    """Too few points, or points that are collinear or coincident."""

    exit_code = 2


def as_points(points) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 1 and pts.size == 2:
        pts = pts.reshape(1, 2)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"expected (N, 2) points, got shape {pts.shape}")
    return pts


def apply_homography(h: np.ndarray, points) -> np.ndarray:
    pts = as_points(points)
    ones = np.ones((len(pts), 1))
    mapped = np.hstack([pts, ones]) @ np.asarray(h, dtype=np.float64).T  # (N, 3)
    w = mapped[:, 2:3]
    if np.any(np.abs(w) < 1e-12):
        raise DegenerateGeometry("a point maps to infinity (it lies on the horizon of the homography)")
    return mapped[:, :2] / w


def _check_spread(points: np.ndarray, what: str, min_points: int) -> None:
    if len(points) < min_points:
        raise DegenerateGeometry(f"{what}: need at least {min_points} points, got {len(points)}")
    centred = points - points.mean(axis=0)
    scale = np.sqrt((centred ** 2).sum(axis=1).mean())
    if scale < 1e-9:
        raise DegenerateGeometry(f"{what}: the points coincide")
    singular = np.linalg.svd(centred / scale, compute_uv=False)
    if singular[-1] / singular[0] < 1e-3:
        raise DegenerateGeometry(f"{what}: the points are collinear; spread them over the table")


def fit_homography(src, dst) -> np.ndarray:
    """Least-squares homography mapping src -> dst (normalised DLT), from >= 4 non-collinear points."""
    src, dst = as_points(src), as_points(dst)
    if len(src) != len(dst):
        raise ValueError("src and dst must have the same number of points")
    _check_spread(src, "homography source points", 4)
    _check_spread(dst, "homography target points", 4)
    ts, td = _normaliser(src), _normaliser(dst)
    a, b = apply_homography(ts, src), apply_homography(td, dst)
    rows = []
    for (x, y), (u, v) in zip(a, b):
        rows.append([-x, -y, -1, 0, 0, 0, u * x, u * y, u])
        rows.append([0, 0, 0, -x, -y, -1, v * x, v * y, v])
    for pts, what in ((a, "source"), (b, "target")):
        if not _has_general_quad(pts):
            raise DegenerateGeometry(f"homography: no four {what} points without three on a line; spread them out")
    _, _, vt = np.linalg.svd(np.asarray(rows))
    hn = vt[-1].reshape(3, 3)
    h = np.linalg.inv(td) @ hn @ ts
    if abs(h[2, 2]) < 1e-12:
        raise DegenerateGeometry("homography: the fit is degenerate")
    return h / h[2, 2]


def _has_general_quad(points: np.ndarray, tol: float = 1e-3) -> bool:
    """Whether some 4 of the (normalised) points have no 3 on a line, as a homography needs."""
    from itertools import combinations

    def area(i, j, k):
        (x1, y1), (x2, y2), (x3, y3) = points[i], points[j], points[k]
        return abs((x2 - x1) * (y3 - y1) - (x3 - x1) * (y2 - y1)) / 2

    for quad in combinations(range(min(len(points), 30)), 4):
        if all(area(*tri) > tol for tri in combinations(quad, 3)):
            return True
    return False


def _normaliser(points: np.ndarray) -> np.ndarray:
    """Similarity that moves the centroid to 0 and the mean distance to sqrt(2) (Hartley)."""
    centre = points.mean(axis=0)
    mean_dist = np.sqrt(((points - centre) ** 2).sum(axis=1)).mean()
    s = np.sqrt(2.0) / mean_dist
    return np.array([[s, 0, -s * centre[0]], [0, s, -s * centre[1]], [0, 0, 1.0]])


@dataclass(frozen=True)
class Rigid2D:
    """p' = R(theta) p + t, in millimetres; the table <-> arm transform (a flip may be allowed)."""

    rotation: np.ndarray  # (2, 2)
    translation: np.ndarray  # (2,)

    def apply(self, points) -> np.ndarray:
        return as_points(points) @ self.rotation.T + self.translation

    def inverse(self) -> "Rigid2D":
        r_inv = self.rotation.T
        return Rigid2D(r_inv, -r_inv @ self.translation)

    @property
    def angle_deg(self) -> float:
        return float(np.degrees(np.arctan2(self.rotation[1, 0], self.rotation[0, 0])))

    @property
    def reflected(self) -> bool:
        return bool(np.linalg.det(self.rotation) < 0)


def fit_rigid_2d(src, dst, allow_reflection: bool = False) -> Rigid2D:
    """Least-squares rotation + translation src -> dst (Kabsch), from >= 2 distinct points.

    The table frame (y to the image's top) and the arm frame can differ in handedness when the
    camera looks from the side; allow_reflection lets the fit take that mirror.
    """
    src, dst = as_points(src), as_points(dst)
    if len(src) != len(dst):
        raise ValueError("src and dst must have the same number of points")
    if len(src) < 2:
        raise DegenerateGeometry(f"rigid fit: need at least 2 points, got {len(src)}")
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - cs, dst - cd
    if np.sqrt((a ** 2).sum(axis=1)).max() < 1e-6:
        raise DegenerateGeometry("rigid fit: the points coincide")
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    if d < 0 and not allow_reflection:
        vt[-1] *= -1
    r = vt.T @ u.T
    return Rigid2D(r, cd - r @ cs)


def table_to_board(points_mm, pitch_mm: tuple[float, float]) -> np.ndarray:
    """Table mm -> board units: one card pitch (width+gap, height+gap) is 1/6 unit on each axis."""
    pts = as_points(points_mm)
    return pts / (BOARD_PITCHES_PER_UNIT * np.asarray(pitch_mm, dtype=np.float64))


def board_to_table(points_board, pitch_mm: tuple[float, float]) -> np.ndarray:
    pts = as_points(points_board)
    return pts * (BOARD_PITCHES_PER_UNIT * np.asarray(pitch_mm, dtype=np.float64))
