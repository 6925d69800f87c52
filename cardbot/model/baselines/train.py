"""Train and score any model of the registry: Adam (the paper's lr 1e-3, weight decay 1e-9),
each model's own loss, a wall-clock budget per model, the best epoch on the validation split
kept; self-describing checkpoints ("cardbot-baseline": model name, spec, vocabulary, weights).
Crash-safe: given `out`, every epoch rewrites the best weights there and the resume state
("cardbot-baseline-resume": optimiser, last weights, epoch, random generators) in OUT.resume,
each atomically; `resume=True` goes on from it and ends where an unbroken run would.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import torch

from ...errors import BadInput, CardbotError
from ...evaluate import point_metrics
from ...language import Vocabulary
from ..checkpoint import is_lang_unet_checkpoint, load_torch_file, save_checkpoint
from . import MODELS
from .common import Batch, ModelSpec
from .data import build_vocab, encode, load_split, spec_for
from .mirror import draw_variants, mirror_pool

FORMAT = "cardbot-baseline"
RESUME_FORMAT = "cardbot-baseline-resume"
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
    lr_schedule: str = "constant"  # or "cosine" (annealed over `epochs` to lr_floor * lr)
    lr_floor: float = 0.02
    mirror: bool = False  # synthetic only: draw each training example as given or as a sound mirror (mirror.py)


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


def build(name: str, spec: ModelSpec, net_config: dict | None = None) -> torch.nn.Module:
    """`net_config`: the Lang-UNet's LangUNetConfig as a dict (from a checkpoint), so that weights
    keep loading after cardbot's default config changes; None: the current defaults."""
    check_model_name(name)
    if net_config is None:
        return MODELS[name](spec)
    if name != "lang-unet":
        raise BaselineWeightsError(f"a network config is only for lang-unet, not {name!r}")
    from ..config import LangUNetConfig

    return MODELS[name](spec, LangUNetConfig.from_dict(net_config))


def net_config_of(model: torch.nn.Module) -> dict | None:
    """The wrapped Lang-UNet's config (to store with its weights); None for the other models."""
    net = getattr(model, "net", None)
    return net.config.to_dict() if net is not None and hasattr(net, "config") else None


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


def resume_path(out: Path) -> Path:
    """Where train() keeps the resume state beside the best-weights file `out`."""
    out = Path(out)
    return out.with_name(out.name + ".resume")


def lr_at(settings: TrainSettings, progress_epochs: float, seconds: float = 0.0) -> float:
    """The learning rate after `progress_epochs` epochs and `seconds` of training: constant (the
    paper's) or cosine-annealed to lr_floor * lr over settings.epochs or, when that comes first,
    over the budget settings.max_seconds (so a run cut by its budget still ends annealed)."""
    if settings.lr_schedule == "constant":
        return settings.lr
    frac = progress_epochs / settings.epochs
    if math.isfinite(settings.max_seconds) and settings.max_seconds > 0:
        frac = max(frac, seconds / settings.max_seconds)
    floor = settings.lr * settings.lr_floor
    return floor + (settings.lr - floor) * 0.5 * (1.0 + math.cos(math.pi * min(frac, 1.0)))


