"""Self-describing checkpoints: the model is rebuilt from the file, never from flags.

A checkpoint is a plain dict of tensors, dicts, lists, strings and numbers, so it loads with
`torch.load(path, weights_only=True)`:
  format, version, model_config, vocabulary, grid, frame, data (hashes, selection),
  dev_metrics, train_config, git_commit, created, state_dict  (+ resume state in "*.last.pt").
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from pathlib import Path

from typing import TYPE_CHECKING, Callable

from ..errors import CardbotError
from ..language import Vocabulary
from ..paths import PROJECT_ROOT
from .config import LangUNetConfig

if TYPE_CHECKING:  # torch loads only where a torch model is made (model/runtime.py runs without it)
    from .lang_unet import LangUNet, LangUNetEnsemble

FORMAT = "cardbot-lang-unet"
VERSION = 1
FRAME = "board: x right, y up (the table's axes), [-1, 1], pitch 1/6 unit"


class WeightsError(CardbotError):
    """A weights file is missing, damaged or not a cardbot Lang-UNet checkpoint."""

    exit_code = 2


@dataclass(frozen=True)
class LoadedModel:
    model: "LangUNet | LangUNetEnsemble"  # in eval mode (or runtime.NumpyModel, for inference)
    vocab: Vocabulary
    meta: dict  # everything in the file except the tensors


def git_commit() -> str:
    """The repository's HEAD commit, or "unknown" (no git, no commits yet)."""
    try:
        r = subprocess.run(["git", "-C", str(PROJECT_ROOT), "rev-parse", "HEAD"],
                           capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return r.stdout.strip() if r.returncode == 0 and r.stdout.strip() else "unknown"


def make_checkpoint(model: "LangUNet | LangUNetEnsemble", vocab: Vocabulary, **meta) -> dict:
    from .lang_unet import LangUNetEnsemble

    c = model.config
    members = len(model.members) if isinstance(model, LangUNetEnsemble) else 1
    return {"format": FORMAT, "version": VERSION, "model_config": c.to_dict(), "members": members,
            "vocabulary": list(vocab.words), "grid": c.grid().to_dict(), "frame": FRAME,
            "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}, **meta}


def save_checkpoint(ckpt: dict, path: Path) -> None:
    """Write atomically, so an interrupted save never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    import torch

    tmp = path.with_name(path.name + ".ckpt.tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)


def load_torch_file(path: Path, error: type[CardbotError], missing: str, unreadable: Callable[[Exception], str]):
    """torch.load (weights only, on the CPU) of one of cardbot's files: error(missing) when there
    is no file, error(unreadable(e)) when torch cannot read it. The caller checks the format."""
    path = Path(path)
    if not path.is_file():
        raise error(missing)
    import torch

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds (pickle, zip, EOF); all mean "not ours"
        raise error(unreadable(e)) from None


def is_lang_unet_checkpoint(path: Path) -> bool:
    """Whether the file says it is a cardbot Lang-UNet checkpoint (any version); False for a
    missing or unreadable file or another format (a baseline's)."""
    try:
        ckpt = load_torch_file(path, WeightsError, "", lambda e: "")
    except WeightsError:
        return False
    return isinstance(ckpt, dict) and ckpt.get("format") == FORMAT


def read_checkpoint(path: Path) -> dict:
    def unreadable(e: Exception) -> str:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        return f"{path} is not a loadable weights file ({first[:120]}); retrain or re-download it"

    ckpt = load_torch_file(path, WeightsError, f"weights file {path} not found; train one with `cardbot train blocks` "
                           "or pass --weights", unreadable)
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise WeightsError(f"{path} is not a cardbot Lang-UNet checkpoint (no format '{FORMAT}')")
    if ckpt.get("version") != VERSION:
        raise WeightsError(f"{path} has checkpoint version {ckpt.get('version')}; this cardbot reads {VERSION}")
    return ckpt


def load_model(path: Path) -> LoadedModel:
    from .lang_unet import LangUNet, LangUNetEnsemble

    ckpt = read_checkpoint(path)
    try:
        config = LangUNetConfig.from_dict(ckpt["model_config"])
        vocab = Vocabulary(tuple(ckpt["vocabulary"]))
        members = int(ckpt.get("members", 1))
        model = LangUNetEnsemble(config, members) if members > 1 else LangUNet(config)
        result = model.load_state_dict(ckpt["state_dict"], strict=False)
        if result.missing_keys or result.unexpected_keys:
            raise ValueError(f"missing {result.missing_keys[:3]}, unexpected {result.unexpected_keys[:3]}")
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        first = str(e).strip().splitlines()[0]
        raise WeightsError(f"{path}: checkpoint does not match the model ({first[:120]}); retrain it") from None
    model.eval()
    meta = {k: v for k, v in ckpt.items() if k not in ("state_dict", "optimizer", "rng")}
    return LoadedModel(model, vocab, meta)


# inference-only fields that may differ between the members of an ensemble (they are unified)
_INFERENCE_FIELDS = {"decode", "tta_mirror", "anchor_gate"}


def ensemble_checkpoint(paths: list[Path], **overrides) -> dict:
    """One checkpoint averaging several trained ones (same architecture and vocabulary).
    `overrides` set inference-only config fields (decode, tta_mirror, anchor_gate) for the whole ensemble."""
    if len(paths) < 2:
        raise WeightsError("an ensemble needs at least two checkpoints")
    bad = set(overrides) - _INFERENCE_FIELDS
    if bad:
        raise WeightsError(f"only {', '.join(sorted(_INFERENCE_FIELDS))} can be set on an ensemble, not {', '.join(sorted(bad))}")
    from .lang_unet import LangUNetEnsemble

    ckpts = [read_checkpoint(p) for p in paths]
    for p, ck in zip(paths, ckpts):
        if int(ck.get("members", 1)) != 1:
            raise WeightsError(f"{p} is already an ensemble; combine single models")
    for p, ck in zip(paths[1:], ckpts[1:]):
        # compared as configs, so a file written before a field existed matches its default
        a = {k: v for k, v in LangUNetConfig.from_dict(ckpts[0]["model_config"]).to_dict().items()
             if k not in _INFERENCE_FIELDS}
        b = {k: v for k, v in LangUNetConfig.from_dict(ck["model_config"]).to_dict().items() if k not in _INFERENCE_FIELDS}
        if a != b or ck["vocabulary"] != ckpts[0]["vocabulary"]:
            raise WeightsError(f"{p} has another architecture or vocabulary than {paths[0]}; they cannot be averaged")
    config = LangUNetConfig.from_dict({**ckpts[0]["model_config"], **overrides})
    model = LangUNetEnsemble(config, len(ckpts))
    for member, ck in zip(model.members, ckpts):
        member.load_state_dict(ck["state_dict"])
    meta = {k: v for k, v in ckpts[0].items() if k not in ("state_dict", "optimizer", "rng", "history", "format",
                                                           "version", "model_config", "vocabulary", "grid",
                                                           "frame", "members")}
    meta["ensemble_of"] = [{"path": str(p), "dev_metrics": ck.get("dev_metrics"), "epoch": ck.get("epoch"),
                            "train_seconds": ck.get("train_seconds"), "train_config": ck.get("train_config")}
                           for p, ck in zip(paths, ckpts)]
    return make_checkpoint(model, Vocabulary(tuple(ckpts[0]["vocabulary"])), **meta)
