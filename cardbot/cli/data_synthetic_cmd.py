"""`cardbot data synthetic`: write the diagnostic synthetic dataset (paper Section V-A)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import err, out


def add_to(data_app: typer.Typer) -> None:
    """Add the `synthetic` command to the `data` sub-app."""

    @data_app.command("synthetic")
    def synthetic(
        out_dir: Annotated[Path, typer.Option("--out", help="Folder for train/dev/test.jsonl and manifest.json.")],
        seed: Annotated[int, typer.Option("--seed", help="Seed; the same seed and size give the same files.")] = 0,
        size: Annotated[int, typer.Option(
            "--size", help="Instructions in all; split like the paper's 29465 / 4216 / 8416.")] = 42097,
    ) -> None:
        """Fruit-and-vegetable scenes with one checked instruction each (start label only)."""
        from ..data.synthetic import split_sizes, write_dataset

        n_train, n_dev, n_test = split_sizes(size)
        err.print(f"writing {n_train} train, {n_dev} dev and {n_test} test instructions to {out_dir} (seed {seed})")
        manifest = write_dataset(out_dir, size, seed)
        for split, n in manifest["counts"].items():
            out.print(f"{split:6s} {n:6d}  {out_dir / (split + '.jsonl')}")
        resampled = ", ".join(f"{v} {k}" for k, v in sorted(manifest["resampled"].items())) or "none"
        out.print(f"{manifest['seconds']:.1f} s ({manifest['cpu_seconds']:.1f} s CPU); resampled: {resampled}")
