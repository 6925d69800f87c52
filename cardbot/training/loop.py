"""The training loop: Adam, MAE on the soft-argmax points (end masked where absent), optional
cell cross-entropy, label-exact augmentation, best-on-dev checkpoint, resume, and DDP when
started by torchrun (gloo on CPU, nccl on CUDA)."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import torch
import torch.distributed as dist
import torch.nn.functional as F

from ..data import Example
from ..errors import ConfigError
from ..evaluate import evaluate_encoded
from ..language import Vocabulary, tokenize
from ..model.anchor_end import anchor_end_loss
from ..model.checkpoint import git_commit, make_checkpoint, read_checkpoint, save_checkpoint
from ..model.grid import rasterise
from ..model.lang_unet import LangUNet, LangUNetConfig, LangUNetOutput
from .augment import AugmentConfig, Augmenter
from .encode import EncodedSet, encode


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 20
    batch_size: int = 32  # per process
    lr: float = 1e-3  # the paper's
    weight_decay: float = 1e-9  # the paper's
    lr_schedule: str = "cosine"  # "cosine" to 0 over the run | "constant" (the paper)
    warmup_epochs: float = 1.0
    ce_weight: float = 1.0  # weight of a cross-entropy on the label's cell (0 = the paper: MAE only)
    end_smoothing: float = 0.0  # label smoothing of the end cell's cross-entropy (0 = a one-hot target)
    ema_decay: float = 0.0  # > 0: keep an exponential moving average of the weights (per step, this
    #                         decay); it is what is evaluated on dev, selected and saved (0 = off)
    grad_clip: float = 5.0
    distill_from: str = ""  # a trained checkpoint (an ensemble, say) whose heat maps the model also learns, on
    #                         the rows the augmenter may change: all of a Blocks run, the Blocks sentences of a
    #                         card run (a Blocks teacher cannot read generated card scenes; see `Teacher`)
    distill_weight: float = 0.0  # weight of KL(teacher || model) on the start and end heat maps
    named_anchors: bool = False  # the anchor end learns a Blocks end from the blocks its sentence names ("left of
    #                              block 7": the 7), not from any choice that reaches the label (on the board's
    #                              lattice the table's centre and most blocks near the end do: it was arbitrary)
    train_only: str = ""  # train only the parameters whose names start with this (e.g. "anchor_end."
    #                       to add the anchor end to a trained model and leave the rest as it was)
    seed: int = 0
    vocab_min_count: int = 1  # words seen fewer times in train read as <unk> (2: typos train <unk>)
    threads: int = 1  # torch threads per process
    device: str = "cpu"
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    model: dict = field(default_factory=dict)  # LangUNetConfig fields to override

    def to_dict(self) -> dict:
        d = asdict(self)
        return d


def paths_for(out: Path) -> tuple[Path, Path, Path]:
    """(best checkpoint, last checkpoint for --resume, JSON-lines log)."""
    out = Path(out)
    stem = out.name[:-3] if out.name.endswith(".pt") else out.name
    return out, out.with_name(stem + ".last.pt"), out.with_name(stem + ".log.jsonl")


def build_vocab(train: Sequence[Example], n_identities: int, min_count: int = 1) -> Vocabulary:
    # every object number is always a word, so renumbering never produces <unk>
    return Vocabulary.build(([t.text for t in tokenize(e.instruction)] for e in train), min_count=min_count,
                            always=[str(k) for k in range(0, max(n_identities, 40) + 1)])


def loss_fn(out: LangUNetOutput, batch: EncodedSet, model: LangUNet, ce_weight: float,
            end_smoothing: float = 0.0, teacher_logits: torch.Tensor | None = None,
            distill_weight: float = 0.0, named_anchors: bool = False) -> torch.Tensor:
    has_end = batch.has_end.float()  # (B,)
    l_start = (out.start - batch.start).abs().sum(1)  # (B,) MAE over x and y
    l_end = (out.end - batch.end).abs().sum(1) * has_end  # (B,) masked where there is no end
    loss = (l_start.sum() + l_end.sum()) / len(batch)
    if ce_weight > 0:
        grid = model.config.grid()
        b = len(batch)
        logits = out.logits.reshape(b, 2, -1)  # (B, 2, HW)
        cells = []
        for xy in (batch.start, batch.end):
            row, col = grid.cell_of(xy)
            cells.append(row * grid.width + col)  # (B,)
        ce_s = F.cross_entropy(logits[:, 0], cells[0], reduction="none")
        ce_e = F.cross_entropy(logits[:, 1], cells[1], reduction="none", label_smoothing=end_smoothing) * has_end
        loss = loss + ce_weight * (ce_s.sum() + ce_e.sum()) / b
        if model.config.end_offset and out.end_coords is not None:
            # the label's own cell must point at the label: trains the sub-cell offset directly
            at = out.end_coords.reshape(b, 2, -1).gather(2, cells[1][:, None, None].expand(b, 2, 1))[..., 0]  # (B, 2)
            loss = loss + ce_weight * ((at - batch.end).abs().sum(1) * has_end).sum() / b
    if teacher_logits is not None and distill_weight > 0:
        loss = loss + distill_weight * distill_loss(out.logits, teacher_logits, batch.has_end, batch.augmentable)
    if out.anchor is not None:  # config.end_anchor: the second end and its gate
        lattice = model.config.grid_cell if model.config.anchor_lattice else 0.0
        b = len(batch)
        with torch.no_grad():  # the heat map's end as inference decodes it: its peak cell's point
            peak = out.heat_end.reshape(b, -1).argmax(1)  # (B,)
            heat_peak = out.end_coords.reshape(b, 2, -1)[torch.arange(b), :, peak]  # (B, 2)
        named = None
        if named_anchors and batch.named is not None:  # the named objects' points after augmentation
            pos = batch.scene.positions.to(batch.end.device)  # (B, M, 2)
            named = torch.where(batch.named[..., None], pos, torch.full_like(pos, float("nan")))
        loss = loss + anchor_end_loss(out.anchor, heat_peak, batch.end, batch.has_end,
                                      model.anchor_end.steps, lattice, batch.anchors, named) / b
    return loss


def distill_loss(logits: torch.Tensor, teacher_logits: torch.Tensor, has_end: torch.Tensor,
                 rows: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over the batch of KL(teacher || model) of the start map plus, where there is an end,
    the end map; logits (B, 2, H, W) of either (log-probabilities work too: they are renormalised).
    rows (B,) bool: only these rows count (None: all)."""
    b = logits.shape[0]
    log_p = torch.log_softmax(logits.reshape(b, 2, -1), -1)  # (B, 2, HW)
    log_t = torch.log_softmax(teacher_logits.reshape(b, 2, -1), -1)
    kl = (log_t.exp() * (log_t - log_p)).sum(-1)  # (B, 2)
    per_row = kl[:, 0] + kl[:, 1] * has_end.float()  # (B,)
    return (per_row if rows is None else per_row * rows.float()).sum() / b


