"""Card-detector benchmark on virtual-tabletop scenes it was not developed on; also its speed.

    python benchmarks/bench_detect.py            # 500 scenes, seeds 700000.., all four layouts
    python benchmarks/bench_detect.py --quick    # 10 scenes (what the test runs)
    python benchmarks/bench_detect.py --cache /tmp/renders   # keep renders for reruns
    python benchmarks/bench_detect.py --n 200 --seed-base 900000 --out /tmp/dev.md   # a development set
    python benchmarks/bench_detect.py --thorough  # also the thorough search, on the same frames

Layouts: scatter, grid, touching (edges in contact) and overlap (cards lying slightly over
others: all the cards on top of one cover at most 20 % of it), in turn by seed; these four are
the detector's targets. A fifth, "pile" (each card may cover up to 45 % of any other, so a card
can be mostly hidden: what "overlap" meant before 2026-12-14), is reported as a separate stress
row on its own scenes (seeds from 760000, --pile N of them), outside the targets.

Scenes use seeds from 700000 (development used seeds below 2400, and from 900000 with
--seed-base since 2026-12-14): so their tables, textures, decks, lighting and cameras
(random_camera, up to 30 deg tilt, 1280x720) were never looked at.
The detector gets the camera's image->table homography, as a calibrated cardbot would.

Scoring (each detection is matched to the nearest unmatched true card centre within 15 px):
- counted cards: visible_fraction >= 0.5 (at least half the face can be seen; a card hidden
  more than that is not expected to be found; recall for the rest is reported separately).
- recall: counted cards matched / counted cards.
- precision: detections matched to any true card (counted or not) / detections.
- identity accuracy: found counted cards whose code is right / found counted cards whose index
  is readable (not cut, visible_fraction >= 0.9); "unknown" counts as not right; the share of
  confidently wrong codes is reported too.
- "occluded" flag: found counted cards not cut whose flag says what the scene knows (some card
  lies on it); also the share with a card on them that the flag missed (the worse mistake: such
  a card is not free to pick).
- centre error: px between detected and true centre, found cards neither cut nor occluded.
- scenes the renderer cannot draw within RENDER_MEMORY_BYTES (the renders run in short-lived
  child processes under that limit, as the machine is shared; without --cache they go to a
  temporary folder) are listed in the report and not scored.
- time: median wall time of detect() per frame (identification included, torch and OpenCV
  1 thread), and its CPU time (steadier than wall time when other jobs share the cores).
"""

from __future__ import annotations

import argparse
import os
import pickle
import statistics
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
# the steady state of a running detector (detect --watch, the REPL) identifies on torch; a
# one-shot command identifies on numpy (no torch import), about 20 ms slower per frame
os.environ.setdefault("CARDBOT_INFERENCE", "torch")
sys.path.insert(0, str(ROOT))

SEED_BASE = 700_000
PILE_SEED_BASE = 760_000
MATCH_PX = 15.0
COUNT_VISIBLE = 0.5
READABLE_VISIBLE = 0.9


def scene_frame(seed: int, cache: Path | None, layout: str | None = None):
    """(image_bgr, truth cards, image->table homography, layout) of benchmark scene `seed`
    (layout: the four target layouts in turn by seed, unless one is named)."""
    from cardbot.sim.tabletop import LAYOUTS

    if layout is None:
        layout = LAYOUTS[seed % len(LAYOUTS)]
    if cache is not None:
        path = cache / f"{layout}-{seed}.pkl"
        if path.exists():
            with path.open("rb") as f:
                return pickle.load(f)
    from cardbot.sim.tabletop import random_camera, random_scene, render

    cam = random_camera(seed)
    r = render(random_scene(seed, layout=layout, camera=cam), cam, seed)
    item = (r.image_bgr, r.cards, np.linalg.inv(cam.homography_table_to_image()), layout)
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        with (cache / f"{layout}-{seed}.pkl").open("wb") as f:
            pickle.dump(item, f)
    return item


RENDER_MEMORY_BYTES = 4 << 30  # a render child may use this much (the machine is shared)


def _failed_path(cache: Path, seed: int, layout: str | None) -> Path:
    from cardbot.sim.tabletop import LAYOUTS

    return cache / f"{layout or LAYOUTS[seed % len(LAYOUTS)]}-{seed}.failed"


