"""Frame sources: a camera device, an image, a video file or stream, a folder, the virtual tabletop.

`open_source("0" | "photo.jpg" | "clip.mp4" | "rtsp://..." | "frames/" | "sim" | "sim:7")`
returns a FrameSource whose `read()` gives the newest Frame. Every failure is a
CameraUnavailable naming the source and what to do.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import CameraUnavailable

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}
VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mjpeg", ".mjpg"}
URL_SCHEMES = ("rtsp://", "rtsps://", "http://", "https://", "udp://", "tcp://")


class EndOfStream(CameraUnavailable):
    """A finite source (video file, folder) has no more frames."""


@dataclass(frozen=True)
class Frame:
    image_bgr: np.ndarray  # (H, W, 3) uint8
    when: float  # time.time() at capture
    source: str  # the spec it came from
    index: int  # 0-based count of frames read from this source
    truth: Any = None  # the virtual tabletop's Rendering (ground truth), None for real cameras

    @property
    def size_px(self) -> tuple[int, int]:
        return int(self.image_bgr.shape[1]), int(self.image_bgr.shape[0])


class FrameSource:
    """Base: a context manager with read(); subclasses open lazily-imported OpenCV objects."""

    spec: str

    def read(self, timeout_s: float = 5.0) -> Frame:
        raise CameraUnavailable(f"camera source {self.spec!r} cannot be read")

    def close(self) -> None:
        pass

    def __enter__(self) -> "FrameSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _imread(path: Path, spec: str) -> np.ndarray:
    import cv2

    data = np.fromfile(str(path), dtype=np.uint8) if path.is_file() else None
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data is not None and data.size else None
    if image is None:
        raise CameraUnavailable(f"camera source {spec!r}: {path} is not a readable image; check the file")
    return image


class ImageSource(FrameSource):
    """One still image; every read returns it again."""

    def __init__(self, spec: str, path: Path):
        self.spec, self._image, self._count = spec, _imread(path, spec), 0

    def read(self, timeout_s: float = 5.0) -> Frame:
        frame = Frame(self._image, time.time(), self.spec, self._count)
        self._count += 1
        return frame


class FolderSource(FrameSource):
    """The images in a folder, in name order, one per read."""

    def __init__(self, spec: str, folder: Path):
        self.spec = spec
        self._paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._paths:
            raise CameraUnavailable(
                f"camera source {spec!r}: the folder has no images ({', '.join(sorted(IMAGE_SUFFIXES))})"
            )
        self._next = 0

    def read(self, timeout_s: float = 5.0) -> Frame:
        if self._next >= len(self._paths):
            raise EndOfStream(f"camera source {self.spec!r}: all {len(self._paths)} images have been read")
        index = self._next
        self._next += 1
        return Frame(_imread(self._paths[index], self.spec), time.time(), self.spec, index)


class VideoFileSource(FrameSource):
    """A video file, frame after frame."""

    def __init__(self, spec: str, path: Path):
        import cv2

        self.spec = spec
        self._cap = cv2.VideoCapture(str(path))
        if not self._cap.isOpened():
            raise CameraUnavailable(f"camera source {spec!r}: cannot decode the video; check the file and its codec")
        self._count = 0

    def read(self, timeout_s: float = 5.0) -> Frame:
        ok, image = self._cap.read()
        if not ok or image is None:
            if self._count == 0:
                raise CameraUnavailable(f"camera source {self.spec!r}: the video has no readable frames")
            raise EndOfStream(f"camera source {self.spec!r}: the video ended after {self._count} frames")
        frame = Frame(image, time.time(), self.spec, self._count)
        self._count += 1
        return frame

    def close(self) -> None:
        self._cap.release()


class LiveSource(FrameSource):
    """A camera device or a network stream. A thread keeps grabbing so read() gets the newest frame,
    not one that sat in the driver's buffer while we were busy."""

    def __init__(self, spec: str, target: int | str, width_px: int = 0, height_px: int = 0, open_timeout_s: float = 10.0):
        import cv2

        self.spec = spec
        self._cap = cv2.VideoCapture(target)
        if not self._cap.isOpened():
            what = f"no camera device {target}" if isinstance(target, int) else "cannot open the stream"
            hint = "check the cable and `ls /dev/video*`, or pick another index" if isinstance(target, int) \
                else "check the URL and that the stream is up"
            raise CameraUnavailable(f"camera source {spec!r}: {what}; {hint}")
        if width_px and height_px:
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width_px)
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height_px)
        self._cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self._lock = threading.Condition()
        self._latest: np.ndarray | None = None
        self._seq = 0  # frames grabbed so far
        self._delivered = 0  # seq of the last frame read() returned
        self._count = 0
        self._failed = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab_loop, name=f"camera {spec}", daemon=True)
        self._thread.start()
        with self._lock:
            if not self._lock.wait_for(lambda: self._seq > 0 or self._failed, timeout=open_timeout_s):
                self.close()
                raise CameraUnavailable(f"camera source {spec!r}: no frame within {open_timeout_s:.0f} s")
        if self._seq == 0:
            self.close()
            raise CameraUnavailable(f"camera source {spec!r}: opened but gives no frames")

    def _grab_loop(self) -> None:
        while not self._stop.is_set():
            ok, image = self._cap.read()
            with self._lock:
                if not ok or image is None:
                    self._failed = True
                    self._lock.notify_all()
                    return
                self._latest = image
                self._seq += 1
                self._lock.notify_all()

    def read(self, timeout_s: float = 5.0) -> Frame:
        # Wait for a frame grabbed after the previous read, so two reads never return the same old frame.
        with self._lock:
            fresh = self._lock.wait_for(lambda: self._seq > self._delivered or self._failed, timeout=timeout_s)
            if self._failed and self._seq <= self._delivered:
                raise CameraUnavailable(f"camera source {self.spec!r} stopped giving frames (unplugged or stream ended)")
            if not fresh:
                raise CameraUnavailable(f"camera source {self.spec!r}: no new frame within {timeout_s:.1f} s")
            self._delivered = self._seq
            image = self._latest
        frame = Frame(image, time.time(), self.spec, self._count)
        self._count += 1
        return frame

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self._cap.release()


