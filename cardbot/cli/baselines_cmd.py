"""`cardbot train baseline MODEL DATASET` and `cardbot eval synthetic FILE` / `cardbot eval
baseline DATASET FILE`: the models of Table I by name (see cardbot/model/baselines)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..errors import BadInput
from .common import err, out
from .eval_cmd import show_metrics

SYNTHETIC_WEIGHTS = "synthetic-lang-unet.pt"  # shipped in weights/; how it was trained: weights/SYNTHETIC.md


def add_train(train_app: typer.Typer) -> None:
    """Add `baseline` to the `train` sub-app."""

    @train_app.command("baseline")
    def baseline(
        model: Annotated[str, typer.Argument(help="center, random, lstm, lstm-cnn, lstm-cnn-sa, lstm-unet, "
                                                  "rnn-noattn-noground, lstm-attn-noground, lang-fcnet, lang-unet")],
        dataset: Annotated[str, typer.Argument(help="synthetic or blocks")],
        data: Annotated[Path, typer.Option("--data", help="Folder of the dataset (cardbot data synthetic --out / the Blocks files).")],
        out_path: Annotated[Path, typer.Option("--out", help="Checkpoint to write (best epoch on validation, "
                                                             "rewritten after every epoch; OUT.resume holds the resume state).")] = Path("baseline.pt"),
        epochs: Annotated[int, typer.Option("--epochs", help="Passes over the training split (in all, counting resumed ones).")] = 10,
        resume: Annotated[bool, typer.Option("--resume", help="Go on from OUT.resume (same model, data and settings) "
                                                              "up to --epochs in all.")] = False,
        lr_schedule: Annotated[str, typer.Option("--lr-schedule", help="constant (the paper's) or cosine "
                                                                       "(annealed over --epochs or --budget, whichever ends first).")] = "constant",
        budget: Annotated[float, typer.Option("--budget", help="Wall-clock seconds at most, in all (a resumed run counts "
                                                          "the seconds already spent; 0: no limit).")] = 0.0,
        batch_size: Annotated[int, typer.Option("--batch-size")] = 64,
        max_train: Annotated[int, typer.Option("--max-train", help="Use only the first N training examples (0: all).")] = 0,
        seed: Annotated[int, typer.Option("--seed")] = 0,
        threads: Annotated[int, typer.Option("--threads", help="torch threads (the machine is shared: keep 1).")] = 1,
        device: Annotated[str, typer.Option("--device", help="cpu or cuda.")] = "cpu",
        lr: Annotated[float, typer.Option("--lr", help="Adam learning rate (the paper's: 1e-3).")] = 1e-3,
        max_val: Annotated[int, typer.Option("--max-val", help="Validation examples scored per epoch.")] = 2000,
        mirror: Annotated[bool, typer.Option("--mirror", help="Synthetic only: draw each training scene as given or "
                                                              "mirrored with its words swapped to match.")] = False,
        init_from: Annotated[Optional[Path], typer.Option("--init-from", help="Start from this checkpoint of the same "
                                                                              "model and data (a fresh optimiser).")] = None,
    ) -> None:
        """Train one model of Table I; keep the best epoch on the validation split."""
        from ..model.baselines.train import TrainSettings, check_model_name, save, train

        check_model_name(model)
        if epochs < 1 or batch_size < 1 or max_val < 1 or not lr > 0:
            raise BadInput("--epochs, --batch-size and --max-val must be at least 1, and --lr above 0")
        settings = TrainSettings(epochs=epochs, batch_size=batch_size, max_seconds=budget or float("inf"),
                                 max_train=max_train, seed=seed, threads=threads, device=_device(device),
                                 lr_schedule=lr_schedule, lr=lr, max_val=max_val, mirror=mirror)
        result = train(model, dataset, data, settings, log=err.print, out=out_path, resume=resume, init_from=init_from)
        save(result, model, dataset, out_path, settings)  # also for the untrained models, which run no epoch
        m = result.val_metrics
        out.print(f"{model} on {dataset}: {result.epochs:.2f} epochs in {result.seconds:.0f} s; validation start "
                  f"MSE {m['start']['mse']:.4f} TA {m['start']['ta']:.2%}"
                  + (f", end MSE {m['end']['mse']:.4f} TA {m['end']['ta']:.2%}" if m["end"] else "") + f" -> {out_path}")


def _device(name: str) -> str:
    import torch

    if name.startswith("cuda") and not torch.cuda.is_available():
        raise BadInput("--device cuda: no CUDA device here; use --device cpu")
    if not (name == "cpu" or name.startswith("cuda")):
        raise BadInput(f"--device must be cpu or cuda, not {name!r}")
    return name


def score_file(dataset: str, file: Path, weights: Optional[Path], model: Optional[str]) -> tuple[dict, list[str]]:
    """(metrics, words the vocabulary lacked) of a model (trained weights, or an untrained
    Center/Random) on a labelled file."""
    import torch

    from ..model.baselines.data import build_vocab, encode, spec_for, synthetic_examples
    from ..model.baselines.train import build, evaluate, load_any

    torch.set_num_threads(1)
    if dataset == "synthetic":
        from ..data.synthetic import read_synthetic

        examples = synthetic_examples(read_synthetic(file))
    elif dataset == "blocks":
        from ..data.blocks import load_blocks

        examples = load_blocks(file)
    else:
        raise BadInput(f"unknown dataset {dataset!r}; use synthetic or blocks")
    if weights is not None:
        net, vocab, meta = load_any(weights, dataset)
        if model is not None and meta.get("model") != model:
            raise BadInput(f"{weights} holds {meta.get('model')!r}, not --model {model!r}")
    elif model is not None:
        vocab = build_vocab(examples)  # an untrained model reads no words; any vocabulary will do
        net = build(model, spec_for(dataset, vocab))
        if getattr(net, "trainable", True):
            raise BadInput(f"{model} must be trained first: `cardbot train baseline {model} {dataset} "
                           "--data DIR --out W.pt`, then pass --weights W.pt")
    else:
        raise BadInput("give --weights W (a trained checkpoint) or --model center|random")
    data, unknown = encode(examples, vocab, net.spec.n_identities)
    return evaluate(net, data), unknown


def add_eval(eval_app: typer.Typer) -> None:
    """Add `synthetic` and `baseline` to the `eval` sub-app."""

    @eval_app.command("synthetic")
    def synthetic(
        file: Annotated[Path, typer.Argument(help="A synthetic scene file (cardbot data synthetic).")],
        weights: Annotated[Optional[Path], typer.Option("--weights", help="A baseline or Lang-UNet checkpoint "
                                                        f"(default, without --model: weights/{SYNTHETIC_WEIGHTS}).")] = None,
        model: Annotated[Optional[str], typer.Option("--model", help="Model name (center and random need no weights).")] = None,
        as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
    ) -> None:
        """Start MSE and tolerable accuracy (|dx|, |dy| < 0.05) on synthetic scenes."""
        if weights is None and model is None:
            from ..paths import weights_dir

            weights = weights_dir() / SYNTHETIC_WEIGHTS  # the shipped Lang-UNet (weights/SYNTHETIC.md)
        metrics, unknown = score_file("synthetic", file, weights, model)
        show_metrics(metrics, unknown, as_json,
                     f"{file.name}: {metrics['n']} instructions ({weights.name if weights else model})")

    @eval_app.command("baseline")
    def baseline(
        dataset: Annotated[str, typer.Argument(help="synthetic or blocks")],
        file: Annotated[Path, typer.Argument(help="A synthetic .jsonl or a Blocks .json.gz file.")],
        model: Annotated[str, typer.Option("--model", help="Model name.")],
        weights: Annotated[Optional[Path], typer.Option("--weights", help="Its checkpoint (not for center, random).")] = None,
        as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
    ) -> None:
        """Any model of Table I on a labelled file of either dataset."""
        metrics, unknown = score_file(dataset, file, weights, model)
        show_metrics(metrics, unknown, as_json, f"{file.name}: {metrics['n']} instructions ({model})")