def _render_chunk(args) -> int:
    seeds, cache, layout = args
    import resource

    import cv2

    cv2.setNumThreads(1)
    resource.setrlimit(resource.RLIMIT_AS, (RENDER_MEMORY_BYTES, RENDER_MEMORY_BYTES))
    for seed in seeds:
        try:
            scene_frame(seed, cache, layout)
        except (cv2.error, MemoryError) as e:  # a scene the renderer cannot draw in the limit
            _failed_path(cache, seed, layout).write_text(f"{type(e).__name__}: {e}\n")
    return len(seeds)


def render_missing(seeds: list[int], cache: Path, layout: str | None, chunk: int = 20) -> None:
    """Render the scenes the cache lacks in short-lived child processes: the renderer's caches
    (canvases, maps, faces) grow with every new camera, and a long run would hold gigabytes."""
    import multiprocessing as mp
    from cardbot.sim.tabletop import LAYOUTS

    todo = [s for s in seeds if not (cache / f"{layout or LAYOUTS[s % len(LAYOUTS)]}-{s}.pkl").exists()
            and not _failed_path(cache, s, layout).exists()]
    if not todo:
        return
    jobs = [(todo[i:i + chunk], cache, layout) for i in range(0, len(todo), chunk)]
    with mp.get_context("spawn").Pool(1, maxtasksperchild=1) as pool:
        for _ in pool.imap_unordered(_render_chunk, jobs):
            pass


def match(dets, truth) -> dict:
    """truth index -> detection index, greedy nearest centre within MATCH_PX."""
    pairs = []
    for i, d in enumerate(dets):
        for j, t in enumerate(truth):
            dist = float(np.hypot(d.center_px[0] - t.center_px[0], d.center_px[1] - t.center_px[1]))
            if dist < MATCH_PX:
                pairs.append((dist, i, j))
    used_d, out = set(), {}
    for dist, i, j in sorted(pairs):
        if i not in used_d and j not in out:
            used_d.add(i)
            out[j] = i
    return out


def run(n: int, cache: Path | None, render_only: bool = False, layout: str | None = None,
        seed_base: int = SEED_BASE, weights: Path | None = None, thorough: bool = False) -> dict:
    """The scores of the detector on n scenes; with thorough, also (under "thorough") those of
    its thorough search on the same frames."""
    import cv2
    import torch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    from cardbot.vision.detector import detect
    from cardbot.vision.identify import load_identifier

    if cache is not None:
        render_missing([seed_base + k for k in range(n)], cache, layout)
    ident = None if render_only else (load_identifier() if weights is None else load_identifier(str(weights)))
    modes = (False, True) if thorough else (False,)
    tallies = {m: _Tally() for m in modes}
    unrendered = []
    for k in range(n):
        seed = seed_base + k
        if cache is not None and _failed_path(cache, seed, layout).exists():
            unrendered.append(seed)  # the renderer could not draw it: not scored, reported
            continue
        image, truth, h_i2t, lay = scene_frame(seed, cache, layout)
        if render_only:
            continue
        for mode in modes:
            t0, c0 = time.perf_counter(), time.process_time()
            dets = detect(image, h_i2t, identifier=ident, thorough=mode)
            tallies[mode].add(seed, lay, dets, truth, time.perf_counter() - t0, time.process_time() - c0)
    if render_only:
        return {}
    res = tallies[False].result(n, unrendered, str(ident.path))
    if thorough:
        res["thorough"] = tallies[True].result(n, unrendered, str(ident.path))
    return res


