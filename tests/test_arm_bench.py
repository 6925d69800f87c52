"""The arm benchmark runs (--quick) and writes its table; no timing is asserted here."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_arm_quick_writes_results(tmp_path):
    out = tmp_path / "arm.md"
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_arm.py"), "--quick", "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    text = out.read_text()
    for row in ("stock pydobot: GetPose round trip", "cardbot: GetPose round trip", "cardbot: 50-80 mm move"):
        assert row in text
