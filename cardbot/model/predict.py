"""One instruction + one scene -> start, end, the attention per head and both heat maps."""

from __future__ import annotations

from typing import Sequence

import torch

from ..language import tokenize
from .checkpoint import LoadedModel
from .grid import SceneObject, rasterise, scene_tensors

from .runtime import Prediction, head_names  # where they live: neither needs torch

__all__ = ["Prediction", "head_names", "predict"]


@torch.inference_mode()  # no autograd bookkeeping at all: less per-op overhead than no_grad
def predict(loaded: LoadedModel, instruction: str, objects: Sequence[SceneObject]) -> Prediction:
    words = [t.text for t in tokenize(instruction)] or ["<unk>"]
    ids, unknown = loaded.vocab.encode(words, repair=True)  # typos read as `say` reads them
    tokens = torch.tensor([ids], dtype=torch.long)  # (1, T)
    mask = torch.ones_like(tokens, dtype=torch.bool)  # (1, T)
    model = loaded.model
    x, s, f = rasterise(model.config.grid(), scene_tensors([list(objects)], model.config.n_identities))
    out = model(tokens, mask, x, s, f)
    mass, on_table = None, False
    if out.anchor is not None and float(out.anchor.gate_logit[0]) > model.config.anchor_gate:  # the end it used
        mass = float(out.anchor.confidence[0])
        on_table = bool(out.anchor.anchor_weights[0, :, -1].min() > 0.5)  # hard choices: both slots the table
    return Prediction(tuple(out.start[0].tolist()), tuple(out.end[0].tolist()), tuple(words), tuple(unknown),
                      out.attention[0].numpy(), out.heat_start[0].numpy(), out.heat_end[0].numpy(), mass, on_table)
