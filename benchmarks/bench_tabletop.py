"""Speed of the virtual tabletop: 1280x720 frames with 10 cards (warm caches and cold scenes).

Run: python benchmarks/bench_tabletop.py [--threads N] [--frames N]
Prints wall and CPU milliseconds per frame for: the same scene re-rendered (closed loop: the
table cache hits), fresh scenes on one camera (benchmarks: the table is new each time), and
fresh scenes on fresh random cameras.
"""

from __future__ import annotations

import argparse
import time

import cv2

from cardbot.sim.tabletop import default_camera, random_camera, random_scene, render


def _timed(label: str, jobs) -> None:
    wall, cpu = time.perf_counter(), time.process_time()
    for scene, camera, seed in jobs:
        render(scene, camera, seed)
    n = len(jobs)
    print(f"{label:34s} {1000 * (time.perf_counter() - wall) / n:7.1f} ms wall {1000 * (time.process_time() - cpu) / n:7.1f} ms cpu  ({n} frames)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--frames", type=int, default=30)
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)
    cam = default_camera()
    n = args.frames
    scene = random_scene(1, n_cards=10, layout="scatter", camera=cam)
    render(scene, cam, 0)  # warm the face, table and camera caches
    _timed("same scene (closed loop)", [(scene.moved(scene.cards[0].code, (0.0, 0.0), 5.0 * i), cam, i) for i in range(n)])
    scenes = [random_scene(100 + i, n_cards=10, layout="random", camera=cam) for i in range(n)]
    for s in scenes[: n // 2]:
        render(s, cam, 0)
    _timed("fresh scenes, default camera", [(s, cam, i) for i, s in enumerate(scenes)])
    cams = [random_camera(200 + i) for i in range(n)]
    _timed("fresh scenes, random cameras", [(random_scene(200 + i, n_cards=10, camera=c), c, i) for i, c in enumerate(cams)])


if __name__ == "__main__":
    main()
