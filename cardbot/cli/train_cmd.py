"""`cardbot train ...`: train language networks. Other modules add commands to `train_app`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from ..errors import ConfigError
from .common import err, new_app, out

train_app = new_app("Train a model.")


def _overrides(items: list[str]) -> tuple[dict, dict, dict]:
    """--set model.channels=48 --set aug.mirror_y=true --set ce_weight=0.5 -> (model, aug, train)."""
    model, aug, train = {}, {}, {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: write KEY=VALUE, e.g. --set model.channels=48")
        key, raw = item.split("=", 1)
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw  # plain strings such as refine=exact
        if key.startswith("model."):
            model[key[6:]] = value
        elif key.startswith("aug."):
            aug[key[4:]] = value
        else:
            train[key] = value
    return model, aug, train


@train_app.command("blocks")
def blocks(
    data: Annotated[Path, typer.Option("--data", help="Folder with trainset.json.gz and devset.json.gz.",
                                       envvar="CARDBOT_BLOCKS_DIR", show_envvar=True)],
    epochs: Annotated[Optional[int], typer.Option("--epochs", help="Epochs (default: the shipped recipe's).")] = None,
    out_path: Annotated[Optional[Path], typer.Option("--out", help="Best-on-dev checkpoint path.")] = None,
    device: Annotated[str, typer.Option("--device", help="cpu or cuda.")] = "cpu",
    resume: Annotated[bool, typer.Option("--resume", help="Continue from OUT's .last.pt.")] = False,
    threads: Annotated[int, typer.Option("--threads", help="torch threads per process.")] = 1,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    set_: Annotated[list[str], typer.Option("--set", help="Override a recipe field: model.X=, aug.X= or a train field.")] = [],
) -> None:
    """Train Lang-UNet on the Blocks corpus (Adam, best-on-dev checkpoint, resumable; torchrun for DDP)."""
    import dataclasses

    from ..data.blocks import file_hash, load_blocks, split_path
    from ..paths import data_dir
    from ..training.augment import AugmentConfig
    from ..training.loop import TrainConfig, train

    if device not in ("cpu", "cuda"):
        raise ConfigError(f"--device {device!r}: use cpu or cuda")
    model, aug, extra = _overrides(set_)
    base = TrainConfig()
    try:
        cfg = dataclasses.replace(base, device=device, threads=threads, seed=seed,
                                  epochs=epochs if epochs is not None else base.epochs,
                                  augment=dataclasses.replace(base.augment, **aug),
                                  model={**base.model, **model}, **extra)
    except TypeError as e:
        raise ConfigError(f"--set: {e}; see cardbot/training/loop.py TrainConfig and augment.py") from None
    train_file, dev_file = split_path(data, "train"), split_path(data, "dev")
    train_ex, dev_ex = load_blocks(train_file), load_blocks(dev_file)
    meta = {"corpus": "blocks", "train_sha256": file_hash(train_file), "dev_sha256": file_hash(dev_file),
            "selection": "digit, A0, 20-block start states, < 40 tokens"}
    target = out_path or data_dir() / "runs" / "blocks-lang-unet.pt"
    err.print(f"training on {len(train_ex)} instructions, selecting on {len(dev_ex)} dev; best -> {target}")
    result = train(train_ex, dev_ex, target, cfg, data_meta=meta, resume=resume)
    if result["history"]:
        best = max(result["history"], key=lambda r: r["dev"]["start"]["ta"] + r["dev"]["end"]["ta"])
        out.print(f"best epoch {best['epoch']}: dev start TA {best['dev']['start']['ta']:.2%}, "
                  f"end TA {best['dev']['end']['ta']:.2%}; {result['train_seconds']:.0f} s training; {target}")


@train_app.command("ensemble")
def ensemble(
    checkpoints: Annotated[list[Path], typer.Argument(help="Two or more trained checkpoints of one architecture.")],
    out_path: Annotated[Path, typer.Option("--out", help="Where to write the ensemble checkpoint.")],
    data: Annotated[Optional[Path], typer.Option("--data", help="Dev data folder: score the ensemble on devset.json.gz.",
                                                 envvar="CARDBOT_BLOCKS_DIR", show_envvar=True)] = None,
    tta_mirror: Annotated[Optional[bool], typer.Option("--tta-mirror/--no-tta-mirror",
                                                       help="Average over mirrored scenes at inference.")] = None,
) -> None:
    """Average several trained Lang-UNets into one checkpoint (mean of their log heat maps)."""
    import torch

    from ..model.checkpoint import ensemble_checkpoint, load_model, save_checkpoint

    torch.set_num_threads(1)
    overrides = {} if tta_mirror is None else {"tta_mirror": tta_mirror}
    ckpt = ensemble_checkpoint(list(checkpoints), **overrides)
    if data is not None:
        from ..data.blocks import load_blocks, split_path
        from ..evaluate import evaluate_examples

        save_checkpoint(ckpt, out_path)
        loaded = load_model(out_path)
        ckpt["dev_metrics"], _ = evaluate_examples(loaded.model, loaded.vocab, load_blocks(split_path(data, "dev")))
        d = ckpt["dev_metrics"]
        out.print(f"ensemble dev: start TA {d['start']['ta']:.2%}, end TA {d['end']['ta']:.2%}")
    save_checkpoint(ckpt, out_path)
    out.print(f"wrote {out_path} ({len(checkpoints)} members)")


def register(app: typer.Typer) -> None:
    app.add_typer(train_app, name="train")
