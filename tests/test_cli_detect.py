"""`cardbot detect` through the real CLI: JSON schema, overlay, every camera kind, error lines."""

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from cardbot.calibration import load_calibration, virtual_tabletop_calibration_path
from cardbot.camera import open_source
from cardbot.cli.app import app
from cardbot.vision.detector import detect

runner = CliRunner()
KEYS = {"card", "center_px", "corners_px", "angle_deg", "confidence", "flags"}


def _check_schema(items, calibrated):
    assert isinstance(items, list)
    for d in items:
        assert KEYS <= set(d) and (("center_mm" in d) == calibrated)
        assert d["card"] == "unknown" or d["card"][-1] in "cdhs"
        assert len(d["center_px"]) == 2 and np.asarray(d["corners_px"]).shape == (4, 2)
        assert -90 < d["angle_deg"] <= 90 and 0 <= d["confidence"] <= 1
        assert isinstance(d["flags"], list)


@pytest.fixture(scope="module")
def sim_frame():
    with open_source("sim:11") as src:
        return src.read()


def test_json_on_the_virtual_tabletop_matches_the_truth(sim_frame):
    r = runner.invoke(app, ["detect", "--camera", "sim:11", "--json", "--whole-view"])  # sim_frame's crowded deal
    assert r.exit_code == 0, r.output
    items = json.loads(r.stdout)
    _check_schema(items, calibrated=True)
    truth = {c.code: c for c in sim_frame.truth.cards if not c.cut}
    assert sorted(d["card"] for d in items) == sorted(truth)
    cal = load_calibration(virtual_tabletop_calibration_path())  # what `detect` uses for sim cameras
    for d in items:
        t = truth[d["card"]]
        assert np.hypot(*(np.subtract(d["center_px"], t.center_px))) < 2.0
        assert np.hypot(*(np.subtract(d["center_mm"], cal.px_to_table([t.center_px])[0]))) < 1.5
    assert "shipped for the virtual tabletop" in r.stderr


def test_the_virtual_tabletop_shows_the_table_say_acts_on():
    """Without --whole-view, detect lists the arm-reachable deal that `say --camera sim:N` uses
    (test_say_cli checks that both list the same cards)."""
    from cardbot.sim.tabletop import reachable_deal

    r = runner.invoke(app, ["detect", "--camera", "sim:11", "--json"])
    assert r.exit_code == 0, r.output
    cal = load_calibration(virtual_tabletop_calibration_path())
    with open_source("sim:11") as src:
        src.scene = reachable_deal(11, cal, src.camera)
        truth = src.read().truth
    items = json.loads(r.stdout)
    assert sorted(d["card"] for d in items) == sorted(c.code for c in truth.cards)
    whole = runner.invoke(app, ["detect", "--camera", "sim:11", "--json", "--whole-view"])
    assert len(json.loads(whole.stdout)) > len(items)  # the crowded deal is another table
    assert "the cards `say` sees" in r.stderr and "--whole-view" in whole.stderr


def test_whole_view_on_a_real_camera_says_it_is_ignored(tmp_path, sim_frame):
    photo = tmp_path / "table.png"
    cv2.imwrite(str(photo), sim_frame.image_bgr)
    r = runner.invoke(app, ["detect", "--camera", str(photo), "--json", "--whole-view"])
    assert r.exit_code == 0 and "--whole-view is for the virtual tabletop" in r.stderr and str(photo) in r.stderr


def test_table_and_overlay_from_an_image_file(tmp_path, sim_frame):
    photo = tmp_path / "table.png"
    cv2.imwrite(str(photo), sim_frame.image_bgr)
    out = tmp_path / "overlay.png"
    r = runner.invoke(app, ["detect", "--camera", str(photo), "--overlay", str(out)])
    assert r.exit_code == 0, r.output
    # an uncalibrated photo: the CLI reports what the detector finds (its accuracy is benchmarked)
    found = detect(sim_frame.image_bgr)
    assert len(found) >= 10 and f"{len(found)} cards seen" in r.stdout
    drawn = cv2.imread(str(out))
    assert drawn.shape == sim_frame.image_bgr.shape
    assert np.abs(drawn.astype(int) - sim_frame.image_bgr).sum() > 0  # outlines were drawn
    assert "no calibration" in r.stderr


def test_watch_runs_through_a_folder(tmp_path, sim_frame):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), sim_frame.image_bgr)
    r = runner.invoke(app, ["detect", "--camera", str(tmp_path), "--watch", "--json"])
    assert r.exit_code == 0, r.output
    lines = [line for line in r.stdout.splitlines() if line.startswith("[")]
    assert len(lines) == 3
    for line in lines:
        _check_schema(json.loads(line), calibrated=False)
    assert "all 3 images have been read" in r.stderr


def test_video_source(tmp_path, sim_frame):
    path = tmp_path / "clip.avi"
    small = cv2.resize(sim_frame.image_bgr, (640, 360))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5, (640, 360))
    for _ in range(2):
        writer.write(small)
    writer.release()
    r = runner.invoke(app, ["detect", "--camera", str(path), "--json"])
    assert r.exit_code == 0, r.output
    _check_schema(json.loads(r.stdout), calibrated=False)


@pytest.mark.parametrize("spec, fragment", [
    ("/nonexistent/photo.jpg", "no such file or folder"),
    ("42", "no camera device 42"),
    ("sim:x", "the seed must be an integer"),
])
def test_bad_camera_is_one_red_line(spec, fragment):
    env = {k: v for k, v in os.environ.items() if k != "CARDBOT_DEBUG"}
    p = subprocess.run([sys.executable, "-m", "cardbot", "detect", "--camera", spec],
                       capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 3
    lines = [line for line in p.stderr.splitlines() if line.strip() and "WARN" not in line]
    assert len(lines) == 1 and fragment in lines[0] and spec in lines[0], p.stderr
    assert p.stdout == ""


def test_bad_overlay_path(tmp_path):
    r = runner.invoke(app, ["detect", "--camera", "sim:2", "--overlay", str(tmp_path / "nope" / "o.png")])
    assert r.exit_code == 2 and "does not exist" in r.stderr


def test_thorough_search_is_on_for_one_frame_and_off_when_watching(tmp_path, sim_frame, monkeypatch):
    """(auto without the finder network: with it, the thorough search is off; test_config.py)"""
    import cardbot.vision.detector as detector

    monkeypatch.setattr("cardbot.vision.finder.default_finder_path", lambda: tmp_path / "no-finder.pt")

    real, asked = detector.detect, []

    def recording(*args, **kwargs):
        asked.append(kwargs.get("thorough"))
        return real(*args, **kwargs)

    monkeypatch.setattr(detector, "detect", recording)
    assert runner.invoke(app, ["detect", "--camera", "sim:11", "--json"]).exit_code == 0
    assert runner.invoke(app, ["detect", "--camera", "sim:11", "--json", "--no-thorough"]).exit_code == 0
    cv2.imwrite(str(tmp_path / "a.png"), sim_frame.image_bgr)
    assert runner.invoke(app, ["detect", "--camera", str(tmp_path), "--watch", "--json"]).exit_code == 0
    assert asked == [True, False, False]
