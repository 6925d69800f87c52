"""`cardbot train identifier`: train the card detector's corner-index classifier on renders."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..errors import BadInput
from .common import err, new_app, out


def add_to(train_app: typer.Typer) -> None:
    """Add the `identifier` command to an existing `cardbot train` sub-app."""

    @train_app.command("identifier")
    def identifier(
        out_path: Annotated[Path, typer.Option("--out", help="Where to write the weights (.pt).")] = Path(
            "weights/card-identifier.pt"),
        steps: Annotated[int, typer.Option(help="Optimiser steps (batches of 128 crops).")] = 4000,
        pool: Annotated[int, typer.Option(help="Synthetic crops kept in the training pool.")] = 40_000,
        styles: Annotated[int, typer.Option(help="Random deck styles to draw training faces from.")] = 28,
        synthetic: Annotated[int, typer.Option(help="Extra corners per card in system fonts (0 = none).")] = 16,
        lr: Annotated[float, typer.Option(help="Peak learning rate.")] = 2e-3,
        init: Annotated[Path | None, typer.Option(help="Start from these weights (fine-tune).")] = None,
        seed: Annotated[int, typer.Option(help="Seed of the decks, crops and initial weights.")] = 0,
        threads: Annotated[int, typer.Option(help="Torch threads (other work may share the cores).")] = 1,
        hard: Annotated[float, typer.Option(
            help="Share of crops that are hard spade/club examples (small, blurred indices).")] = 0.0,
        suit_weight: Annotated[float, typer.Option(help="Weight of the suit loss against the rank loss.")] = 1.0,
        freeze_bn: Annotated[bool, typer.Option(
            help="Keep BatchNorm running statistics fixed (fine-tuning on a different data mix).")] = False,
        keep: Annotated[bool, typer.Option(help="Keep a copy of every evaluated checkpoint (OUT.stepN.pt).")] = False,
        max_blur: Annotated[float, typer.Option(help="Camera blur of the training crops, drawn up to this std in px.")] = 1.0,
    ) -> None:
        """Train the rank/suit classifier on synthetic corner crops; checkpoints as it goes."""
        if steps < 1 or pool < 256 or styles < 1 or threads < 1 or synthetic < 0 or lr <= 0:
            raise BadInput("--steps, --styles and --threads must be >= 1, --pool >= 256, --synthetic >= 0, --lr > 0")
        if not 0.0 <= hard <= 1.0 or suit_weight <= 0 or not 0.0 <= max_blur <= 5.0:
            raise BadInput("--hard must be between 0 and 1, --suit-weight > 0 and --max-blur between 0 and 5 px")
        if init is not None and not init.is_file():
            raise BadInput(f"--init {init} does not exist; give a weights file written by this command")
        if out_path.suffix != ".pt":
            raise BadInput(f"--out {out_path} should end in .pt (a torch checkpoint)")
        from ..vision.train_identifier import TrainConfig, train

        config = TrainConfig(steps=steps, pool=pool, n_styles=styles, synthetic_per_card=synthetic, lr=lr,
                             init=str(init) if init else "", seed=seed, threads=threads,
                             hard_fraction=hard, suit_weight=suit_weight, keep_checkpoints=keep, freeze_bn=freeze_bn,
                             max_blur_px=max_blur)
        metrics = train(out_path, config, log=lambda line: err.print(line, markup=False, highlight=False))
        out.print(f"wrote {out_path}: validation {metrics}")


def register(app: typer.Typer) -> None:
    """Add a `train` sub-app holding `identifier` (use add_to when `train` already exists)."""
    train_app = new_app("Train cardbot's networks.")
    add_to(train_app)
    app.add_typer(train_app, name="train")
