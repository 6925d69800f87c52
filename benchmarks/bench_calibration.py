"""The simulated calibration walkthrough over several seeds: tilted random cameras with lens
distortion, the real renderer and the real card-centre finder (its error is the detection
noise), optional extra pixel noise, the simulated user's placement noise; the chessboard
intrinsics step first. Reports the true RMS error of mapped card centres over the task area.

    python benchmarks/bench_calibration.py --seeds 6 --out benchmarks/results/calibration.md
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


class Quiet:
    def say(self, text):
        pass

    def ask(self, question, default=""):
        return default

    def show(self, frame, marks):
        pass


class NoisyFinder:
    """Adds Gaussian pixel noise to every measured centre (on top of the finder's own error)."""

    def __init__(self, sigma_px, seed):
        self.sigma, self.rng = sigma_px, np.random.default_rng(seed)

    def __call__(self, found):
        import dataclasses

        from cardbot.calibration_card import CardSearch

        cards = tuple(dataclasses.replace(c, center_px=tuple(np.add(c.center_px, self.rng.normal(0, self.sigma, 2))))
                      for c in found.cards)
        return CardSearch(cards, found.others)


def run(seed: int, tilt: float, noise_px: float, placement_mm: float, lens: bool) -> dict:
    import cv2

    from cardbot.calibration_walkthrough import Walkthrough, WalkthroughOptions
    from cardbot.intrinsics import calibrate_intrinsics
    from cardbot.sim.camera_model import random_camera
    from cardbot.sim.chessboard import chessboard_views
    from cardbot.sim.world import SimWorld

    cv2.setNumThreads(1)
    camera = random_camera(seed, max_tilt_deg=tilt)
    t0 = time.perf_counter()
    intr = calibrate_intrinsics(chessboard_views(camera, 12, seed=seed)) if lens else None
    t_lens = time.perf_counter() - t0
    world = SimWorld(seed, camera=camera, placement_noise_mm=placement_mm)
    wt = Walkthrough(world.source, world.arm, Quiet(), WalkthroughOptions(name=f"b{seed}"), intrinsics=intr, helper=world)
    if noise_px:
        noisy, find = NoisyFinder(noise_px, seed), wt._find
        wt._find = lambda frame, bg: noisy(find(frame, bg))
    t0 = time.perf_counter()
    try:
        result = wt.calibrate()
    finally:
        world.arm.disconnect()
    cal = result.calibration
    true_rms, true_max = world.true_error_mm(cal.px_to_arm_mm)
    return dict(seed=seed, tilt=camera.tilt_deg, k1=camera.k1, lens=lens, noise_px=noise_px, placement_mm=placement_mm,
                rms=cal.rms_mm, true_rms=true_rms, true_max=true_max, redone=len(result.redone),
                table_err=cal.table_z_mm - (world.table_z_mm + 0.3), t_lens=t_lens, t_walk=time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--tilt", type=float, default=25.0)
    ap.add_argument("--noise-px", type=float, default=0.3)
    ap.add_argument("--placement-mm", type=float, default=0.5)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/calibration.md"))
    args = ap.parse_args()
    from cardbot.errors import CardbotError

    rows = []
    for seed in range(args.seeds):
        for lens in (True, False):
            try:
                r = run(seed, args.tilt, args.noise_px, args.placement_mm, lens)
            except CardbotError as e:  # a walkthrough that gives up is a result too, not a crash
                r = dict(seed=seed, lens=lens, failed=str(e))
            rows.append(r)
            print(r, flush=True)
    lines = ["# Calibration walkthrough in simulation", "",
             f"Command: `python benchmarks/bench_calibration.py --seeds {args.seeds} --tilt {args.tilt} "
             f"--noise-px {args.noise_px} --placement-mm {args.placement_mm}`", "",
             "Each run: `random_camera(seed, max_tilt_deg)` (tilt, yaw, height, k1/k2 lens distortion, sensor noise, "
             "blur, JPEG all vary), the seed's table, 6 points, the real renderer and card-centre finder, "
             f"{args.noise_px} px extra Gaussian noise per centre, the simulated user's placement noise "
             f"{args.placement_mm} mm per axis, the table height found by the guided jog. `lens` = the chessboard "
             "intrinsics step ran first (12 simulated views). True RMS/max: a 5 mm grid over the task area, "
             "true px -> calibration -> arm mm vs the true arm mm.", "",
             "| seed | tilt deg | k1 | lens | residual RMS mm | true RMS mm | true max mm | redone | table z err mm | walk s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "failed" in r:
            lines.append(f"| {r['seed']} | | | {'yes' if r['lens'] else 'no'} | failed: {r['failed']} | | | | | |")
            continue
        lines.append(f"| {r['seed']} | {r['tilt']:.1f} | {r['k1']:+.3f} | {'yes' if r['lens'] else 'no'} | {r['rms']:.3f} | "
                     f"{r['true_rms']:.3f} | {r['true_max']:.3f} | {r['redone']} | {r['table_err']:+.2f} | {r['t_walk']:.1f} |")
    for lens in (True, False):
        sel = [r["true_rms"] for r in rows if r["lens"] == lens and "failed" not in r]
        failed = sum(1 for r in rows if r["lens"] == lens and "failed" in r)
        lines += ["", f"{'With' if lens else 'Without'} lens correction: true RMS mean {np.mean(sel):.3f} mm, "
                  f"worst {np.max(sel):.3f} mm over {len(sel)} seeds; {failed} walkthrough(s) failed."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines[-3:]))


if __name__ == "__main__":
    main()