class VirtualTableSource(FrameSource):
    """The virtual tabletop: a seeded deal (or the scene given) seen by the standard simulated camera
    (or the one given). The scene can be changed, a simulated arm moves cards, and each read
    renders it with fresh sensor noise, so two frames of an unchanged table differ only as two
    real camera frames do."""

    def __init__(self, spec: str, seed: int, width_px: int = 1280, height_px: int = 720, *,
                 scene=None, camera=None):
        from .sim.tabletop import default_camera, random_scene

        self.spec, self.seed = spec, seed
        self.camera = camera if camera is not None else default_camera(width_px, height_px)
        self.scene = scene if scene is not None else random_scene(seed, layout="scatter")
        self._count = 0

    def read(self, timeout_s: float = 5.0) -> Frame:
        from .sim.tabletop import render

        rendering = render(self.scene, self.camera, seed=self.seed * 1000 + self._count)
        frame = Frame(rendering.image_bgr, time.time(), self.spec, self._count, truth=rendering)
        self._count += 1
        return frame


DEFAULT_SIM_SEED = 1


def parse_sim_seed(spec: str) -> int | None:
    """The seed of a `sim` / `sim:SEED` spec, or None if it is not a virtual-tabletop spec."""
    if spec == "sim":
        return DEFAULT_SIM_SEED
    if spec.startswith("sim:"):
        text = spec[4:]
        if not text.lstrip("-").isdigit():
            raise CameraUnavailable(f"camera source {spec!r}: the seed must be an integer, e.g. sim:7")
        return int(text)
    return None


def open_source(spec: str | int, width_px: int = 1280, height_px: int = 720) -> FrameSource:
    """Open a frame source from its spec; see the module docstring."""
    spec = str(spec).strip()
    if not spec:
        raise CameraUnavailable("no camera source given; use a device index (0), a file, a folder, a URL or sim")
    seed = parse_sim_seed(spec)
    if seed is not None:
        return VirtualTableSource(spec, seed, width_px, height_px)
    if spec.isdigit():
        return LiveSource(spec, int(spec), width_px, height_px)
    if spec.lower().startswith(URL_SCHEMES):
        return LiveSource(spec, spec)
    path = Path(spec).expanduser()
    if path.is_dir():
        return FolderSource(spec, path)
    if not path.exists():
        raise CameraUnavailable(
            f"camera source {spec!r}: no such file or folder; give a device index (0), an image, a video, a folder, a URL or sim"
        )
    suffix = path.suffix.lower()
    if suffix in IMAGE_SUFFIXES:
        return ImageSource(spec, path)
    if suffix in VIDEO_SUFFIXES:
        return VideoFileSource(spec, path)
    raise CameraUnavailable(
        f"camera source {spec!r}: unknown file type {suffix or '(none)'}; "
        f"images: {' '.join(sorted(IMAGE_SUFFIXES))}; videos: {' '.join(sorted(VIDEO_SUFFIXES))}"
    )
