"""Table I of the paper, reproduced: every model trained (or loaded) and scored on Blocks and on
the synthetic dataset, cardbot's MSE and TA beside the paper's.

python benchmarks/table1.py [--smoke] [--device cpu|cuda] [--models a,b] [--retrain]
    [--synthetic-dir DIR] [--blocks-dir DIR] [--weights-dir DIR] [--out FILE]
-> benchmarks/results/table1.md (and table1.json beside it)

Full mode trains each model within BUDGET_S[dataset][model] seconds of wall clock (and at most
MAX_EPOCHS epochs; RECIPE holds a row's own settings), keeping the best epoch on the validation
split (synthetic dev; Blocks: every 10th training world). Per-model budgets (seconds, one thread
on the shared 2-core CPU) are in BUDGET_S below. Two Lang-UNet rows are shipped and loaded
rather than retrained: synthetic (weights/synthetic-lang-unet.pt, 5300 s, then 2160 s of
fine-tuning with mirror augmentation: weights/SYNTHETIC.md; --retrain runs only the first stage,
RECIPE) and Blocks (weights/blocks-lang-unet.pt, the assistant's own Blocks model, scored with
the paper's plain tokenisation: weights/README.md). The rest add up to about 1.6 h.
Where a row is found: --weights-dir/<dataset>-<model>.pt (written by an earlier run), else
weights/<dataset>-<model>.pt (shipped; --no-shipped to skip), else it is trained. Every epoch
writes the row's checkpoint and a .resume state beside it, so a run cut off by the end of a
session resumes that row on the next run (its budget counts the seconds already spent); the
.resume file is removed when the row is complete. --retrain trains every row again.
Scores: synthetic test (8,416); Blocks dev (the project
keeps the Blocks test file away from development; --blocks-split test where a copy exists).
--smoke: a 200-instruction synthetic set, 32 training and 32 scored examples per dataset, one
epoch per model: it checks that every row runs, not how good it is (the tests run it).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import re
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from cardbot.model.baselines import MODELS, TITLES  # noqa: E402
from cardbot.model.baselines import train as T  # noqa: E402
from cardbot.model.baselines.data import encode, load_split  # noqa: E402
from cardbot.model.checkpoint import is_lang_unet_checkpoint  # noqa: E402

# The paper's Table I: (start MSE, start TA %, end MSE, end TA %) on Blocks; (start MSE, start TA %) synthetic
PAPER_BLOCKS = {"center": (0.3130, 1.28, 0.3130, 1.28), "random": (1.4379, 0.28, 1.0118, 0.14),
                "lstm": (1.1752, 0.28, 0.3026, 1.70), "lstm-cnn": (0.8501, 0.00, 0.3154, 0.14),
                "lstm-cnn-sa": (1.0789, 0.00, 0.3706, 4.40), "lstm-unet": (0.1502, 26.24, 0.1436, 23.55),
                "rnn-noattn-noground": (0.0067, 96.88, 0.0392, 54.33),
                "lstm-attn-noground": (0.0084, 98.51, 0.0306, 66.85), "lang-fcnet": (0.0109, 97.73, 0.0713, 61.56),
                "lang-unet": (0.0097, 97.00, 0.0491, 60.07)}
PAPER_SYNTHETIC = {"center": (0.6018, 0.02), "random": (1.2539, 0.25), "lstm": (0.1694, 2.82),
                   "lstm-cnn": (0.0302, 28.92), "lstm-cnn-sa": (0.0125, 44.89), "lstm-unet": (0.0496, 14.50),
                   "rnn-noattn-noground": (0.0619, 2.89), "lstm-attn-noground": (0.0849, 9.49),
                   "lang-fcnet": (0.0145, 59.88), "lang-unet": (0.0031, 95.99)}
# wall-clock seconds per model (one CPU thread on the 2-core development machine)
BUDGET_S = {
    "synthetic": {"lstm": 300, "lstm-cnn": 600, "lstm-cnn-sa": 600, "lstm-unet": 900, "rnn-noattn-noground": 120,
                  "lstm-attn-noground": 300, "lang-fcnet": 600, "lang-unet": 5300},
    "blocks": {"lstm": 120, "lstm-cnn": 300, "lstm-cnn-sa": 300, "lstm-unet": 600, "rnn-noattn-noground": 60,
               "lstm-attn-noground": 200, "lang-fcnet": 900, "lang-unet": 1200},
}
# epochs at most per row; the budgets bind first for all but Lang-FCNet on Blocks, which needs about
# 100 epochs of 5-20 s (its start TA stalls near 94 % until one block's kind is learned)
MAX_EPOCHS = {"synthetic": 30, "blocks": 200}
# a row's own recipe where it differs from the defaults (the shipped weights' card gives why)
RECIPE = {("synthetic", "lang-unet"): {"epochs": 40, "lr_schedule": "cosine", "max_val": 100_000}}
SHIPPED_DIR = ROOT / "weights"  # weights/<dataset>-<model>.pt, loaded when --weights-dir has none
SMOKE_N = 32


def run_cell(name: str, dataset: str, data_dir: Path, eval_split: str, args, weights_dir: Path) -> dict:
    """Load the row's checkpoint (--weights-dir, else the one shipped in weights/), finish a row
    whose training was cut off (its .resume state is still there), or train it from scratch."""
    path = weights_dir / f"{dataset}-{name}.pt"
    shipped = SHIPPED_DIR / f"{dataset}-{name}.pt"
    smoke = args.smoke
    settings = T.TrainSettings(epochs=args.max_epochs or (1 if smoke else MAX_EPOCHS[dataset]),
                               max_seconds=float("inf") if smoke else BUDGET_S[dataset].get(name, 0) * args.budget_scale,
                               max_train=SMOKE_N if smoke else 0, max_val=SMOKE_N if smoke else 2000,
                               batch_size=16 if smoke else 64, device=args.device, threads=args.threads)
    if not smoke:
        settings = dataclasses.replace(settings, **RECIPE.get((dataset, name), {}))
        if args.max_epochs:
            settings = dataclasses.replace(settings, epochs=args.max_epochs)
    resume = path.is_file() and T.resume_path(path).is_file()
    if resume and not args.retrain:
        done = T.resume_progress(path)
        if done["epochs_started"] >= settings.epochs or done["seconds"] >= settings.max_seconds:
            T.resume_path(path).unlink()  # cut off after its last epoch: complete as it is
            resume = False
    if args.retrain:
        resume = False
    elif not resume and not path.is_file() and not smoke and args.shipped and shipped.is_file():
        path = shipped
        if is_lang_unet_checkpoint(shipped):  # weights/blocks-lang-unet.pt: the assistant's own Blocks model
            # (weights/README.md), not a baseline checkpoint: the Blocks Lang-UNet row is it
            return _project_model_cell(name, dataset, shipped, data_dir, eval_split)
    if path.is_file() and not resume and not args.retrain:
        model, vocab, meta = T.load(path)
        model.to(args.device)
        info = {"epochs": meta["epochs"], "seconds": meta["seconds"], "loaded": str(path)}
    else:
        trainable = getattr(T.build(name, _probe_spec(dataset)), "trainable", True)
        r = T.train(name, dataset, data_dir, settings, log=lambda m: print("  " + m, flush=True),
                    out=path if trainable else None, resume=resume)
        model, vocab = r.model, r.vocab
        if trainable:
            T.save(r, name, dataset, path, settings)
            T.resume_path(path).unlink(missing_ok=True)  # the row is complete: the next run loads it
        info = {"epochs": r.epochs, "seconds": r.seconds, "loaded": None, "resumed": resume}
    examples = load_split(dataset, data_dir, eval_split)
    if smoke:
        examples = examples[:SMOKE_N]
    data, _ = encode(examples, vocab, model.spec.n_identities)
    metrics = T.evaluate(model, data, args.device)
    by_template = (T.evaluate_by_group(model, data, [e.source.split(":")[0] for e in examples], args.device)
                   if dataset == "synthetic" else None)
    budget = None if smoke or not getattr(model, "trainable", True) else BUDGET_S[dataset].get(name)
    return {"model": name, "dataset": dataset, "eval_split": eval_split, "metrics": metrics,
            "budget_s": budget, "start_by_template": by_template, **info}


def _project_model_cell(name: str, dataset: str, path: Path, data_dir: Path, eval_split: str) -> dict:
    """Score the shipped project model as the paper scores it (plain tokenisation, no typo repair)."""
    from cardbot.data.blocks import split_path
    from cardbot.evaluate import blocks_examples_for, evaluate_examples, metrics_json
    from cardbot.model.checkpoint import load_model

    loaded = load_model(path)
    examples = blocks_examples_for(loaded, split_path(data_dir, eval_split))
    metrics = metrics_json(evaluate_examples(loaded.model, loaded.vocab, examples, repair=False)[0])
    return {"model": name, "dataset": dataset, "eval_split": eval_split, "metrics": metrics, "budget_s": None,
            "start_by_template": None, "epochs": float(loaded.meta.get("epoch", 0)),
            "seconds": float(loaded.meta.get("train_seconds", 0.0)), "loaded": str(path)}


def _probe_spec(dataset: str):
    """A spec only to ask whether a model trains at all (Center and Random do not)."""
    from cardbot.language import Vocabulary
    from cardbot.model.baselines.data import spec_for

    return spec_for(dataset, Vocabulary(("<pad>", "<unk>", "a")))


def _pct(v: float) -> str:
    return f"{100 * v:.2f}"


def _merged(path: Path, new: list[dict], mode: str, seconds: float) -> tuple[list[dict], float, list[str]]:
    """The cells of an earlier run (path, its .json) with the re-run ones in their places, the
    seconds of both, and the earlier commands (from the .json, or the markdown of older runs)."""
    if not path.is_file():
        raise SystemExit(f"--update: {path} not found; run the whole table first")
    old = json.loads(path.read_text(encoding="utf-8"))
    if old.get("mode") != mode:
        raise SystemExit(f"--update: {path} is a {old.get('mode')} run, this is {mode}")
    fresh = {(c["dataset"], c["model"]): c for c in new}
    cells = [fresh.pop((c["dataset"], c["model"]), c) for c in old["cells"]]
    commands, total = old.get("commands"), old.get("total_s")
    md = path.with_suffix(".md")
    text = md.read_text(encoding="utf-8") if md.is_file() else ""
    if commands is None:  # written before the .json kept them
        commands = re.findall(r"^Command: `(.*)`$", text, re.M)[:1]
    if total is None:
        found = re.search(r"Total (\d+) s\.", text)
        total = float(found.group(1)) if found else 0.0
    return cells + list(fresh.values()), float(total) + seconds, list(commands)


def markdown(cells: list[dict], args, hardware: str, total_s: float, commands: list[str]) -> str:
    by = {(c["dataset"], c["model"]): c for c in cells}
    lines = ["# Table I: cardbot vs the paper", "",
             f"Mode: {'SMOKE (tiny data, 1 epoch: checks that every row runs; the numbers mean nothing)' if args.smoke else 'full'}. "
             f"Hardware: {hardware}. Total {total_s:.0f} s.", "",
             "Each cell: cardbot / paper. TA in %, tol = 0.05 in x and y; MSE in board units squared. "
             f"Blocks scored on its {args.blocks_split} split, synthetic on test. "
             "Image encoders (LSTM+CNN, LSTM+CNN+SA, LSTM+UNet) are trained from scratch on a rendered "
             "top-down image (no ImageNet ResNet weights can be downloaded here).", "",
             "| Model | Blocks start MSE | Blocks start TA | Blocks end MSE | Blocks end TA | Synthetic start MSE | Synthetic start TA |",
             "|---|---|---|---|---|---|---|"]
    for name in MODELS:
        if not any((d, name) in by for d in ("blocks", "synthetic")):
            continue
        row = [TITLES[name]]
        b, pb = by.get(("blocks", name)), PAPER_BLOCKS[name]
        if b:
            s, e = b["metrics"]["start"], b["metrics"]["end"]
            row += [f"{s['mse']:.4f} / {pb[0]:.4f}", f"{_pct(s['ta'])} / {pb[1]:.2f}",
                    f"{e['mse']:.4f} / {pb[2]:.4f}", f"{_pct(e['ta'])} / {pb[3]:.2f}"]
        else:
            row += [f"- / {pb[0]:.4f}", f"- / {pb[1]:.2f}", f"- / {pb[2]:.4f}", f"- / {pb[3]:.2f}"]
        sy, ps = by.get(("synthetic", name)), PAPER_SYNTHETIC[name]
        if sy:
            s = sy["metrics"]["start"]
            row += [f"{s['mse']:.4f} / {ps[0]:.4f}", f"{_pct(s['ta'])} / {ps[1]:.2f}"]
        else:
            row += [f"- / {ps[0]:.4f}", f"- / {ps[1]:.2f}"]
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "## The paper's findings, checked on these numbers", ""] + findings(by)
    lines += ["", "## Training", "", "| Model | Dataset | Epochs | Time (s) | Budget (s) | Source |", "|---|---|---|---|---|---|"]
    for c in cells:
        src = (f"loaded {Path(c['loaded']).name}" if c["loaded"] else "no training" if c["seconds"] == 0
               else "trained (resumed)" if c.get("resumed") else "trained")
        lines.append(f"| {TITLES[c['model']]} | {c['dataset']} | {c['epochs']:.2f} | {c['seconds']:.0f} | "
                     f"{c['budget_s'] if c['budget_s'] is not None else '-'} | {src} |")
    if len(commands) == 1:
        lines += ["", f"Command: `{commands[0]}`", ""]
    else:  # --update: later commands re-ran some rows of the earlier ones
        lines += ["", "Commands, each re-running some rows of the table before it: "
                  + "; then ".join(f"`{c}`" for c in commands), ""]
    return "\n".join(lines)


def findings(by: dict) -> list[str]:
    """The paper's three claims about Table I, each stated with the cells it rests on (or why it
    cannot be checked here)."""
    def ta(dataset: str, name: str, point: str = "start"):
        cell = by.get((dataset, name))
        m = cell["metrics"][point] if cell else None
        return None if m is None else 100 * m["ta"]

    def claim(text: str, a, b, a_name: str, b_name: str, factor: float = 1.0) -> str:
        if a is None or b is None:
            return f"- {text}: not checked ({a_name} or {b_name} missing from this run)."
        verdict = "holds" if a > factor * b else "does not hold"
        return f"- {text}: {verdict} ({a_name} {a:.2f} % vs {b_name} {b:.2f} %)."

    ground = [v for v in (ta("synthetic", "rnn-noattn-noground"), ta("synthetic", "lstm-attn-noground")) if v is not None]
    return [claim("Grid beats list on synthetic (start TA)", ta("synthetic", "lang-unet"), ta("synthetic", "lang-fcnet"),
                  "Lang-UNet", "Lang-FCNet"),
            claim("The ungrounded models fail on synthetic (Lang-UNet more than twice the best of them)",
                  ta("synthetic", "lang-unet"), max(ground) if ground else None, "Lang-UNet", "best NoGround", 2.0),
            claim("Attention helps on Blocks end TA", ta("blocks", "lstm-attn-noground", "end"),
                  ta("blocks", "rnn-noattn-noground", "end"), "LSTM-Attn-NoGround", "RNN-NoAttn-NoGround")]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="tiny data, one epoch per model")
    ap.add_argument("--device", default="cpu", help="cpu or cuda")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--models", default=",".join(MODELS), help="comma-separated model names")
    ap.add_argument("--datasets", default="blocks,synthetic")
    ap.add_argument("--synthetic-dir", type=Path, help="a `cardbot data synthetic` folder (default: generated)")
    ap.add_argument("--blocks-dir", type=Path, help="folder of the Blocks files (default: ../shared/data/blocks)")
    ap.add_argument("--blocks-split", default="dev")
    ap.add_argument("--weights-dir", type=Path, help="checkpoints to load or write (default: CARDBOT_HOME/table1)")
    ap.add_argument("--retrain", action="store_true", help="train even where a checkpoint exists")
    ap.add_argument("--max-epochs", type=int, default=0, help="epochs per row (default: MAX_EPOCHS, or RECIPE; smoke: 1)")
    ap.add_argument("--no-shipped", dest="shipped", action="store_false",
                    help="do not load weights/<dataset>-<model>.pt for rows missing from --weights-dir")
    ap.add_argument("--budget-scale", type=float, default=1.0, help="multiply every budget (e.g. 0.1 for a quick look)")
    ap.add_argument("--out", type=Path, help="markdown file (default: benchmarks/results/table1.md, smoke: table1-smoke.md)")
    ap.add_argument("--update", action="store_true",
                    help="re-run only the rows asked for (--models, --datasets) and keep every other cell of the "
                         "existing OUT's .json (e.g. after a shipped model changed)")
    args = ap.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device here")
    torch.set_num_threads(args.threads)
    from cardbot.data.blocks import default_blocks_dir
    from cardbot.data.synthetic import write_dataset
    from cardbot.paths import data_dir

    models = [m for m in args.models.split(",") if m]
    for m in models:
        T.check_model_name(m)
    mode = "smoke" if args.smoke else "full"
    weights_dir = args.weights_dir or data_dir() / "table1" / mode
    out = args.out or ROOT / "benchmarks" / "results" / ("table1-smoke.md" if args.smoke else "table1.md")
    tmp = tempfile.TemporaryDirectory()
    syn_dir = args.synthetic_dir
    if syn_dir is None:
        syn_dir = Path(tmp.name) / "synthetic" if args.smoke else data_dir() / "synthetic-seed0"
        if not (syn_dir / "test.jsonl").is_file():
            print(f"generating the synthetic dataset in {syn_dir}", flush=True)
            write_dataset(syn_dir, 200 if args.smoke else 42097, seed=0)
    blocks_dir = args.blocks_dir or default_blocks_dir()
    t0 = time.perf_counter()
    cells = []
    for dataset in args.datasets.split(","):
        data_dir_ = syn_dir if dataset == "synthetic" else blocks_dir
        split = "test" if dataset == "synthetic" else args.blocks_split
        for name in models:
            print(f"{name} on {dataset}", flush=True)
            cells.append(run_cell(name, dataset, data_dir_, split, args, weights_dir))
    hardware = (f"{platform.machine()} {platform.processor() or 'CPU'}, {torch.get_num_threads()} torch thread(s)"
                if args.device == "cpu" else torch.cuda.get_device_name(0)) + f", torch {torch.__version__}"
    total_s = time.perf_counter() - t0
    commands = ["python benchmarks/table1.py " + " ".join(sys.argv[1:] if argv is None else argv)]
    if args.update:
        cells, total_s, before = _merged(out.with_suffix(".json"), cells, mode, total_s)
        commands = before + commands
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(markdown(cells, args, hardware, total_s, commands), encoding="utf-8")
    out.with_suffix(".json").write_text(json.dumps({"mode": mode, "hardware": hardware, "cells": cells,
                                                    "total_s": round(total_s, 1), "commands": commands}, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {out}")
    tmp.cleanup()


if __name__ == "__main__":
    main()
