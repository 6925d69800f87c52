"""Train and score any model of the registry: Adam (the paper's lr 1e-3, weight decay 1e-9),
each model's own loss, a wall-clock budget per model, the best epoch on the validation split
kept; self-describing checkpoints ("cardbot-baseline": model name, spec, vocabulary, weights).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import torch

from ...errors import BadInput, CardbotError
from ...evaluate import point_metrics
from ...language import Vocabulary
from . import MODELS
from .common import Batch, ModelSpec
from .data import build_vocab, encode, load_split, spec_for

FORMAT = "cardbot-baseline"
VERSION = 1
VALIDATION = {"synthetic": "dev", "blocks": "val"}  # the split that picks the best epoch


class BaselineWeightsError(CardbotError):
    """A baseline checkpoint is missing, damaged or for another model."""

    exit_code = 2


@dataclass(frozen=True)
class TrainSettings:
    epochs: int = 10
    batch_size: int = 64
    lr: float = 1e-3  # the paper's
    weight_decay: float = 1e-9  # the paper's
    max_seconds: float = math.inf  # the model's wall-clock budget; training stops after the step that passes it
    max_train: int = 0  # use only the first N training examples (0: all)
    max_val: int = 2000  # validation examples scored per epoch
    seed: int = 0
    threads: int = 1
    device: str = "cpu"


@dataclass
class TrainResult:
    model: torch.nn.Module
    vocab: Vocabulary
    spec: ModelSpec
    epochs: float  # epochs run (fractional when the budget stopped one)
    seconds: float
    val_metrics: dict
    history: list = field(default_factory=list)


def check_model_name(name: str) -> None:
    if name not in MODELS:
        raise BadInput(f"unknown model {name!r}; use one of {', '.join(MODELS)}")


def build(name: str, spec: ModelSpec) -> torch.nn.Module:
    check_model_name(name)
    return MODELS[name](spec)


@torch.no_grad()
def predict(model: torch.nn.Module, data: Batch, batch_size: int = 256, device: str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
    was = model.training
    model.eval()
    starts, ends = [], []
    for i in range(0, len(data), batch_size):
        out = model(data.take(torch.arange(i, min(i + batch_size, len(data)))).to(device))
        starts.append(out.start.cpu())
        ends.append(out.end.cpu())
    model.train(was)
    return torch.cat(starts), torch.cat(ends)


def evaluate(model: torch.nn.Module, data: Batch, device: str = "cpu") -> dict:
    """{"n", "start": {mse, ta, mean_blocks}, "end": {...} or None}: as `cardbot eval blocks --json`."""
    start, end = predict(model, data, device=device)
    has_end = data.has_end
    return {"n": len(data), "start": point_metrics(start, data.start).to_dict(),
            "end": point_metrics(end[has_end], data.end[has_end]).to_dict() if bool(has_end.any()) else None}


def evaluate_by_group(model: torch.nn.Module, data: Batch, groups: list[str], device: str = "cpu") -> dict:
    """Start TA and MSE per group label (e.g. the synthetic template of each example)."""
    if len(groups) != len(data):
        raise ValueError(f"{len(groups)} group labels for {len(data)} examples")
    start, _ = predict(model, data, device=device)
    out = {}
    for g in sorted(set(groups)):
        idx = torch.tensor([i for i, x in enumerate(groups) if x == g])
        m = point_metrics(start[idx], data.start[idx])
        out[g] = {"n": len(idx), "mse": m.mse, "ta": m.ta}
    return out


def train(name: str, dataset: str, data_dir: Path, settings: TrainSettings = TrainSettings(),
          log: Callable[[str], None] = lambda s: None, init_from: Path | None = None) -> TrainResult:
    """`init_from`: a checkpoint of the same model and data to go on training from."""
    check_model_name(name)
    torch.manual_seed(settings.seed)
    torch.set_num_threads(settings.threads)
    train_ex = load_split(dataset, data_dir, "train")
    if settings.max_train:
        train_ex = train_ex[:settings.max_train]
    vocab = build_vocab(train_ex)
    spec = spec_for(dataset, vocab)
    model = build(name, spec)
    if init_from is not None:
        start_model, start_vocab, meta = load(init_from)
        if meta["model"] != name or start_vocab != vocab:
            raise BaselineWeightsError(f"{init_from} holds {meta['model']!r} with another vocabulary; "
                                       f"it cannot start {name!r} on this data")
        model.load_state_dict(start_model.state_dict())
    model = model.to(settings.device)
    val, _ = encode(load_split(dataset, data_dir, VALIDATION[dataset])[:settings.max_val], vocab, spec.n_identities)
    t0 = time.perf_counter()
    if not getattr(model, "trainable", True):
        return TrainResult(model, vocab, spec, 0.0, 0.0, evaluate(model, val, settings.device))
    data, _ = encode(train_ex, vocab, spec.n_identities)
    opt = torch.optim.Adam(model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    gen = torch.Generator().manual_seed(settings.seed)
    best, best_state, history, epochs = None, None, [], 0.0
    steps_per_epoch = math.ceil(len(data) / settings.batch_size)
    for epoch in range(settings.epochs):
        model.train()
        order = torch.randperm(len(data), generator=gen)
        total, seen, stopped = 0.0, 0, False
        for k in range(steps_per_epoch):
            batch = data.take(order[k * settings.batch_size:(k + 1) * settings.batch_size]).to(settings.device)
            loss = model.loss(model(batch), batch)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            opt.step()
            total, seen = total + float(loss.detach()) * len(batch), seen + len(batch)
            if time.perf_counter() - t0 > settings.max_seconds:
                stopped = True
                epochs = epoch + (k + 1) / steps_per_epoch
                break
        else:
            epochs = epoch + 1.0
        m = evaluate(model, val, settings.device)
        history.append({"epoch": round(epochs, 3), "loss": total / max(seen, 1), "val": m,
                        "seconds": round(time.perf_counter() - t0, 1)})
        log(f"{name} epoch {epochs:.2f}: loss {total / max(seen, 1):.4f}, val start TA {m['start']['ta']:.2%}"
            + (f", end TA {m['end']['ta']:.2%}" if m["end"] else "") + f" ({time.perf_counter() - t0:.0f} s)")
        score = m["start"]["ta"] + (m["end"]["ta"] if m["end"] else 0.0)
        if best is None or score > best[0]:
            best = (score, m)
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        if stopped:
            break
    model.load_state_dict(best_state)
    model.eval()
    return TrainResult(model, vocab, spec, epochs, time.perf_counter() - t0, best[1], history)


def save(result: TrainResult, name: str, dataset: str, path: Path, settings: TrainSettings) -> None:
    import os

    ckpt = {"format": FORMAT, "version": VERSION, "model": name, "dataset": dataset, "spec": result.spec.to_dict(),
            "vocabulary": list(result.vocab.words), "epochs": result.epochs, "seconds": result.seconds,
            "val_metrics": result.val_metrics, "history": result.history, "train_settings":
            {k: (v if v != math.inf else None) for k, v in asdict(settings).items()},
            "state_dict": {k: v.detach().cpu().clone() for k, v in result.model.state_dict().items()}}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)


def load(path: Path) -> tuple[torch.nn.Module, Vocabulary, dict]:
    """(model in eval mode, vocabulary, the file's other fields)."""
    path = Path(path)
    if not path.is_file():
        raise BaselineWeightsError(f"{path} not found; train one with `cardbot train baseline MODEL DATASET`")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds (pickle, zip, EOF); all mean "not ours"
        raise BaselineWeightsError(f"{path} is not a loadable weights file ({type(e).__name__}); retrain it") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT or ckpt.get("version") != VERSION:
        raise BaselineWeightsError(f"{path} is not a cardbot baseline checkpoint (format {FORMAT} v{VERSION})")
    try:
        spec = ModelSpec.from_dict(ckpt["spec"])
        model = build(ckpt["model"], spec)
        model.load_state_dict(ckpt["state_dict"])
        vocab = Vocabulary(tuple(ckpt["vocabulary"]))
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise BaselineWeightsError(f"{path}: checkpoint does not match model {ckpt.get('model')!r} "
                                   f"({str(e).splitlines()[0][:120]}); retrain it") from None
    model.eval()
    return model, vocab, {k: v for k, v in ckpt.items() if k != "state_dict"}


def load_any(path: Path, dataset: str) -> tuple[torch.nn.Module, Vocabulary, dict]:
    """A baseline checkpoint, or a plain cardbot Lang-UNet checkpoint whose identity channels fit
    the dataset (12 kinds for synthetic), wrapped as the "lang-unet" model."""
    path = Path(path)
    if path.is_file():
        try:
            head = torch.load(path, map_location="cpu", weights_only=True)
        except Exception:  # not a torch file at all: `load` gives the message
            head = None
        if isinstance(head, dict) and head.get("format") == "cardbot-lang-unet":
            from ..checkpoint import load_model
            from .pipelined import LangUNetModel

            loaded = load_model(path)
            spec = spec_for(dataset, loaded.vocab)
            if loaded.model.config.n_identities != spec.n_identities:
                raise BaselineWeightsError(f"{path} has {loaded.model.config.n_identities} identity channels; "
                                           f"{dataset} scenes need {spec.n_identities}")
            model = LangUNetModel(spec, loaded.model.config)
            model.net = loaded.model
            return model.eval(), loaded.vocab, {"model": "lang-unet", **loaded.meta}
    model, vocab, meta = load(path)
    if meta.get("dataset") != dataset:
        raise BaselineWeightsError(f"{path} was trained on {meta.get('dataset')!r}, not {dataset!r}")
    return model, vocab, meta
