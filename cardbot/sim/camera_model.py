"""A pinhole camera above the table: pose, intrinsics, radial distortion and sensor effects.

Pixel convention (OpenCV's): pixel (u, v) has its centre at integer coordinates, so the
top-left pixel covers [-0.5, 0.5] x [-0.5, 0.5] and the image spans [-0.5, W - 0.5].
Table frame: millimetres, x to the image's right, y to the image's top, z up, origin at the
workspace centre; the table surface is z = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from cardbot.errors import CardbotError


class CameraModelError(CardbotError):
    """A camera model has impossible parameters (or a point cannot be projected)."""

    exit_code = 2


@dataclass(frozen=True)
class CameraModel:
    width_px: int = 1280
    height_px: int = 720
    focal_px: float = 1400.0  # focal length in pixels (square pixels)
    height_mm: float = 600.0  # height of the optical centre above the table
    tilt_deg: float = 0.0  # 0 = looking straight down; >0: the camera sits toward the image bottom (-y) and looks forward
    yaw_deg: float = 0.0  # rotation of the camera about the vertical, counter-clockwise from above
    target_mm: tuple[float, float] = (0.0, 0.0)  # the table point on the optical axis
    principal_offset_px: tuple[float, float] = (0.0, 0.0)  # principal point minus the image centre
    k1: float = 0.0  # radial distortion: r_d = r (1 + k1 r^2 + k2 r^4), r in normalised units
    k2: float = 0.0
    noise_sigma: float = 0.0  # sensor noise, std in 8-bit grey levels
    blur_sigma_px: float = 0.0  # optical blur (Gaussian std) in output pixels
    jpeg_quality: int = 0  # 0 = no JPEG round trip, else 1..100

    def __post_init__(self) -> None:
        if self.width_px < 16 or self.height_px < 16:
            raise CameraModelError(f"camera image {self.width_px}x{self.height_px} px is too small; use at least 16x16")
        if self.focal_px <= 0 or self.height_mm <= 0:
            raise CameraModelError("camera focal_px and height_mm must be positive")
        if not 0.0 <= self.tilt_deg < 80.0:
            raise CameraModelError(f"camera tilt {self.tilt_deg} deg is out of range; use 0..80")
        if not 0 <= self.jpeg_quality <= 100:
            raise CameraModelError(f"jpeg_quality {self.jpeg_quality} must be 0 (off) or 1..100")
        if self.noise_sigma < 0 or self.blur_sigma_px < 0:
            raise CameraModelError("noise_sigma and blur_sigma_px must be >= 0")

    # --- intrinsics and pose -------------------------------------------------------------
    @property
    def principal_px(self) -> tuple[float, float]:
        return ((self.width_px - 1) / 2 + self.principal_offset_px[0], (self.height_px - 1) / 2 + self.principal_offset_px[1])

    def intrinsics(self) -> np.ndarray:
        cx, cy = self.principal_px
        return np.array([[self.focal_px, 0.0, cx], [0.0, self.focal_px, cy], [0.0, 0.0, 1.0]])  # (3, 3)

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, C): R maps table vectors into camera axes (x right, y down, z forward); C is the centre in mm."""
        tilt, yaw = math.radians(self.tilt_deg), math.radians(self.yaw_deg)
        back = np.array([-math.sin(yaw), math.cos(yaw), 0.0])  # the image's "up" direction on the table
        target = np.array([self.target_mm[0], self.target_mm[1], 0.0])
        centre = target - back * self.height_mm * math.tan(tilt) + np.array([0.0, 0.0, self.height_mm])
        z_axis = (target - centre) / np.linalg.norm(target - centre)
        x_axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])  # horizontal, hence perpendicular to z_axis
        y_axis = np.cross(z_axis, x_axis)
        return np.stack([x_axis, y_axis, z_axis]), centre  # (3, 3), (3,)

    def homography_table_to_image(self) -> np.ndarray:
        """3x3 homography from table mm (z = 0) to undistorted image px."""
        return _homography(self).copy()

    # --- projection ----------------------------------------------------------------------
    def table_to_image(self, points_mm: np.ndarray) -> np.ndarray:
        """(N, 2) table mm -> (N, 2) image px, lens distortion included."""
        pts = np.asarray(points_mm, dtype=np.float64).reshape(-1, 2)
        h = _homography(self)
        xyw = np.column_stack([pts, np.ones(len(pts))]) @ h.T  # (N, 3)
        if np.any(xyw[:, 2] <= 0):
            raise CameraModelError("a table point lies behind the camera; reduce the tilt or move the point")
        und = xyw[:, :2] / xyw[:, 2:3]  # (N, 2) undistorted px
        return self.distort_px(und)

    def image_to_table(self, points_px: np.ndarray) -> np.ndarray:
        """(N, 2) image px -> (N, 2) table mm: undistort, then the inverse plane homography."""
        und = self.undistort_px(np.asarray(points_px, dtype=np.float64).reshape(-1, 2))
        h_inv = np.linalg.inv(_homography(self))
        xyw = np.column_stack([und, np.ones(len(und))]) @ h_inv.T  # (N, 3)
        if np.any(xyw[:, 2] <= 0):
            raise CameraModelError("an image point looks above the horizon and meets no table")
        return xyw[:, :2] / xyw[:, 2:3]

    @property
    def has_distortion(self) -> bool:
        return self.k1 != 0.0 or self.k2 != 0.0

    def distort_px(self, und_px: np.ndarray) -> np.ndarray:
        """Undistorted px -> distorted (observed) px, (N, 2)."""
        if not self.has_distortion:
            return np.array(und_px, dtype=np.float64)
        cx, cy = self.principal_px
        n = (und_px - (cx, cy)) / self.focal_px  # (N, 2) normalised
        r2 = np.sum(n * n, axis=1, keepdims=True)
        return n * (1.0 + self.k1 * r2 + self.k2 * r2 * r2) * self.focal_px + (cx, cy)

    def undistort_px(self, dist_px: np.ndarray) -> np.ndarray:
        """Distorted px -> undistorted px, (N, 2), by Newton's method on the radius."""
        if not self.has_distortion:
            return np.array(dist_px, dtype=np.float64)
        cx, cy = self.principal_px
        nd = (dist_px - (cx, cy)) / self.focal_px  # (N, 2)
        rd = np.hypot(nd[:, 0], nd[:, 1])  # (N,)
        r = _radius_guess(self.k1, self.k2, rd)
        for _ in range(20):  # Newton on r (1 + k1 r^2 + k2 r^4) = rd; converges in 1-3 steps from the guess
            r2 = r * r
            f = r * (1 + self.k1 * r2 + self.k2 * r2 * r2) - rd
            df = 1 + 3 * self.k1 * r2 + 5 * self.k2 * r2 * r2
            r = r - f / np.where(np.abs(df) < 1e-9, 1e-9, df)
            if np.max(np.abs(f), initial=0.0) < 1e-13:
                break
        scale = np.where(rd > 1e-12, r / np.maximum(rd, 1e-12), 1.0)
        return nd * scale[:, None] * self.focal_px + (cx, cy)

    def undistort_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) float32 maps: the undistorted px seen at every output pixel (for cv2.remap).

        Radial distortion scales each pixel's offset from the principal point by a factor that
        depends on its radius only, so that factor comes from a dense 1-D table, exact at its
        nodes (error far below the 1/32 px of OpenCV's fixed-point maps)."""
        cx, cy = self.principal_px
        f = self.focal_px
        dx = (np.arange(self.width_px, dtype=np.float32) - np.float32(cx))[None, :] / np.float32(f)  # (1, W)
        dy = (np.arange(self.height_px, dtype=np.float32) - np.float32(cy))[:, None] / np.float32(f)  # (H, 1)
        rd = np.sqrt(dx * dx + dy * dy)  # (H, W)
        if not self.has_distortion:
            scale = np.ones_like(rd)
        else:
            nodes_rd = np.linspace(0.0, float(rd.max()) * 1.001 + 1e-6, 8192)
            pts = np.column_stack([nodes_rd, np.zeros_like(nodes_rd)]) * f + (cx, cy)
            nodes_r = (self.undistort_px(pts)[:, 0] - cx) / f
            ratio = np.where(nodes_rd > 0, nodes_r / np.maximum(nodes_rd, 1e-12), 1.0)
            ratio[0] = 1.0 / (1.0 + 0.0)  # at the centre the factor tends to 1
            scale = np.interp(rd, nodes_rd, ratio).astype(np.float32)
        return (np.float32(cx) + dx * f * scale).astype(np.float32), (np.float32(cy) + dy * f * scale).astype(np.float32)

    def px_per_mm_at(self, point_mm: tuple[float, float]) -> float:
        """Approximate image scale (px per table mm) near a table point."""
        p = np.array([point_mm, (point_mm[0] + 1.0, point_mm[1]), (point_mm[0], point_mm[1] + 1.0)])
        q = self.table_to_image(p)
        (ax, ay), (bx, by) = q[1] - q[0], q[2] - q[0]
        return float(math.sqrt(abs(ax * by - ay * bx)))

    def footprint_mm(self, margin_px: float = 0.0, samples: int = 16) -> np.ndarray:
        """The table region the image sees, as a polygon (M, 2) in mm (border sampled, distortion-aware)."""
        w, h, m = self.width_px, self.height_px, margin_px
        t = np.linspace(0.0, 1.0, samples, endpoint=False)
        lo_u, hi_u, lo_v, hi_v = -0.5 + m, w - 0.5 - m, -0.5 + m, h - 0.5 - m
        top = np.c_[lo_u + t * (hi_u - lo_u), np.full_like(t, lo_v)]
        right = np.c_[np.full_like(t, hi_u), lo_v + t * (hi_v - lo_v)]
        bottom = np.c_[hi_u - t * (hi_u - lo_u), np.full_like(t, hi_v)]
        left = np.c_[np.full_like(t, lo_u), hi_v - t * (hi_v - lo_v)]
        return self.image_to_table(np.vstack([top, right, bottom, left]))

    def sharp(self) -> "CameraModel":
        """The same geometry with no noise, blur or JPEG (for exact tests and overlays)."""
        return replace(self, noise_sigma=0.0, blur_sigma_px=0.0, jpeg_quality=0)


def _radius_guess(k1: float, k2: float, rd: np.ndarray) -> np.ndarray:
    """Undistorted radius for each distorted one, from a dense 1-D table (exact at its nodes)."""
    if rd.size < 4096:
        return rd / (1 + k1 * rd**2 + k2 * rd**4)
    nodes_r = np.linspace(0.0, 1.05 * float(rd.max()) + 1e-9, 4096)
    nodes_rd = nodes_r * (1 + k1 * nodes_r**2 + k2 * nodes_r**4)
    if np.any(np.diff(nodes_rd) <= 0):  # distortion folds over inside the image: fall back
        return rd / (1 + k1 * rd**2 + k2 * rd**4)
    return np.interp(rd, nodes_rd, nodes_r)


def lens_folds(camera: CameraModel, margin: float = 1.02) -> bool:
    """Whether the radial distortion stops growing with the radius before the frame's farthest
    pixel (times margin): there the image cannot be undistorted, as no real lens looks like that."""
    if not camera.has_distortion:
        return False
    cx, cy = camera.principal_px
    far = max(math.hypot(u - cx, v - cy) for u in (0.0, camera.width_px) for v in (0.0, camera.height_px))
    rd_max = margin * far / camera.focal_px
    r = np.linspace(0.0, 3.0 * rd_max + 1.0, 8192)
    rd = r * (1 + camera.k1 * r**2 + camera.k2 * r**4)
    turns = np.flatnonzero(np.diff(rd) <= 0)
    return bool(len(turns)) and float(rd[: turns[0] + 1].max()) < rd_max


@lru_cache(maxsize=256)
def _homography(camera: CameraModel) -> np.ndarray:
    rot, centre = camera.pose()
    t = -rot @ centre  # (3,)
    h = camera.intrinsics() @ np.c_[rot[:, 0], rot[:, 1], t]  # (3, 3): the z = 0 plane
    return h / h[2, 2]


def fit_focal_px(width_px: int, height_px: int, area_mm: tuple[float, float], height_mm: float,
                 tilt_deg: float, yaw_deg: float = 0.0, margin: float = 1.06, k1: float = 0.0, k2: float = 0.0) -> float:
    """The longest focal length at which the camera still sees the whole area (times margin)."""
    ax, ay = area_mm[0] * margin / 2, area_mm[1] * margin / 2
    corners = np.array([[-ax, -ay], [ax, -ay], [ax, ay], [-ax, ay], [0, ay], [0, -ay], [ax, 0], [-ax, 0]])
    lo, hi = 50.0, 20000.0
    for _ in range(50):  # bisection: the area fits at short focal lengths
        f = math.sqrt(lo * hi)
        cam = CameraModel(width_px, height_px, f, height_mm, tilt_deg, yaw_deg, k1=k1, k2=k2)
        px = cam.table_to_image(corners)
        inside = np.all((px >= -0.5) & (px <= (width_px - 0.5, height_px - 0.5)))
        lo, hi = (f, hi) if inside else (lo, f)
    return lo


def default_camera(width_px: int = 1280, height_px: int = 720) -> CameraModel:
    """The virtual tabletop's standard camera: fixed, 12 deg tilt, framing a ~600 x 340 mm task area."""
    tilt, height = 12.0, 620.0
    k1 = -0.03  # a webcam's mild barrel distortion
    focal = fit_focal_px(width_px, height_px, (600.0, 340.0), height, tilt, margin=1.08, k1=k1)
    return CameraModel(width_px, height_px, focal, height, tilt, 0.0, k1=k1,
                       noise_sigma=2.0, blur_sigma_px=0.6, jpeg_quality=92)


def random_camera(seed: int, width_px: int = 1280, height_px: int = 720, max_tilt_deg: float = 30.0,
                  area_mm: tuple[float, float] = (600.0, 340.0), max_yaw_deg: float = 8.0,
                  zoom_range: tuple[float, float] = (0.85, 1.15)) -> CameraModel:
    """A camera drawn from the seed: height, tilt up to max_tilt_deg, yaw, zoom, principal-point
    offset, distortion, noise, blur and JPEG quality all vary continuously.

    zoom 1 frames the whole area; the default range keeps roughly the task area in view. For
    phone-like close-ups, where a few cards fill the frame, pass e.g. zoom_range=(0.9, 3.0):
    random_scene(camera=...) then puts only as many cards as fit the smaller view."""
    rng = np.random.default_rng([seed, 0xCA11])
    tilt = float(rng.uniform(0.0, max_tilt_deg))
    yaw = float(rng.uniform(-max_yaw_deg, max_yaw_deg))
    height = float(rng.uniform(420.0, 900.0))
    k1 = float(rng.uniform(-0.12, 0.04))
    k2 = float(rng.uniform(-0.02, 0.03)) if rng.random() < 0.5 else 0.0
    fit = fit_focal_px(width_px, height_px, area_mm, height, tilt, yaw, margin=1.05, k1=k1, k2=k2)
    lo, hi = zoom_range
    focal = fit * float(np.exp(rng.uniform(np.log(lo), np.log(hi))))  # some frames see more, some less
    offset = (float(rng.normal(0, 0.01 * width_px)), float(rng.normal(0, 0.01 * height_px)))
    target = (float(rng.normal(0, 15)), float(rng.normal(0, 10)))
    cam = CameraModel(width_px, height_px, focal, height, tilt, yaw, target, offset, k1, k2,
                      noise_sigma=float(rng.uniform(0.5, 6.0)), blur_sigma_px=float(rng.uniform(0.0, 1.4)),
                      jpeg_quality=int(rng.choice([0, 60, 75, 85, 92, 97])))
    # a drawn lens whose distortion folds back inside the frame is no real lens (its corners would
    # map to points kilometres away): drop k2, then soften k1, refitting the focal length; the
    # other draws stay, so every camera that was fine is unchanged
    zoom = focal / fit
    while lens_folds(cam):
        k1, k2 = (k1 if k2 != 0.0 else k1 / 2), 0.0
        focal = zoom * fit_focal_px(width_px, height_px, area_mm, height, tilt, yaw, margin=1.05, k1=k1, k2=k2)
        cam = replace(cam, focal_px=focal, k1=k1, k2=k2)
    return cam
