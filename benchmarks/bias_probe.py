"""The paper's bias probe (Section V-E): 20 simple dev instructions ("Move block 4 above block
5"); score them, then replace both block numbers by random other blocks (labels follow: start =
the new block, end = the new anchor + the same offset) and score again.

A renumbering is kept only if it is a fair question: the target is on the board and free (no
other block within a block length), and the new anchor stands on the board's 1/6 lattice, as
every anchor in the corpus does (all corpus end labels lie on that lattice).

python benchmarks/bias_probe.py [--weights PATH] [--draws 5]  -> benchmarks/results/bias_probe.md
"""

from __future__ import annotations

import argparse
import random
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from cardbot.data.blocks import default_blocks_dir, load_blocks, split_path  # noqa: E402
from cardbot.evaluate import TOLERANCE  # noqa: E402
from cardbot.model.checkpoint import load_model  # noqa: E402
from cardbot.model.predict import predict  # noqa: E402

SIMPLE = re.compile(
    r"^(?P<verb>move|place|put|slide) block (?P<a>\d+) (?P<rel>(?:directly |just )?(?:above|below|to the left of"
    r"|to the right of|left of|right of)) block (?P<b>\d+)(?P<tail>\W*)$", re.IGNORECASE)


def simple_examples(dev, n: int = 20):
    """The first n dev sentences of the simple form whose end is the anchor + one pitch."""
    chosen = []
    for ex in dev:
        m = SIMPLE.match(ex.instruction.strip())
        if not m:
            continue
        a, b = int(m["a"]), int(m["b"])
        if not (1 <= a <= 20 and 1 <= b <= 20) or ex.objects[a - 1].position_board != ex.start_board:
            continue
        offset = tuple(e - p for e, p in zip(ex.end_board, ex.objects[b - 1].position_board))
        if abs(round(offset[0] * 6)) + abs(round(offset[1] * 6)) != 1:
            continue
        chosen.append((ex, m, offset))
        if len(chosen) == n:
            break
    return chosen


def _fair(ex, a: int, b: int, offset) -> bool:
    anchor = ex.objects[b - 1].position_board
    end = (anchor[0] + offset[0], anchor[1] + offset[1])
    on_lattice = all(abs(v * 6 - round(v * 6)) < 0.02 for v in anchor)
    on_board = all(-1.0 <= v <= 1.0 for v in end)
    free = all(max(abs(o.position_board[0] - end[0]), abs(o.position_board[1] - end[1])) >= 0.1524
               for k, o in enumerate(ex.objects) if k != a - 1)
    return on_lattice and on_board and free


def correct(p, start, end) -> bool:
    return all(abs(u - v) < TOLERANCE for u, v in zip(p.start_board + p.end_board, start + end))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", type=Path, default=ROOT / "weights" / "blocks-lang-unet.pt")
    ap.add_argument("--draws", type=int, default=5, help="random renumberings per instruction")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "bias_probe.md")
    args = ap.parse_args()
    torch.set_num_threads(1)
    loaded = load_model(args.weights)
    dev = load_blocks(split_path(default_blocks_dir(), "dev"))
    chosen = simple_examples(dev)
    rng = random.Random(args.seed)
    orig_ok, rand_ok, rand_n, rows = 0, 0, 0, []
    for ex, m, offset in chosen:
        ok = correct(predict(loaded, ex.instruction, ex.objects), ex.start_board, ex.end_board)
        orig_ok += ok
        hits, draws = 0, 0
        others = [k for k in range(1, 21) if k not in (int(m["a"]), int(m["b"]))]
        pairs = [(a, b) for a in others for b in others if a != b and _fair(ex, a, b, offset)]
        for a, b in rng.sample(pairs, min(args.draws, len(pairs))):
            draws += 1
            text = f"{m['verb']} block {a} {m['rel']} block {b}{m['tail']}"
            start = ex.objects[a - 1].position_board
            anchor = ex.objects[b - 1].position_board
            end = (anchor[0] + offset[0], anchor[1] + offset[1])
            hits += correct(predict(loaded, text, ex.objects), start, end)
        rand_ok += hits
        rand_n += draws
        rows.append(f"| {ex.instruction} | {'yes' if ok else 'no'} | {hits}/{draws} |")
    lines = [
        "# Bias probe (paper Section V-E)",
        "",
        f"Command: `python benchmarks/bias_probe.py --draws {args.draws} --seed {args.seed}`; weights "
        f"`{args.weights.name}`; a prediction is right when start and end are both within "
        f"{TOLERANCE} in x and y.",
        "",
        f"- original instructions right: **{orig_ok}/{len(chosen)}**",
        f"- with random block numbers right: **{rand_ok}/{rand_n} = {rand_ok / max(rand_n, 1):.1%}** "
        f"(paper: Lang-UNet 19/20 -> 19/20, RNN-NoAttn-NoGround 19/20 -> 6/20)",
        "",
        "| instruction | right | right after renumbering |",
        "|---|---|---|",
        *rows,
        "",
    ]
    out = args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
