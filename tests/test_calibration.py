import json

import numpy as np
import pytest

from cardbot.calibration import (CalibrationError, Sample, compute_calibration, load_calibration,
                                 newest_calibration, save_calibration)
from cardbot.geometry import DegenerateGeometry, apply_homography
from cardbot.sim.camera_model import random_camera


def _world(seed=0, base_angle_deg=90.0):
    """A tilted simulated camera over the table and an arm whose base sits below the task area."""
    camera = random_camera(seed, max_tilt_deg=25.0)
    t = np.radians(base_angle_deg)
    rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    base_mm = np.array([0.0, -260.0])

    def world_to_arm(p_world):  # world table mm -> arm mm
        return (np.asarray(p_world) - base_mm) @ rot  # rot.T applied: arm x points along world +y

    h_world_img = camera.homography_table_to_image()
    return h_world_img, world_to_arm


def _samples(h_world_img, world_to_arm, points_world, noise_px=0.0, rng=None):
    px = apply_homography(h_world_img, points_world)
    if noise_px:
        px = px + rng.normal(0, noise_px, px.shape)
    arm = world_to_arm(points_world)
    return [Sample(tuple(p), (a[0], a[1], -60.0)) for p, a in zip(px, arm)]


GRID = np.array([[-120, -40], [0, -40], [120, -40], [-120, 80], [0, 80], [120, 80.0]])


def test_recovers_known_transforms():
    h, w2a = _world()
    cal = compute_calibration(_samples(h, w2a, GRID), name="t", camera="sim", frame_size_px=(1280, 720),
                              table_z_mm=-60.0)
    probes_world = np.random.default_rng(1).uniform([-130, -50], [130, 90], size=(50, 2))
    probes_px = apply_homography(h, probes_world)
    predicted_arm = cal.table_to_arm_mm(cal.px_to_table(probes_px))
    assert np.allclose(predicted_arm, w2a(probes_world), atol=1e-6)
    assert cal.rms_mm < 1e-6 and cal.excluded == ()
    # the table frame follows the image: rightward in the image is +x, upward is +y
    c = cal.px_to_table([[640, 360], [740, 360], [640, 260]])
    assert c[1, 0] > c[0, 0] and abs(c[1, 1] - c[0, 1]) < 0.2 * (c[1, 0] - c[0, 0]) + 1e-9
    assert c[2, 1] > c[0, 1]


def test_one_bad_point_is_left_out_and_reported():
    h, w2a = _world(3)
    samples = _samples(h, w2a, GRID, noise_px=0.2, rng=np.random.default_rng(0))
    bad = samples[4]
    samples[4] = Sample((bad.center_px[0] + 40.0, bad.center_px[1]), bad.arm_mm)
    cal = compute_calibration(samples, name="t", camera="sim", frame_size_px=(1280, 720), table_z_mm=-60.0)
    assert cal.excluded == (4,)
    assert cal.residuals_mm[4] > 10 and cal.rms_mm < 1.0


def test_collinear_points_refused():
    h, w2a = _world()
    line = np.array([[x, 0.0] for x in (-100, -50, 0, 50, 100)])
    with pytest.raises(DegenerateGeometry, match="collinear"):
        compute_calibration(_samples(h, w2a, line), name="t", camera="sim", frame_size_px=(1280, 720),
                            table_z_mm=-60.0)


def test_file_round_trip_and_newest(tmp_path):
    h, w2a = _world()
    cal = compute_calibration(_samples(h, w2a, GRID), name="desk", camera="0", frame_size_px=(1280, 720),
                              table_z_mm=-61.5)
    path = save_calibration(cal, tmp_path)
    again = load_calibration(path)
    assert again.name == "desk" and again.table_z_mm == -61.5 and again.path == path
    assert np.allclose(again.image_to_table, cal.image_to_table)
    assert np.allclose(again.table_to_arm.rotation, cal.table_to_arm.rotation)
    assert again.task_area_mm == cal.task_area_mm
    assert newest_calibration(tmp_path) == path
    assert newest_calibration(tmp_path / "none") is None


@pytest.mark.parametrize("content, fragment", [
    ("{not json", "corrupt"),
    ('{"format": 1, "name": "x"}', "corrupt"),
    ('{"format": 99}', "format 99"),
])
def test_corrupt_or_missing_file(tmp_path, content, fragment):
    path = tmp_path / "c.json"
    path.write_text(content)
    with pytest.raises(CalibrationError, match=fragment):
        load_calibration(path)
    with pytest.raises(CalibrationError, match="does not exist"):
        load_calibration(tmp_path / "missing.json")


def test_not_a_rotation_refused(tmp_path):
    h, w2a = _world()
    cal = compute_calibration(_samples(h, w2a, GRID), name="x", camera="0", frame_size_px=(1280, 720),
                              table_z_mm=-60.0)
    data = cal.to_json()
    data["table_to_arm"]["rotation"] = [[2, 0], [0, 2]]
    path = tmp_path / "x.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="not a rotation"):
        load_calibration(path)


@pytest.mark.parametrize("seed", range(5))
def test_noise_alone_excludes_nothing(seed):
    h, w2a = _world(seed)
    samples = _samples(h, w2a, GRID, noise_px=0.3, rng=np.random.default_rng(seed))
    cal = compute_calibration(samples, name="t", camera="sim", frame_size_px=(1280, 720), table_z_mm=-60.0)
    assert cal.excluded == () and cal.rms_mm < 1.0