class _Tally:
    """The counts of one detector mode over the scenes."""

    def __init__(self):
        self.c: Counter = Counter()
        self.errors: list[float] = []
        self.times: list[float] = []
        self.cpu_times: list[float] = []
        self.wrong: list[tuple] = []

    def add(self, seed: int, lay: str, dets: list, truth: list, wall_s: float, cpu_s: float) -> None:
        c = self.c
        self.times.append(wall_s)
        self.cpu_times.append(cpu_s)
        m = match(dets, truth)
        c["detections"] += len(dets)
        c["matched_detections"] += len(m)
        for j, t in enumerate(truth):
            counted = t.visible_fraction >= COUNT_VISIBLE
            key = "counted" if counted else "hidden"
            c[key] += 1
            c[f"{key}_{lay}"] += 1
            if j not in m:
                continue
            d = dets[m[j]]
            c[f"{key}_found"] += 1
            c[f"{key}_{lay}_found"] += 1
            if not t.cut and not t.occluded:
                self.errors.append(float(np.hypot(d.center_px[0] - t.center_px[0], d.center_px[1] - t.center_px[1])))
            if counted and not t.cut and t.visible_fraction >= READABLE_VISIBLE:
                c["id_n"] += 1
                if d.card == t.code:
                    c["id_ok"] += 1
                elif d.card == "unknown":
                    c["id_unknown"] += 1
                else:
                    c["id_wrong"] += 1
                    self.wrong.append((seed, t.code, d.card, round(d.confidence, 2)))
            if counted and not t.cut:  # "occluded": some card lies on it (a card on top is not occluded)
                c["occ_n"] += 1
                c["occ_ok"] += ("occluded" in d.flags) == t.occluded
                c["occ_missed"] += t.occluded and "occluded" not in d.flags
            if t.cut:
                c["cut_found"] += 1
                c["cut_flagged"] += "cut" in d.flags

    def result(self, n: int, unrendered: list, weights: str) -> dict:
        c, errors = self.c, self.errors
        return {
            "scenes": n,
            "recall": c["counted_found"] / max(c["counted"], 1),
            "precision": c["matched_detections"] / max(c["detections"], 1),
            "identity_accuracy": c["id_ok"] / max(c["id_n"], 1),
            "identity_wrong": c["id_wrong"] / max(c["id_n"], 1),
            "identity_unknown": c["id_unknown"] / max(c["id_n"], 1),
            "occluded_flag_right": c["occ_ok"] / max(c["occ_n"], 1),
            "occluded_flag_missed": c["occ_missed"] / max(c["occ_n"], 1),
            "median_centre_error_px": statistics.median(errors) if errors else float("nan"),
            "p90_centre_error_px": float(np.percentile(errors, 90)) if errors else float("nan"),
            "median_time_ms": 1000 * statistics.median(self.times) if self.times else float("nan"),
            "median_cpu_ms": 1000 * statistics.median(self.cpu_times) if self.cpu_times else float("nan"),
            "counted_cards": c["counted"],
            "hidden_cards_found": f"{c['hidden_found']}/{c['hidden']}",
            "cut_flagged": f"{c['cut_flagged']}/{c['cut_found']}",
            "per_layout_recall": {lay: f"{c[f'counted_{lay}_found']}/{c[f'counted_{lay}']}"
                                  for lay in ("scatter", "grid", "touching", "overlap", "pile") if c[f"counted_{lay}"]},
            "wrong_examples": self.wrong[:12],
            "unrendered_seeds": unrendered,
            "weights": weights,
        }