# a card run's Blocks sentences read "card" where a Blocks teacher knows "block"
_TEACHER_WORDS = {"card": "block", "cards": "blocks"}


class Teacher(torch.nn.Module):
    """The frozen model of distill_from, reading this run's batches: each word as the teacher's own
    id (a card run's "card" as a Blocks model's "block"; a word it lacks as <unk>) and the first
    of the identity channels it has (a card run's Blocks sentences use only the number channels)."""

    def __init__(self, model: torch.nn.Module, token_map: torch.Tensor):
        super().__init__()
        self.model, self.n_identities = model, model.config.n_identities
        self.register_buffer("token_map", token_map)  # (student vocab,) -> teacher ids

    def forward(self, tokens, token_mask, x, s, f):
        return self.model(self.token_map[tokens], token_mask, x[:, :self.n_identities], s, f)


def load_teacher(path: Path, vocab: Vocabulary, device: torch.device, config: LangUNetConfig) -> Teacher:
    """The frozen teacher of distill_from; it must use this run's grid and no more identity channels."""
    from ..model.checkpoint import load_model

    loaded = load_model(Path(path))
    tc = loaded.model.config
    if (tc.grid_width, tc.grid_height, tc.grid_cell) != (config.grid_width, config.grid_height, config.grid_cell):
        raise ConfigError(f"distill_from {path}: its grid differs from this run's; a teacher's heat maps must "
                          "cover the same cells")
    if tc.n_identities > config.n_identities:
        raise ConfigError(f"distill_from {path}: it reads {tc.n_identities} identity channels, this run has "
                          f"{config.n_identities}")
    theirs = loaded.vocab
    known = [w if w in theirs else _TEACHER_WORDS.get(w, w) for w in vocab.words]
    token_map = torch.tensor([theirs.id(w) if w in theirs else 1 for w in known])  # 1 = <unk>
    for p in loaded.model.parameters():
        p.requires_grad_(False)
    return Teacher(loaded.model.eval(), token_map).to(device).eval()


