"""The detector benchmark's quick mode runs end to end and prints its numbers (no speed assertion)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cardbot.vision.identify import DEFAULT_WEIGHTS

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="shipped identifier weights missing")
def test_bench_detect_quick_prints_its_metrics(tmp_path):
    out = tmp_path / "detect.md"
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_detect.py"), "--quick", "--out", str(out)],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    values = dict(line.split(": ", 1) for line in res.stdout.splitlines() if ": " in line)
    for key in ("recall", "precision", "identity_accuracy", "median_centre_error_px", "median_time_ms"):
        assert key in values
    assert values["scenes"] == "10"
    # loose floors: the quick run is 10 scenes, the full numbers are in benchmarks/results/detect.md
    assert float(values["recall"]) > 0.7 and float(values["precision"]) > 0.7
    assert float(values["identity_accuracy"]) > 0.8
    assert float(values["median_centre_error_px"]) < 1.0
    assert "card recall" in out.read_text()
