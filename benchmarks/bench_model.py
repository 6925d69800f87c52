"""Inference of the shipped Lang-UNet on this CPU: latency of one instruction (one 20-block scene,
tokenise + rasterise + forward) and throughput of batches of 64 (forward only, inputs made once).

python benchmarks/bench_model.py [--quick] [--weights PATH] [--threads N] [--rounds R] [--out PATH]
  -> benchmarks/results/model.md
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
    ap.add_argument("--threads", type=int, default=max(1, min(2, os.cpu_count() or 1)),
                    help="torch threads (default: what the assistant uses, up to 2)")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=5, help="split the timed runs into rounds, each after a host probe")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "model.md")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    loaded = load_model(args.weights)
    dev = load_blocks(split_path(default_blocks_dir(), "dev"))
    n = 20 if args.quick else 300
    rounds = 1 if args.quick else args.rounds
    for ex in dev[:10]:  # warm-up
        predict(loaded, ex.instruction, ex.objects)
    times_ms, round_lines = [], []
    for r in range(rounds):  # rounds apart in time, each after a probe of how fast the shared CPU is now
        probe = host_speed()
        part = []
        for i in range(r * n // rounds, (r + 1) * n // rounds):
            ex = dev[i % len(dev)]
            t0 = time.perf_counter()
            predict(loaded, ex.instruction, ex.objects)  # tokenise + rasterise + forward
            part.append((time.perf_counter() - t0) * 1000)
        times_ms += part
        round_lines.append(f"  - round {r + 1}: host probe {probe:.0f} matmuls/s, median {statistics.median(part):.2f} ms")
    times_ms.sort()
    med, p90 = statistics.median(times_ms), times_ms[int(0.9 * (n - 1))]
    batch_ms = _batch_ms(loaded, dev, args.batch, 3 if args.quick else 20)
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
        f"- by round ({rounds} of {n // rounds} runs; the probe: 200x200 numpy matrix products per second, over 0.5 s; "
        "so a lower count means a busier host):",
        *round_lines,
        f"- batch of {args.batch} (forward only): median **{batch_ms:.1f} ms** per batch, "
        f"{batch_ms / args.batch:.2f} ms per instruction, {1000 * args.batch / batch_ms:.0f} instructions/s",
        "",
    ]
    out = args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    print("\n".join(lines))


def host_speed(seconds: float = 0.5) -> float:
    """200x200 float64 numpy matrix products per second now: this host's CPU is shared, and its
    speed moved by a third from one second to the next in session 16."""
    import numpy as np

    a = np.random.default_rng(0).random((200, 200))
    count, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a @ a
        count += 1
    return count / (time.perf_counter() - t0)


@torch.no_grad()
def _batch_ms(loaded, dev, batch: int, runs: int) -> float:
    """Median ms of one forward pass over `batch` dev instructions (padded tokens, rasterised scenes)."""
    from cardbot.language import tokenize
    from cardbot.model.grid import rasterise, scene_tensors

    exs = [dev[i % len(dev)] for i in range(batch)]
    ids = [loaded.vocab.encode([t.text for t in tokenize(e.instruction)] or ["<unk>"])[0] for e in exs]
    t_max = max(len(i) for i in ids)
    tokens = torch.zeros(batch, t_max, dtype=torch.long)  # (B, T), 0 = padding
    for k, i in enumerate(ids):
        tokens[k, :len(i)] = torch.tensor(i)
    mask = tokens != 0  # (B, T)
    model = loaded.model
    x, s, f = rasterise(model.config.grid(), scene_tensors([list(e.objects) for e in exs], model.config.n_identities))
    model(tokens, mask, x, s, f)  # warm-up
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        model(tokens, mask, x, s, f)
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


if __name__ == "__main__":
    main()
