"""`cardbot bench closed-loop`: the whole chain, many times, in simulation, scored from ground truth."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import err, new_app, out, settings_of

bench_app = new_app("Measure how well cardbot does the job.")

WORST_SHOWN = 4  # cases drawn in the report's image


@bench_app.command("closed-loop")
def closed_loop(
    ctx: typer.Context,
    trials: Annotated[int, typer.Option("--trials", min=1, help="How many trials.")] = 100,
    seed: Annotated[int, typer.Option("--seed", help="The virtual table, camera and deals.")] = 0,
    weights: Annotated[Optional[Path], typer.Option("--weights", help="Checkpoint (default: the shipped one).")] = None,
    blocks: Annotated[Optional[Path], typer.Option(
        "--blocks", help="A Blocks .json.gz file: a quarter of the trials use its human sentences (default: "
                         "../shared/data/blocks/devset.json.gz when it exists; 'none' to leave them out).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as one JSON object.")] = False,
    report: Annotated[Optional[Path], typer.Option("--report", help="Write a Markdown report (and an image of the worst cases).")] = None,
) -> None:
    """Deal, say, move with the simulated Dobot (pydobot over a pty), look again, score."""
    from ..closed_loop import ClosedLoop, summarise

    settings = settings_of(ctx)
    blocks_path = _blocks_path(blocks)
    t0 = time.perf_counter()
    results = []
    with ClosedLoop(seed=seed, weights=str(weights or settings.weights or ""), blocks_path=blocks_path) as loop:
        setup_s = time.perf_counter() - t0

        def progress(r) -> None:
            results.append(r)
            if not as_json and (len(results) % 25 == 0 or len(results) == trials):
                s = summarise(results)
                err.print(f"{len(results)}/{trials}: right card {s.pick_rate:.1%}, within 10 mm "
                          f"{s.place_within_10mm:.1%}, refused {s.refusals}, faults {s.faults}", markup=False)

        loop.run(trials, progress)
        worst = _worst(results)
        shown = [loop.run_trial(r.trial, keep_frame=True) for r in worst] if report is not None else []
        image = _draw(loop, shown, report) if shown else None
    summary = summarise(results)
    wall_s = time.perf_counter() - t0
    if report is not None:
        _write_report(report, summary, results, shown, image, trials, seed, blocks_path, weights, setup_s, wall_s)
    if as_json:
        out.print_json(json.dumps(summary.to_json()))
        return
    out.print(f"{summary.trials} trials (seed {seed}): right card {summary.pick_rate:.1%}, placed within 10 mm "
              f"{summary.place_within_10mm:.1%}, median error "
              f"{'-' if summary.median_error_mm is None else f'{summary.median_error_mm:.1f} mm'}, "
              f"refused {summary.refusals}, moved wrongly {summary.moved_wrongly}, faults {summary.faults}; "
              f"impossible instructions refused "
              f"{summary.impossible_refused}/{summary.impossible} ({summary.impossible_refused_rightly} for the right "
              f"reason)  ({wall_s:.0f} s)", markup=False)


def _blocks_path(flag: Optional[Path]) -> Optional[Path]:
    from ..paths import PROJECT_ROOT

    if flag is not None:
        if str(flag) == "none":
            return None
        if not flag.is_file():
            from ..errors import CardbotError

            raise CardbotError(f"--blocks {flag}: no such file; give a Blocks .json.gz file or 'none'")
        return flag
    default = PROJECT_ROOT.parent / "shared" / "data" / "blocks" / "devset.json.gz"
    return default if default.is_file() else None


def _worst(results) -> list:
    """The worst cases: wrong card first, then the largest placement errors (refusals are listed, not drawn)."""
    placed = [r for r in results if r.outcome == "placed"]
    placed.sort(key=lambda r: (r.right_card, -(r.error_mm if r.error_mm is not None else 1e9)))
    return placed[:WORST_SHOWN]


def _draw(loop, shown, report: Path) -> Optional[Path]:
    """The frames after the move, side by side: the true target (green cross) and where the card landed."""
    import cv2
    import numpy as np

    tiles = []
    for r in shown:
        if r.frame_bgr is None:
            continue
        img = r.frame_bgr.copy()
        target_px = loop.world.camera.table_to_image(loop._true_table(r.trial.end_board))[0]
        u, v = (int(round(x)) for x in target_px)
        cv2.drawMarker(img, (u, v), (0, 200, 0), cv2.MARKER_CROSS, 40, 3)
        text = f"#{r.trial.index} {r.picked or '-'} -> {r.error_mm:.1f} mm" if r.error_mm is not None else f"#{r.trial.index}"
        cv2.putText(img, text, (20, 50), cv2.FONT_HERSHEY_SIMPLEX, 1.4, (0, 0, 255), 3)
        tiles.append(cv2.resize(img, (640, 360), interpolation=cv2.INTER_AREA))
    if not tiles:
        return None
    while len(tiles) % 2:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.vstack([np.hstack(tiles[i:i + 2]) for i in range(0, len(tiles), 2)])
    path = report.with_suffix(".jpg")
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), grid, [cv2.IMWRITE_JPEG_QUALITY, 80])
    return path


def _write_report(path: Path, summary, results, shown, image, trials, seed, blocks_path, weights, setup_s, wall_s) -> None:
    import platform

    import torch

    s = summary
    lines = ["# Closed loop in simulation", "",
             f"Command: `cardbot bench closed-loop --trials {trials} --seed {seed}"
             + (f" --weights {weights}" if weights else "") + f" --report {path}`", "",
             f"Machine: {platform.machine()}, {__import__('os').cpu_count()} CPUs, torch {torch.__version__}, "
             f"Python {platform.python_version()}. Set-up (world, simulated walkthrough, model) {setup_s:.1f} s; "
             f"whole run {wall_s:.0f} s.", "",
             "Each trial: a deal of 2-6 cards on the virtual table (the moved card and its target inside the "
             "calibrated task area), one instruction with an exact answer (held-out card-language phrasings"
             + (f"; a quarter Blocks human sentences from `{blocks_path.name}` read as cards, each on its own "
                "world shifted by whole pitches to put its move in the task area" if blocks_path
                and "blocks" in s.by_source else "")
             + (f"; Blocks human sentences from `{blocks_path.name}` were offered for a quarter of the trials, but "
                "no sentence's move (with every card it names in view, and no place on the board itself) fits "
                "the task area however its world is shifted, so held-out card phrasings stood in"
                if blocks_path and "blocks" not in s.by_source else "")
             + "), `say` with the simulated Dobot over the pty, and the true position the card ended at. One "
             "trial in ten names a card that is not on the table or that two cards fit: it must be refused, and "
             "is not counted in the rates.", "",
             "| measure | value | target |", "|---|---|---|",
             f"| trials | {s.trials} | 500 |",
             f"| right card picked | {s.pick_rate:.1%} | >= 99 % |",
             f"| placed within 10 mm | {s.place_within_10mm:.1%} | >= 97 % |",
             f"| median placement error | {'-' if s.median_error_mm is None else f'{s.median_error_mm:.2f} mm'} | <= 3 mm |",
             f"| refusals of instructions that could be done | {s.refusals} | 0 (each is unjustified) |",
             f"| cards moved wrongly (the wrong card, or more than 10 mm off) | {s.moved_wrongly} | 0 |",
             f"| impossible instructions refused | {s.impossible_refused} / {s.impossible} | all |",
             f"| ... refused for the right reason (card not there, or several fit) | {s.impossible_refused_rightly} "
             f"/ {s.impossible} | all |",
             f"| faults | {s.faults} | 0 |", "",
             "By source: " + "; ".join(f"{k}: {v['trials']} trials, right card {v['right_card']}, within 10 mm "
                                      f"{v['within_10mm']}, refused {v['refused']}" for k, v in s.by_source.items()), "",
             "By what the instruction asks (rel: beside an anchor card; between: between two cards; place: a "
             "place on the table; self: a step from where the card is; blocks: a Blocks sentence):", "",
             "| kind | trials | right card | within 10 mm | refused |", "|---|---|---|---|---|",
             *(f"| {k} | {v['trials']} | {v['right_card']} | {v['within_10mm']} | {v['refused']} |"
               for k, v in sorted(s.by_kind.items(), key=lambda kv: -kv[1]["trials"])), "",
             "Unjustified refusals by the check that refused: "
             + ("; ".join(f"{k} {n}" for k, n in s.refusal_kinds.items()) or "none"), ""]
    refused = [r for r in results if r.outcome in ("refused", "fault") and not r.trial.impossible]
    if refused:
        lines += ["## Refusals and faults of instructions that could be done (first 30)", "",
                  "| # | instruction | card | said |", "|---|---|---|---|"]
        for r in refused[:30]:
            why = (r.refusal or r.fault or "").replace("|", "/")
            lines.append(f"| {r.trial.index} | {r.trial.instruction} | {r.trial.moved} | {why} |")
        lines.append("")
    wrongly_done = [r for r in results if r.trial.impossible and r.outcome != "refused"]
    lines += [f"Impossible instructions carried out anyway: {len(wrongly_done)}"
              + "".join(f"; #{r.trial.index} {r.trial.instruction!r} ({r.trial.impossible})" for r in wrongly_done[:5]), ""]
    if shown:
        lines += ["## Worst placed cases", "", "| # | instruction | card | picked | error mm |", "|---|---|---|---|---|"]
        for r in shown:
            lines.append(f"| {r.trial.index} | {r.trial.instruction} | {r.trial.moved} | {r.picked} | "
                         f"{'-' if r.error_mm is None else f'{r.error_mm:.1f}'} |")
        if image is not None:
            lines += ["", f"![worst cases]({image.name})", "",
                      "Green cross: the true target; the label: trial, card picked, error."]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def register(app: typer.Typer) -> None:
    app.add_typer(bench_app, name="bench")
