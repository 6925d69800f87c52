"""Inference latency of the shipped Lang-UNet: one instruction, one 20-block scene, 1 thread.

python benchmarks/bench_model.py [--quick] [--weights PATH]  -> benchmarks/results/model.md
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from cardbot.data.blocks import default_blocks_dir, load_blocks, split_path  # noqa: E402
from cardbot.model.checkpoint import load_model  # noqa: E402
from cardbot.model.predict import predict  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="20 timed runs instead of 300")
    ap.add_argument("--weights", type=Path, default=ROOT / "weights" / "blocks-lang-unet.pt")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    loaded = load_model(args.weights)
    dev = load_blocks(split_path(default_blocks_dir(), "dev"))
    n = 20 if args.quick else 300
    for ex in dev[:10]:  # warm-up
        predict(loaded, ex.instruction, ex.objects)
    times_ms = []
    for i in range(n):
        ex = dev[i % len(dev)]
        t0 = time.perf_counter()
        predict(loaded, ex.instruction, ex.objects)  # tokenise + rasterise + forward
        times_ms.append((time.perf_counter() - t0) * 1000)
    times_ms.sort()
    med, p90 = statistics.median(times_ms), times_ms[int(0.9 * (n - 1))]
    params = sum(p.numel() for p in loaded.model.parameters())
    lines = [
        "# Lang-UNet inference latency",
        "",
        f"Command: `python benchmarks/bench_model.py{' --quick' if args.quick else ''}` ({n} timed runs, "
        f"{args.threads} torch thread(s), CPU shared with other jobs)",
        "",
        f"- weights: `{args.weights.relative_to(ROOT) if args.weights.is_relative_to(ROOT) else args.weights}`, "
        f"{params} parameters, grid {loaded.model.config.grid_width}x{loaded.model.config.grid_height}",
        f"- machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"load average at the end {os.getloadavg()[0]:.2f} (other jobs share the CPU)",
        f"- one instruction (tokenise + rasterise 20 blocks + forward): median **{med:.2f} ms**, "
        f"p90 {p90:.2f} ms, min {times_ms[0]:.2f} ms, max {times_ms[-1]:.2f} ms",
        f"- target: median <= 10 ms: {'met' if med <= 10 else 'NOT met'}",
        "",
    ]
    out = ROOT / "benchmarks" / "results" / "model.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
