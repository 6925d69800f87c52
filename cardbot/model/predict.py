"""One instruction + one scene -> start, end, the attention per head and both heat maps."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from ..language import tokenize
from .checkpoint import LoadedModel
from .grid import SceneObject, rasterise, scene_tensors

from .runtime import head_names  # where it lives: naming the heads needs no torch

__all__ = ["Prediction", "head_names", "predict"]


@dataclass(frozen=True)
class Prediction:
    start_board: tuple[float, float]
    end_board: tuple[float, float]
    tokens: tuple[str, ...]  # as the model saw them (numbers as digits)
    unknown: tuple[str, ...]  # words the vocabulary lacks (read as <unk>)
    attention: torch.Tensor  # (heads, T) per token, rows sum to 1
    heat_start: torch.Tensor  # (H, W) probabilities, row 0 = top of the board
    heat_end: torch.Tensor  # (H, W)
    end_mass: float | None = None  # end_anchor models: the anchor end's probability when it was used


@torch.no_grad()
def predict(loaded: LoadedModel, instruction: str, objects: Sequence[SceneObject]) -> Prediction:
    words = [t.text for t in tokenize(instruction)] or ["<unk>"]
    ids, unknown = loaded.vocab.encode(words, repair=True)  # typos read as `say` reads them
    tokens = torch.tensor([ids], dtype=torch.long)  # (1, T)
    mask = torch.ones_like(tokens, dtype=torch.bool)  # (1, T)
    model = loaded.model
    x, s, f = rasterise(model.config.grid(), scene_tensors([list(objects)], model.config.n_identities))
    out = model(tokens, mask, x, s, f)
    mass = None
    if out.anchor is not None and float(out.anchor.gate_logit[0]) > 0:
        mass = float(out.anchor.confidence[0])
    return Prediction(tuple(out.start[0].tolist()), tuple(out.end[0].tolist()), tuple(words), tuple(unknown),
                      out.attention[0], out.heat_start[0], out.heat_end[0], mass)
