import functools
import http.server
import threading
import time

import cv2
import numpy as np
import pytest

from cardbot.camera import (EndOfStream, FolderSource, ImageSource, LiveSource, VideoFileSource,
                            open_source)
from cardbot.errors import CameraUnavailable


def _frame(value: int, size=(64, 48)) -> np.ndarray:
    img = np.full((size[1], size[0], 3), value, np.uint8)
    cv2.putText(img, str(value), (2, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255 - value,) * 3, 2)
    return img


def _write_video(path, n=20) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    assert writer.isOpened()
    for i in range(n):
        writer.write(_frame(10 * i))
    writer.release()


def test_image_source_reads_repeatedly(tmp_path):
    path = tmp_path / "a.png"
    cv2.imwrite(str(path), _frame(100))
    with open_source(str(path)) as src:
        assert isinstance(src, ImageSource)
        a, b = src.read(), src.read()
    assert a.image_bgr.shape == (48, 64, 3) and (a.index, b.index) == (0, 1)
    assert np.array_equal(a.image_bgr, b.image_bgr)


def test_folder_source_in_name_order_then_ends(tmp_path):
    for name, value in [("b.png", 20), ("a.png", 10), ("c.jpg", 30)]:
        cv2.imwrite(str(tmp_path / name), _frame(value))
    (tmp_path / "notes.txt").write_text("not an image")
    with open_source(str(tmp_path)) as src:
        assert isinstance(src, FolderSource)
        values = [int(np.median(src.read().image_bgr[40:, 50:])) for _ in range(3)]
        with pytest.raises(EndOfStream):
            src.read()
    assert values[0] < values[1] < values[2]


def test_video_file_frame_by_frame(tmp_path):
    path = tmp_path / "clip.avi"
    _write_video(path, n=5)
    with open_source(str(path)) as src:
        assert isinstance(src, VideoFileSource)
        levels = [float(src.read().image_bgr[40:, 50:].mean()) for _ in range(5)]
        with pytest.raises(EndOfStream, match="ended after 5 frames"):
            src.read()
    assert levels == sorted(levels) and levels[-1] - levels[0] > 30


def test_stream_url_gives_newest_frame(tmp_path):
    _write_video(tmp_path / "clip.avi", n=20)
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    handler.log_message = lambda *a: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/clip.avi"
        src = open_source(url)
        assert isinstance(src, LiveSource)
        deadline = time.monotonic() + 10
        while not src._failed and time.monotonic() < deadline:  # let the grabber run to the stream's end
            time.sleep(0.05)
        frame = src.read()
        # the last frame (value 190), not the first buffered one (value 0)
        assert frame.image_bgr[40:, 50:].mean() > 150
        with pytest.raises(CameraUnavailable, match="stopped giving frames"):
            src.read(timeout_s=1)
        src.close()
    finally:
        server.shutdown()


@pytest.mark.parametrize("make, spec, fragment", [
    (None, "{tmp}/missing.png", "no such file or folder"),
    ("empty_dir", "{tmp}/empty", "has no images"),
    ("garbage_png", "{tmp}/bad.png", "not a readable image"),
    ("txt", "{tmp}/notes.txt", "unknown file type .txt"),
    ("garbage_video", "{tmp}/bad.mp4", "cannot decode the video"),
    (None, "97", "no camera device 97"),
    (None, "sim:seven", "the seed must be an integer"),
    (None, "  ", "no camera source given"),
    (None, "rtsp://127.0.0.1:9/none", "cannot open the stream"),
])
def test_bad_sources_name_the_source(tmp_path, make, spec, fragment):
    if make == "empty_dir":
        (tmp_path / "empty").mkdir()
    elif make == "garbage_png":
        (tmp_path / "bad.png").write_bytes(b"not a png")
    elif make == "txt":
        (tmp_path / "notes.txt").write_text("x")
    elif make == "garbage_video":
        (tmp_path / "bad.mp4").write_bytes(b"\x00" * 100)
    spec = spec.format(tmp=tmp_path)
    with pytest.raises(CameraUnavailable, match=fragment) as info:
        open_source(spec)
    assert spec.strip() in str(info.value) or not spec.strip()
