"""Every benchmark, one command each, and benchmarks/RESULTS.md built from what they wrote.

    python benchmarks/suite.py                 # run all (tens of minutes), then write RESULTS.md
    python benchmarks/suite.py --only detect,model
    python benchmarks/suite.py --collect       # only rebuild RESULTS.md from results/
    python benchmarks/suite.py --quick --results-dir /tmp/r   # every benchmark's quick mode (the tests)

Each entry runs as a subprocess with its own results file; results/suite.json keeps, per entry,
when it last ran, at which commit, on which machine, with which command and how long it took, so
RESULTS.md says that for every number even when entries were run at different times.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
SHARED_BLOCKS = ROOT.parent / "shared" / "data" / "blocks"


@dataclass(frozen=True)
class Entry:
    name: str
    title: str
    full: tuple[str, ...]  # argv after the interpreter, {out} = the results file
    quick: tuple[str, ...]
    out: str  # results file name (in the results folder)


ENTRIES = (
    Entry("detect", "Detection accuracy and time (500 virtual scenes, 720p)",
          ("benchmarks/bench_detect.py", "--pile", "100", "--thorough", "--out", "{out}"),
          ("benchmarks/bench_detect.py", "--quick", "--out", "{out}"),
          "detect.md"),
    Entry("detect_speed", "Detection time per frame, 720p and 1080p",
          ("benchmarks/bench_detect_speed.py", "--out", "{out}"),
          ("benchmarks/bench_detect_speed.py", "--frames", "2", "--passes", "1", "--out", "{out}"), "detect_speed.md"),
    Entry("real_photos", "Detection on real photos",
          ("benchmarks/real_photos.py", "--out", "{out}"), ("benchmarks/real_photos.py", "--out", "{out}"),
          "real_photos.md"),
    Entry("model", "Lang-UNet inference (batch 1 and 64)",
          ("benchmarks/bench_model.py", "--out", "{out}"), ("benchmarks/bench_model.py", "--quick", "--out", "{out}"),
          "model.md"),
    Entry("train", "Training throughput",
          ("benchmarks/bench_train.py", "--out", "{out}"), ("benchmarks/bench_train.py", "--quick", "--threads", "1", "--out", "{out}"),
          "train.md"),
    Entry("accuracy", "Model accuracy (the model issues' tables)",
          ("benchmarks/bench_accuracy.py", "--out", "{out}"), ("benchmarks/bench_accuracy.py", "--quick", "--out", "{out}"),
          "accuracy.md"),
    Entry("bias_probe", "Bias probe (paper Section V-E)",
          ("benchmarks/bias_probe.py", "--out", "{out}"), ("benchmarks/bias_probe.py", "--draws", "1", "--out", "{out}"),
          "bias_probe.md"),
    Entry("say", "`cardbot say` latency (warm, cold)",
          ("benchmarks/bench_say.py", "--out", "{out}"), ("benchmarks/bench_say.py", "--quick", "--out", "{out}"),
          "say.md"),
    Entry("closed_loop", "Closed loop in simulation",
          ("-m", "cardbot", "bench", "closed-loop", "--trials", "500", "--report", "{out}"),
          ("-m", "cardbot", "bench", "closed-loop", "--trials", "3", "--report", "{out}"), "closed_loop.md"),
    Entry("arm", "Arm round trip (pydobot over the pty)",
          ("benchmarks/bench_arm.py", "--out", "{out}"), ("benchmarks/bench_arm.py", "--quick", "--out", "{out}"),
          "arm.md"),
    Entry("calibration", "Calibration walkthrough in simulation",
          ("benchmarks/bench_calibration.py", "--seeds", "12", "--tilt", "30", "--out", "{out}"),
          ("benchmarks/bench_calibration.py", "--seeds", "1", "--out", "{out}"), "calibration.md"),
)


def _commit() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True,
                               text=True, timeout=10).stdout.strip()
        return (sha or "unknown") + ("+changes" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _cpu_model() -> str:
    """The CPU's name (timings from two hosts of one size can differ twofold: say which ran)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
    except OSError:
        names = []
    return names[0] if names else (platform.processor() or "CPU model unknown")


