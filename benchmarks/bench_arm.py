"""Command round-trip time through the Dobot simulator: stock pydobot 1.3.2 against cardbot's
dobot backend, over the same kind of pty, same simulator, same commands.

    python benchmarks/bench_arm.py            # 40 pose reads, 5 moves per client
    python benchmarks/bench_arm.py --quick    # a few of each (used by tests / CI)

Writes benchmarks/results/arm.md (and prints it)."""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cardbot.arm.dobot import DobotArm  # noqa: E402
from cardbot.sim.dobot_faults import Faults  # noqa: E402
from cardbot.sim.dobot_sim import DobotSimulator  # noqa: E402

MOVES = [(230.0, 40.0, 40.0), (230.0, -40.0, 40.0)]


def _timed(call, repeats: int) -> list[float]:
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        call(i)
        times.append((time.perf_counter() - start) * 1000.0)
    return times


def run_client(kind: str, poses: int, moves: int, latency_s: float) -> dict[str, list[float]]:
    with DobotSimulator(time_scale=50.0) as sim, tempfile.TemporaryDirectory() as lock_dir:  # motion 50x faster
        start = time.perf_counter()
        if kind == "stock pydobot":
            import pydobot

            bot = pydobot.Dobot(sim.port)
            connect = (time.perf_counter() - start) * 1000.0
            sim.faults = Faults(latency_s=latency_s)
            pose = _timed(lambda i: bot.pose(), poses)
            move = _timed(lambda i: bot.move_to(*MOVES[i % 2], 0.0, wait=True), moves)
            suck = _timed(lambda i: bot.suck(i % 2 == 0), poses // 4 or 1)
            bot.close()
        else:
            arm = DobotArm(sim.port, lock_dir=Path(lock_dir), speed_mm_s=200, accel_mm_s2=400)
            arm.connect()
            connect = (time.perf_counter() - start) * 1000.0
            sim.faults = Faults(latency_s=latency_s)
            pose = _timed(lambda i: arm.pose(), poses)
            move = _timed(lambda i: arm.move_to(*MOVES[i % 2], 0.0, mode="movl"), moves)
            suck = _timed(lambda i: arm.suction_on() if i % 2 == 0 else arm.release(), poses // 4 or 1)
            arm.disconnect()
    return {"connect": [connect], "GetPose round trip": pose, "suction command": suck,
            "50-80 mm move, queued + waited": move}


def _row(name: str, times: list[float]) -> str:
    ordered = sorted(times)
    p95 = ordered[min(len(ordered) - 1, round(0.95 * (len(ordered) - 1)))]
    return f"| {name} | {len(times)} | {statistics.median(times):.2f} | {p95:.2f} | {statistics.fmean(times):.2f} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few commands only")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "arm.md")
    args = parser.parse_args()
    poses, moves = (6, 2) if args.quick else (40, 6)
    import pydobot  # noqa: F401  (imported up front so no client's connect time pays for imports)
    import serial  # noqa: F401
    from cardbot.arm import dobot, ports  # noqa: F401
    lines = ["# Arm command round trip: stock pydobot vs cardbot", "",
             f"Command: `python benchmarks/bench_arm.py{' --quick' if args.quick else ''}`  ",
             f"Machine: {platform.machine()}, {platform.system()} {platform.release()}, Python "
             f"{platform.python_version()}; simulator on a pty in the same process, motion at 50x.  ",
             f"Date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}", ""]
    for latency in (0.0, 0.02):
        lines += [f"## Simulated reply latency {latency * 1000:.0f} ms", "",
                  "| client / command | n | median ms | p95 ms | mean ms |", "|---|---|---|---|---|"]
        for kind in ("stock pydobot", "cardbot"):
            for name, times in run_client(kind, poses, moves, latency).items():
                lines.append(_row(f"{kind}: {name}", times))
        lines.append("")
    lines += ["Stock pydobot sleeps 0.1 s before each write and 0.1 s before each read, so every command",
              "costs at least 200 ms, whatever the arm does; its move wait adds 0.1 s per poll. cardbot",
              "reads as soon as the reply's bytes arrive and polls a move every 20 ms. The move time",
              "includes the simulated motion (about 0.4 s of arm time at 200 mm/s, run at 50x). cardbot's",
              "first connect also pays for a one-off package-metadata lookup (the pydobot version check).",
              "Stock pydobot gives the same 200 ms at 20 ms latency only because its fixed sleep hides it;",
              "beyond 100 ms it reads an empty or partial reply and crashes (tests/test_dobot_defects.py).", ""]
    text = "\n".join(lines)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
