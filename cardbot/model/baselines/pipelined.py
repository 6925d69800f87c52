"""The pipelined models, which read the object list (positions, kinds, sizes) from a detector.

Lang-UNet: cardbot's Lang-UNet (cardbot/model/lang_unet.py), the scene rasterised on its grid
(model/grid.py), wrapped to the baselines' Batch; trained with the paper's MAE on the
soft-argmax points plus cardbot's cross-entropy on the label's cell (TrainConfig.ce_weight = 1).
Lang-FCNet: the same instruction encoder (embedding, 2-layer BiLSTM, attention heads); the scene
is the detector's list of objects, each entry [x, y, size, U1, U2] (U1, U2: its kind's e_1- and
e_2-score, the list form of the paper's correlation maps), and the U-Net is replaced by fully
connected layers (5 + 2D -> 64 -> 64 -> 2) applied to every entry with e_3, e_4 appended. Their two
outputs per entry, plus the entry's U1 and U2, go through the list's counterpart of the spatial
softmax (a softmax over the real objects) and the soft-argmax (the probability-weighted mean of the
entries' positions): the start, and the anchor of the end. The end adds an offset read from e_3, e_4
by fully connected layers (2D -> 64 -> 2); no hard-coded offsets. This follows the authors' public
Lang-FCNet (per-object dense layers, softmax over the object list, weighted sum of positions).
A single FC net over the flattened, padded list (an earlier version here) cannot copy one entry's
coordinates to its output and stayed under 1 % start TA on Blocks (see the model's docstring).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..grid import SceneTensors, rasterise
from ..lang_unet import InstructionEncoder, LangUNet, LangUNetConfig
from ...errors import BadInput
from .common import BaselineOutput, Batch, ModelSpec, mlp, regression_loss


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
    """Object list + fully connected layers instead of the grid + U-Net.

    Why not one FC net over the flattened list: its output would have to multiply each entry's
    U1 by that entry's x, y and add them up, which ReLU layers only approximate; trained on
    Blocks for 300 s it fit the training loss (1.57 -> 0.24) but reached 0.4 % start TA on val
    (3.7 % on training scenes). Scoring every entry with the same FC layers and reading the
    position off by a softmax over the list makes the selection exact, as in the Lang-UNet.
    """

    trainable = True

    def __init__(self, spec: ModelSpec, hidden: int = 64):
        super().__init__()
        self.spec = spec
        c = LangUNetConfig(vocab_size=spec.vocab_size, n_identities=spec.n_identities, embed_dim=spec.embed_dim,
                           lstm_hidden=spec.hidden, heads=4, dropout=0.1)
        self.encoder = InstructionEncoder(c)
        self.select_start = nn.Linear(spec.embed_dim, spec.n_identities)  # e_1 -> a score per kind
        self.select_anchor = nn.Linear(spec.embed_dim, spec.n_identities)  # e_2 -> a score per kind
        self.score = mlp([5 + 2 * spec.embed_dim, hidden, hidden, 2])  # one list entry + e_3, e_4 -> 2 logits
        self.offset = mlp([2 * spec.embed_dim, hidden, 2])  # e_3, e_4 -> end minus anchor (board units)

    def forward(self, batch: Batch) -> BaselineOutput:
        n = batch.positions.shape[1]
        if n > self.spec.max_objects:
            raise BadInput(f"a scene has {n} objects; this Lang-FCNet is sized for at most {self.spec.max_objects}: "
                           "drop objects or train a model with a larger max_objects")
        if not bool(batch.obj_mask.any(1).all()):
            raise BadInput("a scene has no objects; Lang-FCNet picks its start and anchor among the detected objects")
        heads, _, attn = self.encoder(batch.tokens, batch.token_mask)  # (B, 4, D), _, (B, 4, T)
        u1 = torch.einsum("bnk,bk->bn", batch.identities, self.select_start(heads[:, 0]))  # (B, N)
        u2 = torch.einsum("bnk,bk->bn", batch.identities, self.select_anchor(heads[:, 1]))  # (B, N)
        objs = torch.cat([batch.positions, batch.sizes[..., None], u1[..., None], u2[..., None]], -1)  # (B, N, 5)
        rel = heads[:, 2:].flatten(1)  # (B, 2D): e_3, e_4
        logits = self.score(torch.cat([objs, rel[:, None].expand(-1, n, -1)], -1))  # (B, N, 2)
        logits = logits + torch.stack([u1, u2], -1)  # the selection scores also reach the softmax directly
        logits = logits.masked_fill(~batch.obj_mask[..., None], float("-inf"))  # padding entries get weight 0
        prob = logits.softmax(1)  # (B, N, 2): over the list, like the spatial softmax over the grid
        pts = torch.einsum("bnk,bnc->bkc", prob, batch.positions)  # (B, 2, 2): start, anchor
        start = pts[:, 0]  # (B, 2)
        if self.spec.predicts_end:
            end = pts[:, 1] + self.offset(rel)  # (B, 2)
        else:
            end = start
        return BaselineOutput(start, end, {"attention": attn, "objects": prob})

    loss = staticmethod(regression_loss)
