"""The two trivial rows of Table I (from Bisk et al. 2016): nothing to train.

Center: start and end at the board's centre (0, 0), the same numbers for both, as in the paper.
Random: start and end uniform on the board [-1, 1]^2, from a seeded generator (repeatable).
"""

from __future__ import annotations

import torch
import torch.nn as nn

from .common import BaselineOutput, Batch, ModelSpec


class Center(nn.Module):
    trainable = False

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec

    def forward(self, batch: Batch) -> BaselineOutput:
        zero = torch.zeros(len(batch), 2, device=batch.start.device)  # (B, 2)
        return BaselineOutput(zero, zero, {})


class Random(nn.Module):
    trainable = False

    def __init__(self, spec: ModelSpec, seed: int = 0):
        super().__init__()
        self.spec = spec
        self.gen = torch.Generator().manual_seed(seed)

    def forward(self, batch: Batch) -> BaselineOutput:
        pts = torch.rand(len(batch), 2, 2, generator=self.gen) * 2 - 1  # (B, 2 points, 2)
        pts = pts.to(batch.start.device)
        return BaselineOutput(pts[:, 0], pts[:, 1] if self.spec.predicts_end else pts[:, 0], {})
