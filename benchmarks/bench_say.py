"""`cardbot say` latency: cold start (a fresh process to its printed plan) and warm capture -> plan.

Warm: one Assistant on the virtual tabletop in dry-run, the same instruction N times; the time
from capture to a checked plan (capture, detect, model, interpret, plan; no motion).
Cold: `python -m cardbot say ... --json --no-log` as a subprocess, wall time to exit.
Targets (issue 7): warm median <= 100 ms, cold <= 3 s.

python benchmarks/bench_say.py [--weights PATH] [--runs 30] [--cold 3] [--quick] [--out PATH]
  -> benchmarks/results/say.md
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cardbot.assistant import Assistant, AssistantConfig, default_weights_path  # noqa: E402

STAGES = ("capture", "detect", "model", "interpret", "plan", "refused")  # "refused": the stage that said no


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", type=Path, default=default_weights_path())
    ap.add_argument("--camera", default="sim")
    ap.add_argument("--instruction", default="put the jack of clubs above the ten of spades")  # the README's
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--cold", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="5 warm runs, 1 cold start")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "say.md")
    args = ap.parse_args()
    if args.quick:
        args.runs, args.cold = 5, 1
    with tempfile.TemporaryDirectory(prefix="bench-say-") as home:  # no user calibration or log; removed after
        os.environ["CARDBOT_HOME"] = home
        _run(args)


def _run(args: argparse.Namespace) -> None:
    # warm: a running session (the REPL) infers on torch; cold: one `cardbot say`, on numpy (no torch import)
    os.environ["CARDBOT_INFERENCE"] = "torch"
    cfg = AssistantConfig(camera=args.camera, arm="dry-run", weights=str(args.weights))
    t0 = time.perf_counter()
    with Assistant(cfg) as bot:
        open_s = time.perf_counter() - t0
        first = bot.say(args.instruction)
        per_stage = {s: [] for s in STAGES}
        totals = []
        for _ in range(args.runs):
            r = bot.say(args.instruction)
            for s in STAGES:
                per_stage[s].append(r.timings_ms.get(s, 0.0))
            totals.append(sum(r.timings_ms.get(s, 0.0) for s in STAGES))
    outcome = first.refusal or "planned"

    cold = []
    env = {k: v for k, v in os.environ.items() if k != "CARDBOT_INFERENCE"}
    env["PYTHONPATH"] = str(ROOT)
    for _ in range(args.cold):
        t = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "cardbot", "say", args.instruction, "--camera", args.camera,
                            "--weights", str(args.weights), "--json", "--no-log"],
                           capture_output=True, env=env, timeout=120)
        cold.append(time.perf_counter() - t)
        if p.returncode not in (0, 2):
            sys.exit(f"cold run failed ({p.returncode}): {p.stderr.decode()[-400:]}")

    med = statistics.median(totals)
    lines = [
        "# `cardbot say` latency",
        "",
        f"Command: `python benchmarks/bench_say.py --weights {_shown(args.weights)} --camera {args.camera} "
        f"--instruction \"{args.instruction}\" --runs {args.runs} --cold {args.cold}`",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs (shared), "
        f"torch on up to 2 threads (as the assistant sets), Python {platform.python_version()}",
        f"Scene: virtual tabletop `{args.camera}` (1280x720), dry-run, instruction \"{args.instruction}\" "
        f"(outcome: {outcome})",
        "",
        "| measure | median | min | max | target |",
        "|---|---|---|---|---|",
        f"| warm capture -> plan (ms) | {med:.1f} | {min(totals):.1f} | {max(totals):.1f} | <= 100 |",
    ]
    for s in STAGES:
        v = per_stage[s]
        lines.append(f"| - {s} (ms) | {statistics.median(v):.1f} | {min(v):.1f} | {max(v):.1f} | |")
    lines += [
        f"| Assistant.open, in process (s) | {open_s:.2f} | | | |",
        f"| cold start, process to exit (s) | {statistics.median(cold):.2f} | {min(cold):.2f} | {max(cold):.2f} | <= 3 |",
        "",
        f"Warm target met: {'yes' if med <= 100 else 'no'}; cold target met: "
        f"{'yes' if statistics.median(cold) <= 3 else 'no'}.",
        "`capture` on the virtual tabletop is rendering the frame (a real camera's read is a buffer copy).",
        "Warm runs infer on torch (as the REPL does); the cold start is one `cardbot say`, which infers on numpy "
        "and never imports torch.",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


def _shown(path: Path) -> str:
    """A path as a user in the repository types it."""
    p = Path(path).resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(path)


if __name__ == "__main__":
    main()