def train(name: str, dataset: str, data_dir: Path, settings: TrainSettings = TrainSettings(),
          log: Callable[[str], None] = lambda s: None, init_from: Path | None = None,
          out: Path | None = None, resume: bool = False) -> TrainResult:
    """`init_from`: a checkpoint of the same model and data to start from (fresh optimiser).
    `out`: after every epoch, write the best-on-validation weights there (a `load`-able file) and
    the resume state (optimiser, last weights, epoch, random generators) to resume_path(out).
    `resume`: go on from resume_path(out) up to settings.epochs epochs in all; settings.max_seconds
    is the budget of the whole run (the seconds before the resume count). An epoch cut short by the
    budget counts as done."""
    check_model_name(name)
    if settings.lr_schedule not in ("constant", "cosine"):
        raise BadInput(f"lr schedule {settings.lr_schedule!r}: use constant or cosine")
    if settings.mirror and dataset != "synthetic":
        raise BadInput(f"mirror augmentation is for the synthetic dataset only, not {dataset!r} "
                       "(its rewording rules are the synthetic templates'); train without mirror")
    if resume and out is None:
        raise BadInput("resume needs the checkpoint path (out) whose .resume state to continue")
    torch.manual_seed(settings.seed)
    torch.set_num_threads(settings.threads)
    train_ex = load_split(dataset, data_dir, "train")
    if settings.max_train:
        train_ex = train_ex[:settings.max_train]
    vocab = build_vocab(train_ex)
    spec = spec_for(dataset, vocab)
    state = load_resume(resume_path(out), name, dataset, vocab) if resume else None
    model = build(name, spec, state.get("net_config") if state else None)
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
    choices = counts = None
    if settings.mirror:
        data, choices, counts = _mirrored_data(dataset, data_dir, settings, vocab, spec, log)
    else:
        data, _ = encode(train_ex, vocab, spec.n_identities)
    n_train = len(train_ex)
    opt = torch.optim.Adam(model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    gen = torch.Generator().manual_seed(settings.seed)
    best, best_state, history, epochs, first_epoch, seconds_before = None, None, [], 0.0, 0, 0.0
    if resume:
        model.load_state_dict(state["last_state"])
        opt.load_state_dict(state["optimizer"])
        gen.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        best, best_state = (state["best_score"], state["best_metrics"]), state["best_state"]
        history, epochs, first_epoch = list(state["history"]), float(state["epochs"]), int(state["epochs_started"])
        seconds_before = float(state["seconds"])
        if first_epoch >= settings.epochs:
            raise BadInput(f"{resume_path(out)}: {first_epoch} of {settings.epochs} epochs already done; "
                           "raise --epochs to go on")
        log(f"{name}: resumed from {resume_path(out)} after {epochs:.2f} epochs ({seconds_before:.0f} s)")
    steps_per_epoch = math.ceil(n_train / settings.batch_size)
    for epoch in range(first_epoch, settings.epochs):
        model.train()
        order = torch.randperm(n_train, generator=gen)
        total, seen, stopped = 0.0, 0, False
        for k in range(steps_per_epoch):
            for group in opt.param_groups:
                group["lr"] = lr_at(settings, epoch + k / steps_per_epoch, seconds_before + time.perf_counter() - t0)
            idx = order[k * settings.batch_size:(k + 1) * settings.batch_size]  # (B,)
            if choices is not None:
                idx = draw_variants(idx, choices, counts, gen)  # (B,) the example or one of its mirrors
            batch = data.take(idx).to(settings.device)
            loss = model.loss(model(batch), batch)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            opt.step()
            total, seen = total + float(loss.detach()) * len(batch), seen + len(batch)
            if seconds_before + time.perf_counter() - t0 > settings.max_seconds:
                stopped = True
                epochs = epoch + (k + 1) / steps_per_epoch
                break
        else:
            epochs = epoch + 1.0
        m = evaluate(model, val, settings.device)
        elapsed = seconds_before + time.perf_counter() - t0
        history.append({"epoch": round(epochs, 3), "loss": total / max(seen, 1), "val": m,
                        "lr": opt.param_groups[0]["lr"], "seconds": round(elapsed, 1)})
        log(f"{name} epoch {epochs:.2f}: loss {total / max(seen, 1):.4f}, val start TA {m['start']['ta']:.2%}"
            + (f", end TA {m['end']['ta']:.2%}" if m["end"] else "") + f" ({elapsed:.0f} s)")
        score = m["start"]["ta"] + (m["end"]["ta"] if m["end"] else 0.0)
        if best is None or score > best[0]:
            best = (score, m)
            best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        if out is not None:
            _checkpoint(out, name, dataset, settings, model, opt, gen, vocab, spec, best, best_state,
                        history, epochs, epoch + 1, elapsed)
        if stopped:
            break
    if best_state is None:
        raise BadInput(f"epochs must be at least 1, not {settings.epochs}")
    model.load_state_dict(best_state)
    model.eval()
    return TrainResult(model, vocab, spec, epochs, seconds_before + time.perf_counter() - t0, best[1], history)


def _mirrored_data(dataset: str, data_dir: Path, settings: TrainSettings, vocab: Vocabulary, spec: ModelSpec,
                   log: Callable[[str], None]) -> tuple[Batch, torch.Tensor, torch.Tensor]:
    """The training records and their sound mirrors as one Batch, with the choices of draw_variants."""
    from ...data.synthetic import read_synthetic
    from .data import synthetic_examples

    records = read_synthetic(Path(data_dir) / "train.jsonl")
    if settings.max_train:
        records = records[:settings.max_train]
    pool, choices, counts = mirror_pool(records, vocab)
    data, _ = encode(synthetic_examples(pool), vocab, spec.n_identities)
    log(f"mirror: {len(records)} training examples, {len(pool) - len(records)} sound mirrors")
    return data, choices, counts


def _checkpoint(out: Path, name: str, dataset: str, settings: TrainSettings, model: torch.nn.Module,
                opt: torch.optim.Optimizer, gen: torch.Generator, vocab: Vocabulary, spec: ModelSpec,
                best: tuple, best_state: dict, history: list, epochs: float, epochs_started: int,
                seconds: float) -> None:
    """Write the best weights to `out`, then the resume state; each file replaced atomically."""
    best_model = copy.deepcopy(model).cpu()
    best_model.load_state_dict(best_state)
    save(TrainResult(best_model, vocab, spec, epochs, seconds, best[1], history), name, dataset, out, settings)
    state = {"format": RESUME_FORMAT, "version": VERSION, "model": name, "dataset": dataset,
             "vocabulary": list(vocab.words), "epochs": epochs, "epochs_started": epochs_started,
             "seconds": seconds, "history": history, "best_score": best[0], "best_metrics": best[1],
             "best_state": best_state, "optimizer": opt.state_dict(), "generator": gen.get_state(),
             "torch_rng": torch.get_rng_state(), "net_config": net_config_of(model),
             "last_state": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}}
    save_checkpoint(state, resume_path(out))  # atomic: a crash leaves the old file whole


