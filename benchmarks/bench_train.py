"""Training throughput of Lang-UNet on this CPU: Blocks train instructions per second.

    python benchmarks/bench_train.py [--quick] [--threads 1,2] [--out benchmarks/results/train.md]

One epoch of the shipped recipe (`cardbot train blocks` defaults: augmentation on, batch 32,
one dev pass at the end of the epoch) on the Blocks train split, for each thread count; the time
includes the dev evaluation and the checkpoint writes, as a real epoch does. --quick: 256
instructions and a 64-instruction dev set.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def one_epoch(train, dev, threads: int) -> float:
    from cardbot.training.loop import TrainConfig, train as run_training

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_training(train, dev, Path(tmp) / "bench.pt", TrainConfig(epochs=1, threads=threads), progress=False)
        return time.perf_counter() - t0


def main() -> None:
    import torch

    from cardbot.data.blocks import default_blocks_dir, load_blocks, split_path

    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "train.md")
    args = ap.parse_args()
    blocks = default_blocks_dir()
    train = load_blocks(split_path(blocks, "train"))
    dev = load_blocks(split_path(blocks, "dev"))
    if args.quick:
        train, dev = train[:256], dev[:64]
    rows = []
    for threads in (int(t) for t in args.threads.split(",")):
        s = one_epoch(train, dev, threads)
        rows.append((threads, s, len(train) / s))
        print(f"{threads} thread(s): {s:.1f} s, {len(train) / s:.0f} instructions/s", flush=True)
    lines = ["# Training throughput", "",
             f"Command: `python benchmarks/bench_train.py{' --quick' if args.quick else ''} --threads {args.threads}`", "",
             f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, load average "
             f"{os.getloadavg()[0]:.1f} at the end. One epoch of {len(train)} Blocks train instructions "
             f"(+ a dev pass over {len(dev)}), the shipped recipe.", "",
             "| torch threads | epoch s | instructions / s |", "|---|---|---|"]
    lines += [f"| {t} | {s:.1f} | {r:.0f} |" for t, s, r in rows]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