def write_report(res: dict, path: Path, command: str, pile: dict | None = None, seed_base: int = SEED_BASE) -> None:
    lines = ["# Card detector on the virtual tabletop", "",
             f"Command: `{command}`", "",
             f"{res['scenes']} scenes (seeds {seed_base}..{seed_base + res['scenes'] - 1}, layouts cycling "
             "scatter/grid/touching/overlap, random cameras up to 30 deg tilt, 1280x720), "
             "\"overlap\" meaning slight overlap (the cards on top of one cover at most 20 % of it; "
             "the old rule, up to 45 % per pair, is the \"pile\" stress row below when run with --pile), "
             f"weights `{Path(res['weights']).name}`. Definitions: see the docstring of benchmarks/bench_detect.py.",
             "", "| metric | value | target |", "|---|---|---|",
             f"| card recall (visible >= 50 %) | {res['recall']:.4f} | >= 0.995 |",
             f"| precision | {res['precision']:.4f} | >= 0.995 |",
             f"| identity accuracy (found, readable) | {res['identity_accuracy']:.4f} | >= 0.99 |",
             f"| confidently wrong identity | {res['identity_wrong']:.4f} | |",
             f"| reported unknown | {res['identity_unknown']:.4f} | |",
             f"| \"occluded\" flag right (found, not cut) | {res['occluded_flag_right']:.4f} | |",
             f"| a card lying on it, not flagged | {res['occluded_flag_missed']:.4f} | |",
             f"| median centre error | {res['median_centre_error_px']:.3f} px | < 1 px |",
             f"| 90th pct centre error | {res['p90_centre_error_px']:.3f} px | |",
             f"| median detect time per frame (wall; these tilted random cameras) | {res['median_time_ms']:.1f} ms | "
             "(the 25 ms target: detect_speed.md, the standard overhead camera) |",
             f"| median detect CPU time per frame | {res['median_cpu_ms']:.1f} ms | |",
             "", f"Counted cards: {res['counted_cards']}; more-hidden cards found anyway: {res['hidden_cards_found']}; "
             f"found cut cards flagged cut: {res['cut_flagged']}.", "",
             "Recall per layout: " + ", ".join(f"{k} {v}" for k, v in res["per_layout_recall"].items()), "",
             "Some wrong identities (seed, true, detected, confidence): " + str(res["wrong_examples"]), "",
             f"Scenes the renderer could not draw within {RENDER_MEMORY_BYTES >> 30} GiB (not scored): "
             + (", ".join(map(str, res["unrendered_seeds"])) or "none"), ""]
    if "thorough" in res:
        t = res["thorough"]
        lines += ["## The thorough search (`detect(..., thorough=True)`, setting `thorough_search`)", "",
                  "The same frames, with the detector also searching the whole table for card-size boxes on "
                  "straight edges (cardbot/vision/rect_votes.py).", "",
                  "| metric | default | thorough |", "|---|---|---|"]
        for name, key in (("card recall", "recall"), ("precision", "precision"),
                          ("identity accuracy", "identity_accuracy"), ("\"occluded\" flag right", "occluded_flag_right")):
            lines.append(f"| {name} | {res[key]:.4f} | {t[key]:.4f} |")
        lines += [f"| median centre error | {res['median_centre_error_px']:.3f} px | {t['median_centre_error_px']:.3f} px |",
                  f"| median detect time per frame (wall) | {res['median_time_ms']:.1f} ms | {t['median_time_ms']:.1f} ms |",
                  f"| median detect CPU time per frame | {res['median_cpu_ms']:.1f} ms | {t['median_cpu_ms']:.1f} ms |",
                  "", "Recall per layout, thorough: " + ", ".join(f"{k} {v}" for k, v in t["per_layout_recall"].items()), ""]
    if pile is not None:
        lines += ["## Stress row: piles (outside the targets)", "",
                  f"{pile['scenes']} scenes of the \"pile\" layout (seeds {PILE_SEED_BASE}..{PILE_SEED_BASE + pile['scenes'] - 1}; "
                  "a card may cover up to 45 % of another, so cards can be mostly hidden), same scoring.", "",
                  "| metric | value |", "|---|---|",
                  f"| card recall (visible >= 50 %) | {pile['recall']:.4f} |",
                  f"| precision | {pile['precision']:.4f} |",
                  f"| identity accuracy (found, readable) | {pile['identity_accuracy']:.4f} |",
                  f"| median centre error | {pile['median_centre_error_px']:.3f} px |",
                  f"| median detect CPU time per frame | {pile['median_cpu_ms']:.1f} ms |", ""]
        if "thorough" in pile:
            lines += [f"Thorough search on the piles: recall {pile['thorough']['recall']:.4f}, precision "
                      f"{pile['thorough']['precision']:.4f}, identity {pile['thorough']['identity_accuracy']:.4f}.", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500, help="number of scenes")
    ap.add_argument("--quick", action="store_true", help="10 scenes, report not written unless --out")
    ap.add_argument("--cache", type=Path, default=None, help="folder to keep rendered scenes in")
    ap.add_argument("--render-only", action="store_true", help="only fill the cache")
    ap.add_argument("--out", type=Path, default=None, help="report path (default results/detect.md)")
    ap.add_argument("--pile", type=int, default=0, help="also score this many pile scenes (stress row)")
    ap.add_argument("--weights", type=Path, default=None, help="identifier weights (default: the shipped ones)")
    ap.add_argument("--thorough", action="store_true", help="also score the detector's thorough search on the same frames")
    ap.add_argument("--seed-base", type=int, default=SEED_BASE,
                    help=f"first scene seed (default {SEED_BASE}, the benchmark's own scenes; develop on others)")
    args = ap.parse_args(argv)
    n = 10 if args.quick else args.n
    import tempfile

    with tempfile.TemporaryDirectory(prefix="bench-detect-") as tmp:
        cache = args.cache or Path(tmp)  # renders always go through the guarded child processes
        res = run(n, cache, args.render_only, seed_base=args.seed_base, weights=args.weights, thorough=args.thorough)
        pile = (run(args.pile, cache, args.render_only, "pile", PILE_SEED_BASE, args.weights, args.thorough)
                if args.pile else None)
    if args.render_only:
        return 0
    for k, v in res.items():
        print(f"{k}: {v}")
    for k, v in (pile or {}).items():
        print(f"pile {k}: {v}")
    out = args.out or (None if args.quick else ROOT / "benchmarks" / "results" / "detect.md")
    if out is not None:
        write_report(res, out, "python benchmarks/bench_detect.py " + " ".join(argv if argv is not None else sys.argv[1:]), pile,
                     args.seed_base)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