class WeightAverage:
    """An exponential moving average of a model's parameters (buffers copied as they are).
    The decay ramps up as (1 + t) / (10 + t) so the first steps do not freeze the random init."""

    def __init__(self, model: LangUNet, decay: float):
        import copy

        if not 0.0 < decay < 1.0:
            raise ConfigError(f"ema_decay must be in (0, 1), not {decay}; 0.997 averages ~3 Blocks epochs")
        self.decay, self.steps = decay, 0
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: LangUNet) -> None:
        self.steps += 1
        d = min(self.decay, (1 + self.steps) / (10 + self.steps))
        for avg, p in zip(self.model.parameters(), model.parameters()):
            avg.lerp_(p.detach(), 1.0 - d)  # avg = d * avg + (1 - d) * p
        for avg, b in zip(self.model.buffers(), model.buffers()):
            avg.copy_(b)

    def state(self) -> dict:
        return {"steps": self.steps, "state_dict": {k: v.detach().cpu().clone() for k, v in self.model.state_dict().items()}}

    def load(self, state: dict) -> None:
        self.steps = state["steps"]
        self.model.load_state_dict(state["state_dict"])


def _lr_at(cfg: TrainConfig, step: float, total: float) -> float:
    warm = cfg.warmup_epochs / max(cfg.epochs, 1) * total
    if step < warm:
        return cfg.lr * (step + 1) / warm
    if cfg.lr_schedule == "constant":
        return cfg.lr
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warm) / max(1.0, total - warm))))


def _score(m: dict, extra: dict | None = None) -> float:
    """Select on both points, as Table I reports both; with extra dev sets, on all of them."""
    sets = [m, *(extra or {}).values()]
    return sum(d["start"]["ta"] + (d["end"]["ta"] if d["end"]["ta"] == d["end"]["ta"] else 0.0) for d in sets)


