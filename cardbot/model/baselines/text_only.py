"""LSTM (text only; Johnson et al. 2017's blind baseline): the top layer's last LSTM state
-> MLP -> start (and end). It sees no scene, so it can only learn the labels' bias.
Size: embedding 32, 2-layer LSTM 64, MLP 64-128-4 (about 75k weights with a 300-word vocabulary)."""

from __future__ import annotations

import torch.nn as nn

from .common import BaselineOutput, Batch, ModelSpec, TextLSTM, mlp, points, regression_loss


class TextOnlyLSTM(nn.Module):
    trainable = True

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec
        self.text = TextLSTM(spec, layers=2)
        self.head = mlp([self.text.out_dim, 128, 4])

    def forward(self, batch: Batch) -> BaselineOutput:
        _, q = self.text(batch.tokens, batch.token_mask)  # (B, H)
        return points(self.head(q), self.spec)  # start, end (B, 2) each

    loss = staticmethod(regression_loss)
