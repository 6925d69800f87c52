"""The pipelined models, which read the object list (positions, kinds, sizes) from a detector.

Lang-UNet: cardbot's Lang-UNet (cardbot/model/lang_unet.py), the scene rasterised on its grid
(model/grid.py), wrapped to the baselines' Batch; trained with the paper's MAE on the
soft-argmax points plus cardbot's cross-entropy on the label's cell (TrainConfig.ce_weight = 1).
Lang-FCNet: the same instruction encoder (embedding, 2-layer BiLSTM, attention heads); each
object becomes [x, y, size, e_1-score of its kind, e_2-score of its kind] (5 numbers), the
list padded to max_objects, concatenated with heads e_3, e_4, through fully connected layers
(256, 256) to start (and end): the list instead of the grid, FC layers instead of the U-Net.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..grid import SceneTensors, rasterise
from ..lang_unet import InstructionEncoder, LangUNet, LangUNetConfig
from .common import BaselineOutput, Batch, ModelSpec, mlp, points, regression_loss


def lang_unet_config(spec: ModelSpec, **overrides) -> LangUNetConfig:
    """cardbot's default Lang-UNet sized for the dataset (13 x 13 grid of 1/6-unit cells)."""
    return LangUNetConfig(vocab_size=spec.vocab_size, n_identities=spec.n_identities, **overrides)


class LangUNetModel(nn.Module):
    trainable = True
    ce_weight = 1.0

    def __init__(self, spec: ModelSpec, config: LangUNetConfig | None = None):
        super().__init__()
        self.spec = spec
        self.net = LangUNet(config or lang_unet_config(spec))

    def forward(self, batch: Batch) -> BaselineOutput:
        c = self.net.config
        scene = SceneTensors(batch.positions, batch.identities, batch.sizes, batch.obj_mask)
        x, s, f = rasterise(c.grid(), SceneTensors(*(t.cpu() for t in (scene.positions, scene.identities,
                                                                        scene.sizes, scene.mask))))
        dev = batch.tokens.device
        out = self.net(batch.tokens, batch.token_mask, x.to(dev), s.to(dev), f.to(dev))
        end = out.end if self.spec.predicts_end else out.start
        return BaselineOutput(out.start, end, {"logits": out.logits})

    def loss(self, out: BaselineOutput, batch: Batch) -> torch.Tensor:
        loss = regression_loss(out, batch)
        grid = self.net.config.grid()
        logits = out.aux["logits"].flatten(2)  # (B, 2, HW)
        row, col = grid.cell_of(batch.start.cpu())
        ce = F.cross_entropy(logits[:, 0], (row * grid.width + col).to(logits.device))
        if self.spec.predicts_end and bool(batch.has_end.any()):
            row, col = grid.cell_of(batch.end.cpu())
            ce_end = F.cross_entropy(logits[:, 1], (row * grid.width + col).to(logits.device), reduction="none")
            ce = ce + (ce_end * batch.has_end.float()).mean()
        return loss + self.ce_weight * ce


class LangFCNet(nn.Module):
    trainable = True

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec
        c = LangUNetConfig(vocab_size=spec.vocab_size, n_identities=spec.n_identities, embed_dim=spec.embed_dim,
                           lstm_hidden=spec.hidden, heads=4, dropout=0.1)
        self.encoder = InstructionEncoder(c)
        self.select_start = nn.Linear(spec.embed_dim, spec.n_identities)  # e_1 -> a score per kind
        self.select_anchor = nn.Linear(spec.embed_dim, spec.n_identities)  # e_2 -> a score per kind
        self.head = mlp([5 * spec.max_objects + 2 * spec.embed_dim, 256, 256, 4])

    def forward(self, batch: Batch) -> BaselineOutput:
        heads, _, attn = self.encoder(batch.tokens, batch.token_mask)  # (B, 4, D), _, (B, 4, T)
        n = batch.positions.shape[1]
        if n > self.spec.max_objects:
            raise ValueError(f"a scene has {n} objects; this Lang-FCNet is sized for {self.spec.max_objects}")
        sel1 = torch.einsum("bnk,bk->bn", batch.identities, self.select_start(heads[:, 0]))  # (B, N)
        sel2 = torch.einsum("bnk,bk->bn", batch.identities, self.select_anchor(heads[:, 1]))  # (B, N)
        objs = torch.cat([batch.positions, batch.sizes[..., None], sel1[..., None], sel2[..., None]], -1)  # (B, N, 5)
        objs = objs * batch.obj_mask[..., None].float()
        objs = F.pad(objs, (0, 0, 0, self.spec.max_objects - n))  # (B, max_objects, 5)
        rel = heads[:, 2:].flatten(1)  # (B, 2D)
        out = points(self.head(torch.cat([objs.flatten(1), rel], 1)), self.spec)
        return BaselineOutput(out.start, out.end, {"attention": attn})

    loss = staticmethod(regression_loss)
