"""The benchmark suite's quick mode: every benchmark runs and RESULTS.md names command, commit and machine."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WATCHDOG_S = 600


def test_quick_suite_runs_every_benchmark_and_writes_results(tmp_path):
    proc = subprocess.run([sys.executable, "benchmarks/suite.py", "--quick", "--results-dir", str(tmp_path),
                           "--timeout", "300"], cwd=ROOT, capture_output=True, text=True, timeout=580)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    text = (tmp_path / "RESULTS.md").read_text()
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from suite import ENTRIES

    for e in ENTRIES:
        assert f"## {e.title}" in text
        assert (tmp_path / e.out).is_file(), e.name
    assert text.count("- command: `python ") == len(ENTRIES) and "commit " in text and "CPUs" in text
    assert "Failed" not in text and "Not run yet" not in text


def test_unknown_entry_is_refused(tmp_path):
    proc = subprocess.run([sys.executable, "benchmarks/suite.py", "--only", "nope", "--results-dir", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "unknown entries: nope" in proc.stderr