def _machine() -> str:
    import torch

    return (f"{platform.machine()} {_cpu_model()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
            f"torch {torch.__version__}, load average {os.getloadavg()[0]:.1f} at the start")


def run_entry(e: Entry, results: Path, quick: bool, timeout_s: float) -> dict:
    out = results / e.out
    shown_out = os.path.relpath(out, ROOT) if out.resolve().is_relative_to(ROOT) else str(out)  # as a user types it
    argv = [a.replace("{out}", shown_out) for a in (e.quick if quick else e.full)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    proc = subprocess.run([PY, *argv], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout_s)
    took = time.perf_counter() - t0
    return {"title": e.title, "command": "python " + " ".join(argv), "seconds": round(took, 1),
            "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"), "commit": _commit(),
            "machine": _machine(), "returncode": proc.returncode, "quick": quick,
            "error": "" if proc.returncode == 0 else (proc.stderr or proc.stdout)[-600:], "file": e.out}


def write_results(results: Path, index: dict, path: Path) -> None:
    lines = ["# cardbot benchmark results", "",
             "Built by `python benchmarks/suite.py` from the files in "
             f"`{os.path.relpath(results, ROOT)}/`. Each section says when, at which commit, on which machine "
             "and with which command its numbers were made.", ""]
    for e in ENTRIES:
        meta = index.get(e.name)
        lines += [f"## {e.title}", ""]
        if meta is None:
            lines += ["Not run yet.", ""]
            continue
        lines += [f"- command: `{meta['command']}`{' (quick mode)' if meta.get('quick') else ''}",
                  f"- run: {meta['date']}, commit {meta['commit']}, {meta['seconds']} s",
                  f"- machine: {meta['machine']}", ""]
        if meta["returncode"] != 0:
            lines += [f"**Failed** (exit {meta['returncode']}):", "", "```", meta["error"].strip(), "```", ""]
            continue
        body = (results / e.out).read_text(encoding="utf-8") if (results / e.out).is_file() else "(no results file)"
        # the entry's own report, headings pushed one level down
        lines += [("#" + ln if ln.startswith("#") else ln) for ln in body.strip().splitlines()] + [""]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="", help="comma-separated entry names: " + ",".join(e.name for e in ENTRIES))
    ap.add_argument("--quick", action="store_true", help="every entry's quick mode (for the tests)")
    ap.add_argument("--collect", action="store_true", help="run nothing; rebuild RESULTS.md")
    ap.add_argument("--results-dir", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per entry")
    args = ap.parse_args()
    names = [n for n in args.only.split(",") if n] or [e.name for e in ENTRIES]
    unknown = set(names) - {e.name for e in ENTRIES}
    if unknown:
        print(f"unknown entries: {', '.join(sorted(unknown))}; known: {', '.join(e.name for e in ENTRIES)}", file=sys.stderr)
        return 2
    results = args.results_dir
    results.mkdir(parents=True, exist_ok=True)
    index_path = results / "suite.json"
    index = json.loads(index_path.read_text(encoding="utf-8")) if index_path.is_file() else {}
    failed = []
    if not args.collect:
        for e in ENTRIES:
            if e.name not in names:
                continue
            print(f"{e.name}: running", flush=True)
            meta = run_entry(e, results, args.quick, args.timeout)
            # read again before writing: another suite run (other entries) may have finished meanwhile
            index = json.loads(index_path.read_text(encoding="utf-8")) if index_path.is_file() else {}
            index[e.name] = meta
            index_path.write_text(json.dumps(index, indent=1) + "\n", encoding="utf-8")
            print(f"{e.name}: {'ok' if meta['returncode'] == 0 else 'FAILED'} in {meta['seconds']} s", flush=True)
            if meta["returncode"] != 0:
                failed.append(e.name)
    target = results.parent / "RESULTS.md" if results == ROOT / "benchmarks" / "results" else results / "RESULTS.md"
    write_results(results, index, target)
    print(f"wrote {target}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
