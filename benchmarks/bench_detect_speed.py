"""Detection time per frame at 720p and 1080p on this CPU, and at 720p with the thorough search
(accuracy is bench_detect.py's job).

    python benchmarks/bench_detect_speed.py [--frames 20] [--out benchmarks/results/detect_speed.md]

Frames: virtual-tabletop deals (seeds 800000..; scatter, grid and touching layouts in turn) seen
by the standard overhead camera at each size, rendered before timing. detect() gets the camera's
image -> table homography as a calibrated cardbot does; identification included. torch and
OpenCV one thread each, and the detector's helper thread on the second core (second_core.py), as
a running cardbot has them; the "one thread" row keeps all the work on one core
(CARDBOT_DETECT_THREADS=1), the same code, timed in turn with it on each frame. Each frame is detected once untimed
(every network loaded, the steady state of a running detector), then timed over --passes
passes; the median is over all those times. Wall time and CPU time (CPU time counts both cores).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
# the steady state of a running detector (detect --watch, the REPL) identifies on torch; a
# one-shot command identifies on numpy (no torch import), about 20 ms slower per frame
os.environ.setdefault("CARDBOT_INFERENCE", "torch")
sys.path.insert(0, str(ROOT))

SIZES = ((1280, 720), (1920, 1080))
LAYOUTS = ("scatter", "grid", "touching")


def time_size(width: int, height: int, frames: int, thorough: bool = False, passes: int = 3,
              threads: tuple[str, ...] = ("2",)) -> list[dict]:
    """One row per CARDBOT_DETECT_THREADS setting in `threads`, timed in turn on each frame (so a
    change in the machine's speed during the run touches all of them alike)."""
    import cv2
    import torch

    from cardbot.sim.tabletop import default_camera, random_scene, render
    from cardbot.vision.detector import detect
    from cardbot.vision.identify import load_identifier

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    cam = default_camera(width, height)
    h_i2t = np.linalg.inv(cam.homography_table_to_image())
    shots = [render(random_scene(800_000 + k, layout=LAYOUTS[k % 3], camera=cam), cam, k) for k in range(frames)]
    ident = load_identifier()
    for shot in shots:  # warm-up: every network loaded, first-call allocations
        detect(shot.image_bgr, h_i2t, identifier=ident, thorough=thorough)
    wall = {t: [] for t in threads}
    cpu = {t: [] for t in threads}
    found = dict.fromkeys(threads, 0)
    cards = 0
    for p in range(passes):
        for k, shot in enumerate(shots):
            cards += sum(1 for t in shot.cards if t.visible_fraction >= 0.5)
            for t in (threads if (p + k) % 2 == 0 else threads[::-1]):
                os.environ["CARDBOT_DETECT_THREADS"] = t
                t0, c0 = time.perf_counter(), time.process_time()
                dets = detect(shot.image_bgr, h_i2t, identifier=ident, thorough=thorough)
                wall[t].append((time.perf_counter() - t0) * 1000)
                cpu[t].append((time.process_time() - c0) * 1000)
                found[t] += len(dets)
    del os.environ["CARDBOT_DETECT_THREADS"]
    return [{"size": f"{width}x{height}" + (", thorough search" if thorough else "") + (", one thread" if t == "1" else ""),
             "frames": frames, "passes": passes, "wall_ms": statistics.median(wall[t]),
             "cpu_ms": statistics.median(cpu[t]), "max_wall_ms": max(wall[t]), "detections": found[t] // passes,
             "cards": cards // passes} for t in threads]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--passes", type=int, default=3, help="timed passes over the frames")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "detect_speed.md")
    args = ap.parse_args()
    w720, h720 = SIZES[0]
    rows = time_size(w720, h720, args.frames, passes=args.passes, threads=("2", "1"))
    rows.insert(1, time_size(*SIZES[1], args.frames, passes=args.passes)[0])
    rows += time_size(w720, h720, args.frames, thorough=True, passes=args.passes)
    lines = ["# Detection time per frame", "",
             f"Command: `python benchmarks/bench_detect_speed.py --frames {args.frames} --passes {args.passes}`", "",
             f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the end; "
             "torch and OpenCV 1 thread each, the detector's helper thread on the second core (one thread: none); "
             "identification included; each frame timed once per pass after an untimed pass.", "",
             "| frame | frames x passes | median wall ms | median CPU ms | max wall ms | detections / cards | target |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        target = "<= 25 ms" if r["size"] == "1280x720" else ""
        lines.append(f"| {r['size']} | {r['frames']} x {r['passes']} | {r['wall_ms']:.1f} | {r['cpu_ms']:.1f} | "
                     f"{r['max_wall_ms']:.1f} | {r['detections']} / {r['cards']} | {target} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
