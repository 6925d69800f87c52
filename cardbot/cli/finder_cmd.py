"""`cardbot data finder` and `cardbot train finder`: the card finder network's renders and training."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..errors import BadInput
from .common import err, out


def add_data(data_app: typer.Typer) -> None:
    add_render_command(data_app, "finder", "Render frames with exact card positions for `cardbot train finder` "
                       "(resumable).", "finder_data", 16000)


def add_render_command(data_app: typer.Typer, name: str, doc: str, module: str, default_scenes: int) -> None:
    """`cardbot data NAME`: render_shards of cardbot.vision.MODULE into a folder, split over workers."""

    def render(
        out_dir: Annotated[Path, typer.Option("--out", help="Folder for the shards (shard-NNNNN.npz).")],
        scenes: Annotated[int, typer.Option(help="Virtual tabletop scenes to render in all.")] = default_scenes,
        shard: Annotated[int, typer.Option(help="Scenes per shard file.")] = 100,
        worker: Annotated[int, typer.Option(help="This process renders the shards k with k % workers == worker.")] = 0,
        workers: Annotated[int, typer.Option(help="Processes rendering the same folder at once.")] = 1,
    ) -> None:
        if scenes < 1 or shard < 1 or workers < 1 or not 0 <= worker < workers:
            raise BadInput("--scenes, --shard and --workers must be >= 1 and --worker between 0 and --workers - 1")
        import importlib

        shards = importlib.import_module(f"cardbot.vision.{module}")
        n = shards.render_shards(out_dir, scenes, shard, worker, workers,
                                 log=lambda line: err.print(line, markup=False, highlight=False))
        out.print(f"wrote {n} shards to {out_dir}")

    render.__doc__ = doc
    data_app.command(name)(render)


def add_train(train_app: typer.Typer) -> None:
    @train_app.command("finder")
    def finder_train(
        data: Annotated[Path, typer.Option(help="Folder of shards from `cardbot data finder`.")],
        out_path: Annotated[Path, typer.Option("--out", help="Where to write the best weights (.pt).")] = Path(
            "weights/card-finder.pt"),
        epochs: Annotated[int, typer.Option(help="Passes over the training frames.")] = 12,
        batch: Annotated[int, typer.Option(help="Frames per optimiser step.")] = 32,
        lr: Annotated[float, typer.Option(help="Peak learning rate (AdamW, cosine decay).")] = 2e-3,
        width: Annotated[int, typer.Option(help="Channels at 1/4 resolution.")] = 32,
        seed: Annotated[int, typer.Option(help="Seed of the weights, order and augmentation.")] = 0,
        threads: Annotated[int, typer.Option(help="Torch threads.")] = 2,
        resume: Annotated[bool, typer.Option(help="Go on from OUT.last.pt.")] = False,
    ) -> None:
        """Train the card finder network; the last 200 frames are its validation."""
        if epochs < 1 or batch < 1 or width < 4 or threads < 1 or lr <= 0:
            raise BadInput("--epochs, --batch and --threads must be >= 1, --width >= 4 and --lr > 0")
        from ..vision.train_finder import TrainConfig, train

        config = TrainConfig(epochs=epochs, batch=batch, lr=lr, width=width, seed=seed, threads=threads)
        train_on_shards(data, out_path, "finder", lambda log: train(data, out_path, config, resume=resume, log=log))


def train_on_shards(data: Path, out_path: Path, name: str, run) -> None:
    """Check a `cardbot train NAME` command's shard folder and output path, then run(log) the
    training; its ValueErrors (too little data) become one clear line."""
    if not data.is_dir() or not any(data.glob("shard-*.npz")):
        raise BadInput(f"--data {data} holds no shards; write them with `cardbot data {name} --out {data}`")
    if out_path.suffix != ".pt":
        raise BadInput(f"--out {out_path} should end in .pt (a torch checkpoint)")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        result = run(lambda line: err.print(line, markup=False, highlight=False))
    except ValueError as e:
        raise BadInput(str(e)) from None
    out.print(f"wrote {out_path}: {result}")
