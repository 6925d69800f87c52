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


# ---- lens intrinsics, RMS limit, resolution (issue 6) ----

from cardbot.calibration import (DEFAULT_MAX_RMS_MM, check_rms, resolve_calibration,  # noqa: E402
                                 virtual_tabletop_calibration_path)
from cardbot.config import Settings  # noqa: E402
from cardbot.intrinsics import Intrinsics  # noqa: E402


def _lens_world(seed=2):
    """A distorting camera (k1 = -0.1) as Intrinsics, and the samples it would give (raw px)."""
    camera = random_camera(seed, max_tilt_deg=25.0)
    from dataclasses import replace
    camera = replace(camera, k1=-0.1, k2=0.0)
    intr = Intrinsics(camera.intrinsics(), np.array([camera.k1, camera.k2, 0, 0, 0.0]), (1280, 720), 0.1, 12)
    return camera, intr


def test_intrinsics_remove_lens_distortion_from_the_fit():
    camera, intr = _lens_world()
    _, w2a = _world()
    grid = np.array([[x, y] for x in (-200, 0, 200) for y in (-100, 100.0)])
    raw_px = camera.table_to_image(grid)  # distorted, as the detector sees it
    samples = [Sample(tuple(p), (a[0], a[1], -45.0)) for p, a in zip(raw_px, w2a(grid))]
    probes = np.random.default_rng(4).uniform([-200, -100], [200, 100], (200, 2))
    with_lens = compute_calibration(samples, name="l", camera="0", frame_size_px=(1280, 720), table_z_mm=-45,
                                    intrinsics=intr)
    without = compute_calibration(samples, name="n", camera="0", frame_size_px=(1280, 720), table_z_mm=-45)
    err_lens = np.abs(with_lens.px_to_arm_mm(camera.table_to_image(probes)) - w2a(probes)).max()
    err_none = np.abs(without.px_to_arm_mm(camera.table_to_image(probes)) - w2a(probes)).max()
    assert err_lens < 0.05 < 1.0 < err_none
    # table -> px goes back through the lens model
    assert np.allclose(with_lens.table_to_px(with_lens.px_to_table(raw_px)), raw_px, atol=1e-6)


def test_intrinsics_of_another_frame_size_refused():
    _, intr = _lens_world()
    h, w2a = _world()
    with pytest.raises(CalibrationError, match="frame size"):
        compute_calibration(_samples(h, w2a, GRID), name="t", camera="0", frame_size_px=(640, 360),
                            table_z_mm=-60.0, intrinsics=intr)


def test_lens_round_trip_in_the_file(tmp_path):
    camera, intr = _lens_world()
    h, w2a = _world()
    cal = compute_calibration(_samples(h, w2a, GRID), name="lens", camera="0", frame_size_px=(1280, 720),
                              table_z_mm=-60.0, intrinsics=intr)
    again = load_calibration(save_calibration(cal, tmp_path))
    assert np.allclose(again.intrinsics.camera_matrix, intr.camera_matrix)
    assert np.allclose(again.intrinsics.dist_coeffs, intr.dist_coeffs)
    px = [[100.0, 80.0], [1200.0, 650.0]]
    assert np.allclose(again.px_to_table(px), cal.px_to_table(px))


def test_version_1_files_still_load(tmp_path):
    h, w2a = _world()
    data = compute_calibration(_samples(h, w2a, GRID), name="old", camera="0", frame_size_px=(1280, 720),
                               table_z_mm=-60.0).to_json()
    data["format"] = 1
    del data["intrinsics"], data["card_pitch_mm"]
    (tmp_path / "old.json").write_text(json.dumps(data))
    assert load_calibration(tmp_path / "old.json").intrinsics is None


def test_rms_limit_refuses_with_the_reason():
    h, w2a = _world(1)
    samples = _samples(h, w2a, GRID, noise_px=4.0, rng=np.random.default_rng(2))
    cal = compute_calibration(samples, name="t", camera="0", frame_size_px=(1280, 720), table_z_mm=-60.0)
    assert cal.rms_mm > 0.5
    assert check_rms(cal, cal.rms_mm + 0.01) is cal
    with pytest.raises(CalibrationError, match=r"not saved: the RMS residual .* exceeds the limit 0\.50 mm"):
        check_rms(cal, 0.5)
    assert DEFAULT_MAX_RMS_MM == 2.0


@pytest.mark.parametrize("points", [[[0, 0], [100, 0], [0, 100]], [[5, 5]] * 5])
def test_too_few_or_coincident_points_refused(points):
    h, w2a = _world()
    with pytest.raises(DegenerateGeometry):
        compute_calibration(_samples(h, w2a, np.array(points, float)), name="t", camera="sim",
                            frame_size_px=(1280, 720), table_z_mm=-60.0)


def test_resolve_calibration_order(tmp_path, isolated_home):
    h, w2a = _world()
    cal, note = resolve_calibration(Settings(), "0")
    assert cal is None and "no calibration" in note and "cardbot calibrate" in note
    made = compute_calibration(_samples(h, w2a, GRID), name="desk", camera="0", frame_size_px=(1280, 720),
                               table_z_mm=-60.0)
    save_calibration(made)  # into the data directory
    (isolated_home / "calibration" / "camera-0.intrinsics.json").write_text("{}")  # not a calibration
    cal, note = resolve_calibration(Settings(), "1")
    assert cal.name == "desk" and "newest" in note and "camera '0'" in note
    other = save_calibration(compute_calibration(_samples(h, w2a, GRID), name="other", camera="0",
                                                 frame_size_px=(1280, 720), table_z_mm=-60.0), tmp_path)
    cal, note = resolve_calibration(Settings(calibration=str(other)), "0")
    assert cal.name == "other" and "setting" in note
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    with pytest.raises(CalibrationError, match="corrupt"):
        resolve_calibration(Settings(calibration=str(broken)), "0")
    if virtual_tabletop_calibration_path().is_file():
        cal, note = resolve_calibration(Settings(), "sim:4")
        assert cal.name == "virtual-tabletop" and "virtual tabletop" in note


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("bad_index", range(6))
def test_the_bad_point_is_the_one_left_out(seed, bad_index):
    """A cup 12 mm off its card anywhere in the grid: a homography on 6 points can bend to absorb
    it with another point left out, so every such point is a suspect, the bad one among them."""
    h, w2a = _world(seed)
    samples = _samples(h, w2a, GRID, noise_px=0.2, rng=np.random.default_rng(seed))
    s = samples[bad_index]
    samples[bad_index] = Sample(s.center_px, (s.arm_mm[0], s.arm_mm[1] + 12.0, s.arm_mm[2]))
    cal = compute_calibration(samples, name="t", camera="sim", frame_size_px=(1280, 720), table_z_mm=-60.0)
    assert len(cal.excluded) == 1 and bad_index in cal.suspects and cal.excluded[0] in cal.suspects
    assert max(cal.residuals_mm) > 4 and cal.rms_mm < 1.0
    # measured again correctly, the suspects give a clean fit
    good = _samples(h, w2a, GRID, noise_px=0.2, rng=np.random.default_rng(seed + 10))
    redone = [good[i] if i in cal.suspects else samples[i] for i in range(len(samples))]
    again = compute_calibration(redone, name="t", camera="sim", frame_size_px=(1280, 720), table_z_mm=-60.0)
    assert again.excluded == () and again.rms_mm < 0.5