def resume_progress(out: Path) -> dict:
    """{"model", "dataset", "epochs", "epochs_started", "seconds"} of the resume state beside `out`."""
    state = _read_resume(resume_path(out))
    return {k: state[k] for k in ("model", "dataset", "epochs", "epochs_started", "seconds")}


def load_resume(path: Path, name: str, dataset: str, vocab: Vocabulary) -> dict:
    state = _read_resume(path)
    if state["model"] != name or state["dataset"] != dataset or tuple(state["vocabulary"]) != tuple(vocab.words):
        raise BaselineWeightsError(f"{path} is a {state['model']!r} run on {state['dataset']!r} data with its own "
                                   f"vocabulary; it cannot resume {name!r} on this {dataset} data")
    return state


def _read_resume(path: Path) -> dict:
    return _read(path, RESUME_FORMAT, "resume state", ": nothing to resume; train without --resume first",
                 "train again without --resume")


def _read(path: Path, fmt: str, what: str, missing: str, fix: str) -> dict:
    """A torch file of ours (format fmt, this VERSION), or BaselineWeightsError saying what to do."""
    obj = load_torch_file(path, BaselineWeightsError, f"{path} not found{missing}",
                          lambda e: f"{path} is not a loadable {what} ({type(e).__name__}); {fix}")
    if not isinstance(obj, dict) or obj.get("format") != fmt or obj.get("version") != VERSION:
        raise BaselineWeightsError(f"{path} is not a cardbot baseline {what} (format {fmt} v{VERSION})")
    return obj


def save(result: TrainResult, name: str, dataset: str, path: Path, settings: TrainSettings) -> None:
    ckpt = {"format": FORMAT, "version": VERSION, "model": name, "dataset": dataset, "spec": result.spec.to_dict(),
            "vocabulary": list(result.vocab.words), "net_config": net_config_of(result.model), "epochs": result.epochs, "seconds": result.seconds,
            "val_metrics": result.val_metrics, "history": result.history, "train_settings":
            {k: (v if v != math.inf else None) for k, v in asdict(settings).items()},
            "state_dict": {k: v.detach().cpu().clone() for k, v in result.model.state_dict().items()}}
    save_checkpoint(ckpt, path)


def load(path: Path) -> tuple[torch.nn.Module, Vocabulary, dict]:
    """(model in eval mode, vocabulary, the file's other fields)."""
    ckpt = _read(path, FORMAT, "checkpoint", "; train one with `cardbot train baseline MODEL DATASET`", "retrain it")
    try:
        spec = ModelSpec.from_dict(ckpt["spec"])
        model = build(ckpt["model"], spec, ckpt.get("net_config"))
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
    if is_lang_unet_checkpoint(path):  # anything else (or nothing at all): `load` gives the message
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
