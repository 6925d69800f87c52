"""Inference for the assistant: the Lang-UNet checkpoint run on numpy when it can be, else torch.

`load_inference(path)` reads the checkpoint without torch (cardbot.torchfile) and, when the
numpy network computes its config (np_lang_unet.supports), returns a LoadedModel whose model is
that network; otherwise it falls back to checkpoint.load_model (torch). `predict()` takes
either. Training, evaluation and the benchmarks of the model keep using the torch model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from .. import inference
from ..language import Vocabulary, tokenize
from .checkpoint import FORMAT, VERSION, LoadedModel, WeightsError
from .config import LangUNetConfig
from .grid import SceneObject, rasterise_np
from .np_lang_unet import NpLangUNet, supports



def head_names(n_heads: int, second_anchor: bool = False) -> tuple[str, ...]:
    """What each attention head is for: the object to move, the anchor (and with `second_anchor`
    the second one, LangUNetConfig.second_anchor: head 2), then the relation."""
    anchors = ("anchor object", "second anchor") if second_anchor else ("anchor object",)
    return ("start object", *anchors, *[f"relation {k}" for k in range(1, n_heads - len(anchors))])


@dataclass(frozen=True)
class Prediction:
    """What the network says about one instruction on one scene (numpy, from either network)."""
    start_board: tuple[float, float]
    end_board: tuple[float, float]
    tokens: tuple[str, ...]  # as the model saw them (numbers as digits)
    unknown: tuple[str, ...]  # words the vocabulary lacks (read as <unk>)
    attention: np.ndarray  # (heads, T), rows sum to 1
    heat_start: np.ndarray  # (H, W), row 0 = top of the board
    heat_end: np.ndarray  # (H, W)
    end_mass: float | None = None  # end_anchor models: the anchor end's probability when it was used
    end_on_table: bool = False  # that end is a place on the table ("the top left corner"), not read off the cards


class NumpyModel:
    """The numpy network with the torch model's `config` (what the assistant reads from a model)."""

    def __init__(self, config: LangUNetConfig, states: list[dict]):
        self.config = config
        self.net = NpLangUNet(config.to_dict(), states)


def load_inference(path: Path | str) -> LoadedModel:
    from .. import torchfile

    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"weights file {path} not found; train one with `cardbot train blocks` or pass --weights")
    if inference.backend() == "torch":
        from .checkpoint import load_model

        return load_model(path)
    try:
        ckpt = torchfile.load(path)
    except torchfile.TorchFileError as e:
        raise WeightsError(f"{path} is not a loadable weights file ({str(e)[:120]}); retrain or re-download it") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise WeightsError(f"{path} is not a cardbot Lang-UNet checkpoint (no format '{FORMAT}')")
    if ckpt.get("version") != VERSION:
        raise WeightsError(f"{path} has checkpoint version {ckpt.get('version')}; this cardbot reads {VERSION}")
    try:
        config = LangUNetConfig.from_dict(ckpt["model_config"])
        if not supports(config.to_dict()):
            from .checkpoint import load_model

            return load_model(path)
        members = int(ckpt.get("members", 1))
        sd = ckpt["state_dict"]
        if members > 1:
            states = [{k[len(f"members.{m}."):]: v for k, v in sd.items() if k.startswith(f"members.{m}.")}
                      for m in range(members)]
        else:
            states = [dict(sd)]
        model = NumpyModel(config, states)
        vocab = Vocabulary(tuple(ckpt["vocabulary"]))
    except (KeyError, TypeError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise WeightsError(f"{path}: checkpoint does not match the model ({first[:120]}); retrain it") from None
    meta = {k: v for k, v in ckpt.items() if k not in ("state_dict", "optimizer", "rng")}
    return LoadedModel(model, vocab, meta)


def predict(loaded: LoadedModel, instruction: str, objects: Sequence[SceneObject]) -> Prediction:
    """One instruction on one scene, with whichever network `loaded` holds."""
    if not isinstance(loaded.model, NumpyModel):
        from .predict import predict as predict_torch

        return predict_torch(loaded, instruction, objects)
    words = [t.text for t in tokenize(instruction)] or ["<unk>"]
    ids, unknown = loaded.vocab.encode(words, repair=True)  # typos read as `say` reads them
    c = loaded.model.config
    x, s, f = rasterise_np(c.grid(), objects, c.n_identities)
    out = loaded.model.net(np.asarray(ids, dtype=np.int64), x, s, f)
    return Prediction((float(out.start[0]), float(out.start[1])), (float(out.end[0]), float(out.end[1])),
                      tuple(words), tuple(unknown), out.attention, out.heat_start, out.heat_end, out.end_mass,
                      out.end_on_table)
