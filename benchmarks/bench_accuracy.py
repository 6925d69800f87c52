"""The model issues' accuracy tables from the shipped weights, with the paper's metrics.

    python benchmarks/bench_accuracy.py [--quick] [--out benchmarks/results/accuracy.md]

Rows: the Blocks model on the Blocks dev split (the test split is held back); the cards model
(weights/cardbot-lang-unet.pt, when shipped) on card-language sentences made only from held-out
phrasings (`cardbot data cards` held-out split, seed 0, new scenes) and on the Blocks dev split read
as cards; the synthetic Lang-UNet (weights/synthetic-lang-unet.pt, when shipped) on the synthetic
test split it is judged on. TA: |dx| and |dy| < 0.05 board units. --quick: 64 lines per row.
Then the cards model's TA by kind: how the card to move is described (start) and what the target
is (end), on the held-out phrasings and on dev (training phrasings, new scenes: seed 0's dev split).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

HELDOUT_N = 2000
PAPER = {"blocks": "Table I, Blocks test: Lang-UNet 97.00 % start / 60.07 % end TA; best rows 98.51 % start and "
                   "66.85 % end (LSTM-Attn-NoGround)",
         "synthetic": "Table I, synthetic test: Lang-UNet 95.99 % start TA (issue target >= 97 %)"}


def _fmt(m: dict | None) -> str:
    if m is None:
        return "-"
    return f"{100 * m['ta']:.2f} % (MSE {m['mse']:.4f})"


def main() -> None:
    import torch

    from cardbot.data.blocks import default_blocks_dir, split_path
    from cardbot.evaluate import blocks_examples_for, evaluate_examples, metrics_json, model_examples
    from cardbot.model.checkpoint import load_model
    from cardbot.paths import weights_dir

    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "accuracy.md")
    args = ap.parse_args()
    torch.set_num_threads(1)
    limit = 64 if args.quick else None
    dev_path = split_path(default_blocks_dir(), "dev")
    rows = []

    def row(name: str, weights: Path, data: str, examples) -> None:
        loaded = load_model(weights)
        examples = list(examples(loaded))[:limit]
        t0 = time.perf_counter()
        m, _ = evaluate_examples(loaded.model, loaded.vocab, examples)
        m = metrics_json(m)
        rows.append((name, weights.name, data, m["n"], _fmt(m["start"]), _fmt(m["end"]), time.perf_counter() - t0))

    blocks_w = weights_dir() / "blocks-lang-unet.pt"
    row("Blocks model", blocks_w, "Blocks dev", lambda ld: blocks_examples_for(ld, dev_path))
    cards_w = weights_dir() / "cardbot-lang-unet.pt"
    if cards_w.is_file():
        from cardbot.data.cards_corpus import make_records

        records = make_records(limit or HELDOUT_N, seed=0, split="heldout")
        row("cards model", cards_w, f"cards held-out phrasings ({len(records)} lines)",
            lambda ld: model_examples(ld, records)[0])
        row("cards model", cards_w, "Blocks dev, block read as card", lambda ld: blocks_examples_for(ld, dev_path))
        kinds = _by_kind(cards_w, {"held-out": records, "dev": make_records(limit or HELDOUT_N, seed=0, split="dev")})
    synth_w = weights_dir() / "synthetic-lang-unet.pt"
    if synth_w.is_file():
        rows.append(_synthetic_row(synth_w, limit))
    lines = ["# Model accuracy", "",
             f"Command: `python benchmarks/bench_accuracy.py{' --quick' if args.quick else ''}`", "",
             f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, 1 thread.", "",
             "Instructions are read as `cardbot say` reads them: a typo one edit from a known word is repaired "
             "(cardbot/language/spelling.py). `cardbot eval ... --no-repair` scores the paper's plain tokenisation.", "",
             "| model | weights | data | lines | start TA | end TA | s |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {a} | `{b}` | {c} | {d} | {e} | {f} | {g:.1f} |" for a, b, c, d, e, f, g in rows]
    if cards_w.is_file():
        lines += ["", "## Cards model by kind", "", "Start: how the card to move is described; end: the target's kind "
                  "(rel/x: beside a card described as x). TA % (lines).", ""] + kinds
    lines += ["", "Paper: " + PAPER["blocks"] + "; " + PAPER["synthetic"] + ". Issue targets: Blocks test start >= 98.6 %, end >= 67 %; cards "
              "held-out start >= 99 %, end >= 95 %; cards model on Blocks dev within 3 points of the Blocks model."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


def _by_kind(weights: Path, sets: dict) -> list[str]:
    """Markdown tables of start and end TA by kind, one column per set of card records."""
    from cardbot.evaluate import model_examples, ta_by_group
    from cardbot.model.checkpoint import load_model

    loaded = load_model(weights)
    tables: dict[str, dict[str, dict]] = {"start": {}, "end": {}}
    for name, records in sets.items():
        records = [r for r in records if r.refuse is None]
        examples = model_examples(loaded, records)[0]
        intents = [r.extra.get("intent", {}) for r in records]
        start_kind = [i.get("card", {}).get("kind", "?") for i in intents]
        end_kind = [i.get("target", {}).get("kind", "?") + ("/" + i["target"]["anchor"]["kind"]
                                                            if "anchor" in i.get("target", {}) else "") for i in intents]
        by_start, by_end = ta_by_group(loaded.model, loaded.vocab, examples, start_kind, end_kind)
        tables["start"][name], tables["end"][name] = by_start, by_end
    out: list[str] = []
    for side, per_set in tables.items():
        names = list(per_set)
        kinds = sorted({k for d in per_set.values() for k in d}, key=lambda k: -sum(d.get(k, (0, 0))[0] for d in per_set.values()))
        out += [f"| {side} kind | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        for k in kinds:
            cells = [f"{100 * r / n:.1f} ({n})" if n else "-" for n, r in (per_set[s].get(k, (0, 0)) for s in names)]
            out.append(f"| {k} | " + " | ".join(cells) + " |")
        out.append("")
    return out[:-1]


def _synthetic_row(weights: Path, limit: int | None) -> tuple:
    """The synthetic Lang-UNet on the test split of the seed-0 dataset it was trained with
    (`cardbot data synthetic --seed 0`, made here into a temporary folder: deterministic per seed);
    --quick makes a small set with another seed (123) instead: fresh scenes from the same generator."""
    import tempfile

    from cardbot.data.synthetic import PAPER_SPLIT, write_dataset
    from cardbot.model.baselines import train as T
    from cardbot.model.baselines.data import encode, load_split

    from cardbot.model.baselines import ModelSpec

    model, vocab, meta = T.load(weights)
    with tempfile.TemporaryDirectory() as tmp:
        write_dataset(Path(tmp), total=1500 if limit else sum(PAPER_SPLIT), seed=123 if limit else 0)
        examples = load_split("synthetic", Path(tmp), "test")[:limit]
    data, _ = encode(examples, vocab, ModelSpec.from_dict(meta["spec"]).n_identities)
    t0 = time.perf_counter()
    m = T.evaluate(model, data)
    what = "synthetic test split, " + ("seed 123 (a small fresh set)" if limit else "seed 0 (the split it is judged on)")
    return ("synthetic model", weights.name, what, len(examples), _fmt(m["start"]), "-", time.perf_counter() - t0)


if __name__ == "__main__":
    main()
