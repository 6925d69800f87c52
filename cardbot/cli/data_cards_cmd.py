"""`cardbot data cards`: write the cards-world corpus (train, dev, held-out, refusals)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..errors import BadInput
from .common import err, out


def add_to(data_app: typer.Typer) -> None:
    """Add the `cards` command to the `data` sub-app."""

    @data_app.command("cards")
    def cards(
        out_dir: Annotated[Path, typer.Option(
            "--out", help="Folder for train/dev/heldout(-val, -test)/refusals .jsonl and manifest.json.")],
        seed: Annotated[int, typer.Option("--seed", help="Seed; the same seed and size give the same files.")] = 0,
        size: Annotated[int, typer.Option(
            "--size", help="Training instructions; dev and held-out get size/20 each, refusals size/40.")] = 40000,
        check: Annotated[bool, typer.Option(
            "--check/--no-check", help="Re-derive every label with the rule-based solver; report agreement.")] = False,
        blocks: Annotated[Optional[list[Path]], typer.Option(
            "--blocks", help="A Blocks .json.gz file (train or dev) to read as card sentences; repeatable.")] = None,
    ) -> None:
        """Generate cards-world scenes and instructions with exact start/end labels."""
        from ..data.cards_corpus import CorpusSizes, write_corpus

        if size < 1:
            raise BadInput(f"--size must be at least 1, got {size}")
        if out_dir.exists() and not out_dir.is_dir():
            raise BadInput(f"--out {out_dir} is a file; give a folder")
        sizes = CorpusSizes.from_train(size)
        err.print(f"writing {sizes.train} train, {sizes.dev} dev, {sizes.heldout} held-out and "
                  f"{sizes.refusals} refusal instructions to {out_dir} (seed {seed})")
        manifest = write_corpus(out_dir, seed, sizes)
        for split, n in manifest["counts"].items():
            out.print(f"{split:12s} {n:6d}  {out_dir / (split + '.jsonl')}")
        out.print(f"{manifest['seconds']:.1f} s ({manifest['cpu_seconds']:.1f} s CPU); "
                  f"{len(manifest['heldout_phrasings'])} of {manifest['n_phrasings']} "
                  "phrasings held out (listed in manifest.json)")
        for path in blocks or []:
            _blocks(path, out_dir, seed)
        if check:
            _check(out_dir)


def _blocks(path: Path, out_dir: Path, seed: int) -> None:
    from ..data.cards_blocks import blocks_as_cards
    from ..data.scenes import write_scenes

    records, n_read = blocks_as_cards(path, seed)
    name = "blocks-cards-" + path.name.split(".")[0] + ".jsonl"
    write_scenes(out_dir / name, records)
    out.print(f"{'blocks':12s} {len(records):6d}  {out_dir / name}  (of {n_read} sentences: the rest name a "
              "block outside 2..10, so their labels would not carry over)")


def _check(out_dir: Path) -> None:
    from ..data.cards_solver import analyse
    from ..data.scenes import read_scenes

    for split in ("train", "dev", "heldout", "refusals"):
        records = read_scenes(out_dir / f"{split}.jsonl")
        agree = 0
        for r in records:
            a = analyse(r.instruction, r.cards)
            if r.refuse is not None:
                agree += a.answer is None
            elif a.answer is not None and _close(a.answer.start, r.start_board) and (
                    a.answer.end is None if r.end_board is None else
                    a.answer.end is not None and _close(a.answer.end, r.end_board)):
                agree += 1
        out.print(f"solver agrees on {agree}/{len(records)} {split} labels")
    for path in sorted(out_dir.glob("blocks-cards-*.jsonl")):  # human sentences: the solver is a weak reader
        records = read_scenes(path)
        answers = [(analyse(r.instruction, r.cards).answer, r) for r in records]
        given = [(a, r) for a, r in answers if a is not None]
        right = sum(_close(a.start, r.start_board, 0.05) and a.end is not None and _close(a.end, r.end_board, 0.05)
                    for a, r in given)
        out.print(f"solver answers {len(given)}/{len(records)} of {path.name}, {right} of them within 0.05")


def _close(p, q, tol: float = 1e-6) -> bool:
    return abs(p[0] - q[0]) <= tol and abs(p[1] - q[1]) <= tol