def train(train_examples: Sequence[Example], dev_examples: Sequence[Example], out: Path,
          cfg: TrainConfig, data_meta: dict | None = None, resume: bool = False,
          on_epoch: Callable[[dict], None] | None = None, progress: bool = True,
          augmentable: Sequence[bool] | None = None, extra_dev: dict[str, Sequence[Example]] | None = None,
          n_numbers: int | None = None, checkpoint_meta: dict | None = None, init_from: Path | None = None) -> dict:
    """Train, keep the best-on-dev checkpoint at `out` and the resumable state next to it.

    augmentable: per train example, whether the augmenter may change it (default all).
    extra_dev: more dev sets ({"blocks": [...]}); the best epoch maximises the TA sum over all.
    n_numbers: identity channels that are object numbers (renumbered); default all.
    checkpoint_meta: top-level checkpoint keys (e.g. {"identity_encoding": ...}).
    init_from: a checkpoint to start from (its vocabulary and weights; layers the new config adds,
    such as the anchor end, start fresh); the config is cfg.model, the optimiser starts anew."""
    world, rank = int(os.environ.get("WORLD_SIZE", "1")), int(os.environ.get("RANK", "0"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if cfg.device == "cuda" else "gloo")
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda but no CUDA GPU is visible; use --device cpu")
    device = torch.device(cfg.device if cfg.device != "cuda" else f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}")
    torch.set_num_threads(cfg.threads)
    best_path, last_path, log_path = paths_for(out)

    if resume and not last_path.is_file():
        raise ConfigError(f"--resume: {last_path} not found; train without --resume first")
    state = read_checkpoint(last_path) if resume else None
    init = read_checkpoint(init_from) if init_from is not None and state is None else None
    torch.manual_seed(cfg.seed)
    base = LangUNetConfig(**cfg.model)
    words = (state or init or {}).get("vocabulary")
    vocab = Vocabulary(tuple(words)) if words else build_vocab(train_examples, base.n_identities, cfg.vocab_min_count)
    mcfg = LangUNetConfig.from_dict(state["model_config"]) if state else LangUNetConfig(
        **{**cfg.model, "vocab_size": len(vocab)})
    model = LangUNet(mcfg).to(device)
    if init is not None:
        _warm_start(model, init, init_from)
    if augmentable is None:  # all of them, said explicitly so encode() can refuse anchors the augmenter would move
        augmentable = [True] * len(train_examples)
    train_set, unknown_train = encode(train_examples, vocab, mcfg.n_identities, augmentable)
    dev_set, unknown_dev = encode(dev_examples, vocab, mcfg.n_identities)
    extra_sets = {name: encode(ex, vocab, mcfg.n_identities)[0] for name, ex in (extra_dev or {}).items()}
    augment = Augmenter(vocab, mcfg.n_identities, cfg.augment, n_numbers)
    with torch.no_grad():  # the mirror tables travel with the weights (for tta_mirror)
        model.swap_x.copy_(augment.swap_x)
        model.swap_y.copy_(augment.swap_y)
    for name, p in model.named_parameters():
        p.requires_grad_(name.startswith(cfg.train_only))
    trained = [p for p in model.parameters() if p.requires_grad]
    if not trained:
        raise ConfigError(f"train_only={cfg.train_only!r} matches no parameter of the model")
    teacher = (load_teacher(Path(cfg.distill_from), vocab, device, mcfg)
               if cfg.distill_from and cfg.distill_weight > 0 else None)
    opt = torch.optim.Adam(trained, lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed * 1000 + rank)
    epoch0, best, history, seconds = 0, -1.0, [], 0.0
    ema = WeightAverage(model, cfg.ema_decay) if cfg.ema_decay > 0 else None
    if state:
        model.load_state_dict(state["state_dict"])
        opt.load_state_dict(state["optimizer"])
        gen.set_state(state["rng"]["generator"])
        torch.set_rng_state(state["rng"]["torch"])  # dropout draws from the global generator
        epoch0, best, history, seconds = state["epoch"], state["best_score"], state["history"], state["train_seconds"]
        if ema is not None:
            if "ema" not in state:
                raise ConfigError(f"--resume: {last_path} has no weight average; resume with ema_decay=0")
            ema.load(state["ema"])
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    steps_per_epoch = max(1, len(train_set) // (cfg.batch_size * world))
    total_steps = steps_per_epoch * cfg.epochs
    meta = {"data": {**(data_meta or {}), "n_train": len(train_set), "n_dev": len(dev_set),
                     "unknown_dev_words": sorted(set(unknown_dev))[:50]},
            "train_config": cfg.to_dict(), "git_commit": git_commit(), "world_size": world,
            **(checkpoint_meta or {})}
    if init is not None:  # where the weights started: the run before this one
        meta["init_from"] = {"path": str(init_from), "git_commit": init.get("git_commit"),
                             "train_seconds": init.get("train_seconds"), "epoch": init.get("epoch")}
    elif state is not None and "init_from" in state:  # a resumed warm start keeps saying so
        meta["init_from"] = state["init_from"]
    grid = mcfg.grid()
    bar = _Progress(progress and rank == 0, cfg.epochs, epoch0)
    try:
        for epoch in range(epoch0, cfg.epochs):
            t0 = time.time()
            net.train()
            if cfg.train_only:  # the frozen part runs as at inference (no dropout), as the new part will see it
                for name, module in model.named_modules():
                    if name and not (name + ".").startswith(cfg.train_only) and not cfg.train_only.startswith(name + "."):
                        module.eval()
            perm = torch.randperm(len(train_set), generator=torch.Generator().manual_seed(cfg.seed + 7919 * epoch))
            mine = perm[: steps_per_epoch * cfg.batch_size * world][rank::world]  # this process's share
            total = 0.0
            for k in range(steps_per_epoch):
                for g in opt.param_groups:
                    g["lr"] = _lr_at(cfg, epoch * steps_per_epoch + k, total_steps)
                batch = augment(train_set.take(mine[k * cfg.batch_size:(k + 1) * cfg.batch_size]), gen)
                x, s, f = rasterise(grid, batch.scene)
                inputs = (batch.tokens.to(device), batch.token_mask.to(device), x.to(device), s.to(device), f.to(device))
                out_b = net(*inputs)
                teacher_logits = None
                if teacher is not None:
                    with torch.no_grad():  # the teacher sees the same augmented batch, on the rows it reads
                        teacher_logits = _teacher_logits(teacher, inputs, batch.augmentable, out_b.logits)
                loss = loss_fn(out_b, _to(batch, device), model, cfg.ce_weight, cfg.end_smoothing,
                               teacher_logits, cfg.distill_weight, cfg.named_anchors)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                opt.step()
                if ema is not None:
                    ema.update(model)
                total += loss.detach().item()
                bar.step(k + 1, steps_per_epoch, total / (k + 1))
            row = {"epoch": epoch + 1, "loss": total / steps_per_epoch}
            scored = model if ema is None else ema.model  # what is evaluated, selected and saved
            if rank == 0:
                row["dev"] = evaluate_encoded(scored, dev_set)
                if ema is not None:
                    row["raw_dev"] = evaluate_encoded(model, dev_set)  # the weights as trained, for comparison
                for name, dset in extra_sets.items():
                    row["dev_" + name] = evaluate_encoded(scored, dset)
            seconds += time.time() - t0  # training and the dev evaluation, not the saving
            row["seconds"] = round(seconds, 1)
            if rank == 0:
                extra_rows = {k[4:]: v for k, v in row.items() if k.startswith("dev_")}
                score = _score(row["dev"], extra_rows)
                improved = score > best
                if improved:
                    best = score
                    extra_metrics = {"extra_dev_metrics": extra_rows} if extra_rows else {}
                    save_checkpoint(make_checkpoint(scored, vocab, **meta, **extra_metrics, dev_metrics=row["dev"], epoch=epoch + 1,
                                                    train_seconds=round(seconds, 1), created=_now()), best_path)
                history.append(row)
                save_checkpoint(make_checkpoint(model, vocab, **meta, dev_metrics=row["dev"], epoch=epoch + 1,
                                                train_seconds=round(seconds, 1), created=_now(),
                                                optimizer=opt.state_dict(), rng={"generator": gen.get_state(), "torch": torch.get_rng_state()},
                                                best_score=best, history=history,
                                                **({"ema": ema.state()} if ema is not None else {})), last_path)
                with open(log_path, "a", encoding="utf-8") as fh:
                    fh.write(json.dumps(row) + "\n")
                bar.epoch_done(row, improved)
                if on_epoch:
                    on_epoch(row)
            if world > 1:
                dist.barrier()
    finally:
        bar.close()
    return {"best_score": best, "history": history, "train_seconds": seconds, "best_path": str(best_path),
            "unknown_train_words": len(set(unknown_train)), "unknown_dev_words": sorted(set(unknown_dev))}


def _warm_start(model: LangUNet, ckpt: dict, path: Path) -> None:
    """Load a checkpoint's weights into a model that may have more layers (never fewer, nor other shapes)."""
    own = model.state_dict()
    bad = [k for k, v in ckpt["state_dict"].items() if k not in own or own[k].shape != v.shape]
    if bad:
        raise ConfigError(f"--init-from {path}: its weights do not fit this model ({', '.join(bad[:3])}); "
                          "use the same model settings as that checkpoint")
    missing, _ = model.load_state_dict(ckpt["state_dict"], strict=False)
    if missing:
        print(f"warm start from {path}: new layers {sorted({k.rsplit('.', 2)[0] for k in missing})}",
              file=sys.stderr, flush=True)


def _teacher_logits(teacher: torch.nn.Module, inputs: tuple, rows: torch.Tensor | None,
                    like: torch.Tensor) -> torch.Tensor:
    """The teacher's heat-map logits for the rows distill_loss counts (zeros elsewhere: a card run's
    generated scenes, two thirds of its batches, are not run through a Blocks teacher)."""
    if rows is None or bool(rows.all()):
        return teacher(*inputs).logits
    out = torch.zeros_like(like)
    idx = rows.nonzero()[:, 0].to(like.device)
    if len(idx):
        out[idx] = teacher(*(t[idx] for t in inputs)).logits
    return out


def _to(b: EncodedSet, device: torch.device) -> EncodedSet:
    if device.type == "cpu":
        return b
    return EncodedSet(b.tokens.to(device), b.token_mask.to(device), b.refs.to(device), b.scene,
                      b.start.to(device), b.end.to(device), b.has_end.to(device),
                      None if b.augmentable is None else b.augmentable.to(device),
                      None if b.anchors is None else b.anchors.to(device),
                      None if b.named is None else b.named.to(device))


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class _Progress:
    """A Rich progress bar on stderr with the loss and the last dev accuracy, plus one line per epoch."""

    def __init__(self, enabled: bool, epochs: int, epoch0: int):
        self.enabled = enabled
        if not enabled:
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        from ..cli.common import err

        self.err = err
        self.p = Progress(TextColumn("[bold]epoch {task.fields[epoch]}/{task.total}"), BarColumn(),
                          MofNCompleteColumn(), TextColumn("loss {task.fields[loss]:.4f}"),
                          TextColumn("{task.fields[dev]}"), TimeElapsedColumn(), console=err, transient=False)
        self.p.start()
        self.task = self.p.add_task("train", total=epochs, completed=epoch0, epoch=epoch0 + 1, loss=float("nan"), dev="")

    def step(self, k: int, n: int, loss: float) -> None:
        if self.enabled:
            done = self.p.tasks[0].completed
            self.p.update(self.task, loss=loss, epoch=int(done) + 1)

    def epoch_done(self, row: dict, improved: bool) -> None:
        if not self.enabled:
            return
        d = row["dev"]
        dev = f"dev TA start {d['start']['ta']:.1%} end {d['end']['ta']:.1%}"
        for name in (k for k in row if k.startswith("dev_")):
            e = row[name]
            dev += f"; {name[4:]} start {e['start']['ta']:.1%} end {e['end']['ta']:.1%}"
        if "raw_dev" in row:  # with a weight average, the raw weights too
            dev += f" (raw weights: start {row['raw_dev']['start']['ta']:.1%} end {row['raw_dev']['end']['ta']:.1%})"
        self.p.update(self.task, advance=1, dev=dev)
        self.err.print(f"epoch {row['epoch']}: loss {row['loss']:.4f}, {dev}, "
                       f"end MSE {d['end']['mse']:.4f}{' (best, saved)' if improved else ''} [{row['seconds']:.0f}s]")

    def close(self) -> None:
        if self.enabled:
            self.p.stop()
