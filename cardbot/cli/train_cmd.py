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
    init_from: Annotated[Optional[Path], typer.Option("--init-from", help="Start from this checkpoint's vocabulary and "
                                                      "weights (fine-tuning; the optimiser starts anew).")] = None,
    aux_scenes: Annotated[Optional[Path], typer.Option("--aux-scenes", help="Also train on generated card scenes "
                                                       "(a `cardbot data cards` train.jsonl), read as numbered blocks; "
                                                       "dev stays Blocks dev.")] = None,
    aux_lines: Annotated[int, typer.Option("--aux-lines", help="At most this many --aux-scenes lines.")] = 8000,
) -> None:
    """Train Lang-UNet on the Blocks corpus (Adam, best-on-dev checkpoint, resumable; torchrun for DDP)."""
    import dataclasses

    from ..data.blocks import file_hash, load_blocks, split_path
    from ..paths import data_dir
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
    flags = None
    if aux_scenes is not None:  # generated card scenes as numbered blocks, used as generated (no augmentation)
        from ..training.blocks_aux import aux_examples

        aux = aux_examples(aux_scenes, aux_lines)  # the same lines for every --seed: members of one
        #                                            ensemble need one vocabulary
        meta.update(aux_sha256=file_hash(aux_scenes), n_aux=len(aux), corpus="blocks+aux card scenes")
        flags = [True] * len(train_ex) + [False] * len(aux)
        train_ex = list(train_ex) + aux
    target = out_path or data_dir() / "runs" / "blocks-lang-unet.pt"
    err.print(f"training on {len(train_ex)} instructions, selecting on {len(dev_ex)} dev; best -> {target}")
    result = train(train_ex, dev_ex, target, cfg, data_meta=meta, resume=resume, init_from=init_from,
                   augmentable=flags)
    if result["history"]:
        best = max(result["history"], key=lambda r: r["dev"]["start"]["ta"] + r["dev"]["end"]["ta"])
        out.print(f"best epoch {best['epoch']}: dev start TA {best['dev']['start']['ta']:.2%}, "
                  f"end TA {best['dev']['end']['ta']:.2%}; {result['train_seconds']:.0f} s training; {target}")


# the shipped card model's recipe (weights/README.md): the Blocks recipe plus the card channels
# and learned end offsets; --epochs / --blocks-repeat / --set change it
CARDS_EPOCHS = 5
CARDS_BLOCKS_REPEAT = 3
CARDS_MODEL = {"end_offset": True}
CARDS_TRAIN = {"warmup_epochs": 0.2, "vocab_min_count": 2,  # an epoch is ~14x a Blocks epoch
               "ema_decay": 0.0, "end_smoothing": 0.0}  # the card model was trained before these existed
CARDS_AUG = {"transpose": False}  # so this command keeps reproducing the shipped card model


