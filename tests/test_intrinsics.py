import json

import numpy as np
import pytest

from cardbot.intrinsics import (Intrinsics, IntrinsicsError, calibrate_intrinsics, find_chessboard, load_intrinsics,
                                newest_intrinsics, save_intrinsics)
from cardbot.sim.camera_model import CameraModel
from cardbot.sim.chessboard import chessboard_views

# a small wide-angle webcam, so that rendering the views stays quick
CAM = CameraModel(640, 360, 520.0, 600.0, k1=-0.12, k2=0.02, principal_offset_px=(4.0, -3.0),
                  noise_sigma=1.5, blur_sigma_px=0.5)


@pytest.fixture(scope="module")
def fitted():
    views = chessboard_views(CAM, 10, seed=3, pattern=(7, 5), square_mm=20.0)
    return calibrate_intrinsics(views, (7, 5), 20.0, camera="sim"), views


def test_chessboard_fit_recovers_the_lens(fitted):
    intr, _ = fitted
    k = intr.camera_matrix
    assert abs(k[0, 0] - CAM.focal_px) < 0.01 * CAM.focal_px and abs(k[1, 1] - CAM.focal_px) < 0.01 * CAM.focal_px
    assert np.allclose(k[:2, 2], CAM.principal_px, atol=6.0)
    assert abs(intr.dist_coeffs[0] - CAM.k1) < 0.02 and intr.rms_px < 0.3 and intr.views >= 8


def test_undistortion_matches_the_camera_model(fitted):
    """Undistorted with the fitted model, straight lines on the table are straight again: the
    points agree with the camera's own undistortion up to the homography a plane absorbs."""
    intr, _ = fitted
    from cardbot.geometry import apply_homography, fit_homography

    raw = np.random.default_rng(0).uniform([10, 10], [630, 350], (300, 2))
    truth = CAM.undistort_px(raw)
    est = intr.undistort_px(raw)
    h = fit_homography(est, truth)
    assert np.abs(apply_homography(h, est) - truth).max() < 0.8
    uncorrected = np.abs(apply_homography(fit_homography(raw, truth), raw) - truth).max()
    assert uncorrected > 4.0  # the lens bends the image by several px at the edges
    assert np.allclose(intr.distort_px(est), raw, atol=1e-6)
    assert intr.undistort_image(np.zeros((360, 640, 3), np.uint8)).shape == (360, 640, 3)


def test_too_few_views_refused(fitted):
    _, views = fitted
    blank = [np.full_like(views[0], 128)] * 7
    assert find_chessboard(blank[0], (7, 5)) is None
    with pytest.raises(IntrinsicsError, match="found in 2 view"):
        calibrate_intrinsics(views[:2] + blank, (7, 5), 20.0)


def test_file_round_trip_and_errors(fitted, tmp_path):
    intr, _ = fitted
    path = save_intrinsics(intr, tmp_path / "cam.intrinsics.json")
    again = load_intrinsics(path)
    assert np.allclose(again.camera_matrix, intr.camera_matrix) and again.frame_size_px == (640, 360)
    assert newest_intrinsics(tmp_path, "sim", (640, 360)) == path
    assert newest_intrinsics(tmp_path, "sim", (1280, 720)) is None
    with pytest.raises(IntrinsicsError, match="does not exist"):
        load_intrinsics(tmp_path / "none.intrinsics.json")
    bad = tmp_path / "bad.intrinsics.json"
    bad.write_text(json.dumps(dict(intr.to_json(), camera_matrix=[[1, 0], [0, 1]])))
    with pytest.raises(IntrinsicsError, match="corrupt"):
        load_intrinsics(bad)
    with pytest.raises(IntrinsicsError, match="1280x720"):
        Intrinsics(intr.camera_matrix, intr.dist_coeffs, (1280, 720), 0.1, 10).undistort_image(
            np.zeros((360, 640, 3), np.uint8))
