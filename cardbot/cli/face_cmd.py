"""`cardbot data faces` and `cardbot train faces`: the whole-face reader's renders and training."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..errors import BadInput
from .finder_cmd import add_render_command, train_on_shards


def add_data(data_app: typer.Typer) -> None:
    add_render_command(data_app, "faces", "Render card faces with their true rank and suit for `cardbot train faces` "
                       "(resumable).", "train_face", 3000)


def add_train(train_app: typer.Typer) -> None:
    @train_app.command("faces")
    def faces_train(
        data: Annotated[Path, typer.Option(help="Folder of shards from `cardbot data faces`.")],
        out_path: Annotated[Path, typer.Option("--out", help="Where to write the best weights (.pt).")] = Path(
            "weights/card-face.pt"),
        epochs: Annotated[int, typer.Option(help="Passes over the training crops.")] = 12,
        batch: Annotated[int, typer.Option(help="Crops per optimiser step.")] = 128,
        lr: Annotated[float, typer.Option(help="Peak learning rate (AdamW, cosine decay).")] = 2e-3,
        seed: Annotated[int, typer.Option(help="Seed of the weights, order and augmentation.")] = 0,
        threads: Annotated[int, typer.Option(help="Torch threads.")] = 2,
        shift_px: Annotated[float, typer.Option(
            help="Shift half the crops by up to this many px (and turn them a little); 0 = no shift.")] = 3.0,
        resume: Annotated[bool, typer.Option(help="Go on from OUT.last.pt.")] = False,
    ) -> None:
        """Train the whole-face reader; the last shard is its validation."""
        if epochs < 1 or batch < 1 or threads < 1 or lr <= 0 or not 0 <= shift_px <= 10:
            raise BadInput("--epochs, --batch and --threads must be >= 1, --lr > 0 and --shift-px between 0 and 10")
        from ..vision.train_face import TrainConfig, train

        config = TrainConfig(epochs=epochs, batch=batch, lr=lr, seed=seed, threads=threads, shift_px=shift_px)
        train_on_shards(data, out_path, "faces", lambda log: train(data, out_path, config, resume=resume, log=log))