@train_app.command("cards")
def cards(
    data: Annotated[Path, typer.Option("--data", help="Folder written by `cardbot data cards` (train/dev.jsonl).")],
    blocks_dir: Annotated[Path, typer.Option("--blocks", help="Blocks folder with trainset/devset.json.gz.",
                                             envvar="CARDBOT_BLOCKS_DIR", show_envvar=True)],
    epochs: Annotated[Optional[int], typer.Option("--epochs", help=f"Epochs (default {CARDS_EPOCHS}).")] = None,
    out_path: Annotated[Optional[Path], typer.Option("--out", help="Best-on-dev checkpoint path.")] = None,
    blocks_repeat: Annotated[int, typer.Option("--blocks-repeat", help="Copies of the Blocks train sentences per epoch.")] = CARDS_BLOCKS_REPEAT,
    device: Annotated[str, typer.Option("--device", help="cpu or cuda.")] = "cpu",
    resume: Annotated[bool, typer.Option("--resume", help="Continue from OUT's .last.pt.")] = False,
    threads: Annotated[int, typer.Option("--threads", help="torch threads per process.")] = 1,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    set_: Annotated[list[str], typer.Option("--set", help="Override a recipe field: model.X=, aug.X= or a train field.")] = [],
    init_from: Annotated[Optional[Path], typer.Option("--init-from", help="Start from this checkpoint's vocabulary and "
                                                      "weights (e.g. the shipped model, to add the anchor end with "
                                                      "--set model.end_anchor=true).")] = None,
) -> None:
    """Train the card-language model: generated card scenes + Blocks sentences read as cards,
    selected on the cards dev split + Blocks dev (never on heldout)."""
    import dataclasses

    from ..data.blocks import file_hash, split_path
    from ..model import card_identity
    from ..paths import data_dir
    from ..training.cards_data import (blocks_as_card_examples, card_examples, cards_split,
                                       joint_train_set)
    from ..training.loop import TrainConfig, train

    if device not in ("cpu", "cuda"):
        raise ConfigError(f"--device {device!r}: use cpu or cuda")
    model, aug, extra = _overrides(set_)
    if "n_identities" in model:
        raise ConfigError("--set model.n_identities: the card channels fix it at "
                          f"{card_identity.N_IDENTITIES}")
    base = TrainConfig()
    try:
        cfg = dataclasses.replace(base, device=device, threads=threads, seed=seed,
                                  epochs=epochs if epochs is not None else CARDS_EPOCHS,
                                  augment=dataclasses.replace(base.augment, **{**CARDS_AUG, **aug}),
                                  model={**base.model, **CARDS_MODEL, **model,
                                         "n_identities": card_identity.N_IDENTITIES}, **{**CARDS_TRAIN, **extra})
    except TypeError as e:
        raise ConfigError(f"--set: {e}; see cardbot/training/loop.py TrainConfig and augment.py") from None
    card_train_file, card_dev_file = cards_split(data, "train"), cards_split(data, "dev")
    blocks_train_file, blocks_dev_file = split_path(blocks_dir, "train"), split_path(blocks_dir, "dev")
    card_train, card_dev = card_examples(card_train_file), card_examples(card_dev_file)
    blocks_train, blocks_dev = blocks_as_card_examples(blocks_train_file), blocks_as_card_examples(blocks_dev_file)
    on_cards = data / "blocks-cards-trainset.jsonl"  # Blocks train sentences on card scenes (optional)
    extra_blocks = card_examples(on_cards) if on_cards.is_file() else []
    train_ex, flags = joint_train_set(card_train, blocks_train, blocks_repeat, extra_blocks)
    meta = {"corpus": "cards+blocks", "cards_train_sha256": file_hash(card_train_file),
            "cards_dev_sha256": file_hash(card_dev_file), "blocks_train_sha256": file_hash(blocks_train_file),
            "blocks_dev_sha256": file_hash(blocks_dev_file), "n_cards_train": len(card_train),
            "n_blocks_train": len(blocks_train), "blocks_repeat": blocks_repeat,
            "n_blocks_on_cards_train": len(extra_blocks),
            "selection": "best sum of start and end TA on cards dev + Blocks dev (block read as card)"}
    target = out_path or data_dir() / "runs" / "cardbot-lang-unet.pt"
    err.print(f"training on {len(card_train)} card scenes + {blocks_repeat} x {len(blocks_train)} Blocks sentences"
              f" + {len(extra_blocks)} Blocks-on-cards; selecting on {len(card_dev)} cards dev + "
              f"{len(blocks_dev)} Blocks dev; best -> {target}")
    result = train(train_ex, card_dev, target, cfg, data_meta=meta, resume=resume, augmentable=flags,
                   extra_dev={"blocks": blocks_dev}, n_numbers=card_identity.N_NUMBERS,
                   checkpoint_meta={"identity_encoding": card_identity.NAME}, init_from=init_from)
    if result["history"]:
        def total(r: dict) -> float:
            return sum(d["start"]["ta"] + d["end"]["ta"] for d in (r["dev"], r["dev_blocks"]))
        best = max(result["history"], key=total)
        d, b = best["dev"], best["dev_blocks"]
        out.print(f"best epoch {best['epoch']}: cards dev start TA {d['start']['ta']:.2%}, end TA {d['end']['ta']:.2%}; "
                  f"Blocks dev start TA {b['start']['ta']:.2%}, end TA {b['end']['ta']:.2%}; "
                  f"{result['train_seconds']:.0f} s training; {target}")


@train_app.command("ensemble")
def ensemble(
    checkpoints: Annotated[list[Path], typer.Argument(help="Two or more trained checkpoints of one architecture.")],
    out_path: Annotated[Path, typer.Option("--out", help="Where to write the ensemble checkpoint.")],
    data: Annotated[Optional[Path], typer.Option("--data", help="Dev data folder: score the ensemble on devset.json.gz.",
                                                 envvar="CARDBOT_BLOCKS_DIR", show_envvar=True)] = None,
    tta_mirror: Annotated[Optional[bool], typer.Option("--tta-mirror/--no-tta-mirror",
                                                       help="Average over mirrored scenes at inference.")] = None,
    anchor_gate: Annotated[Optional[float], typer.Option("--anchor-gate", help="Anchor-end models: use the anchor end "
                                                         "where the members' mean gate logit exceeds this "
                                                         "(choose it on dev).")] = None,
) -> None:
    """Average several trained Lang-UNets into one checkpoint (mean of their log heat maps)."""
    import torch

    from ..model.checkpoint import ensemble_checkpoint, load_model, save_checkpoint

    torch.set_num_threads(1)
    overrides = {k: v for k, v in (("tta_mirror", tta_mirror), ("anchor_gate", anchor_gate)) if v is not None}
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
