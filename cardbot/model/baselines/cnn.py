"""The end-to-end baselines of Johnson et al. (2017) on a rendered top-down image of the scene.

LSTM+CNN: last LSTM state and flattened CNN features, concatenated -> MLP -> start (and end).
LSTM+CNN+SA: stacked attention (Yang et al. 2016, two hops): the question vector attends over
the CNN's feature cells, the attended feature is added to it, twice; then an MLP.
The CNN is 3 stride-2 Conv5x5 layers (3-16-32-32 channels; 48 px -> 6 x 6 cells), trained from
scratch: the paper's ResNet features need ImageNet weights that cannot be downloaded here. The
SA model gets each cell's board (x, y) appended to its features, so that attending to a place
can tell the MLP where that place is.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .common import BaselineOutput, Batch, ModelSpec, TextLSTM, mlp, points, regression_loss, render


class ImageCNN(nn.Module):
    def __init__(self, channels=(16, 32, 32)):
        super().__init__()
        c_in = (3,) + tuple(channels[:-1])
        self.convs = nn.ModuleList(nn.Conv2d(a, b, 5, stride=2, padding=2) for a, b in zip(c_in, channels))
        self.out_channels = channels[-1]

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        h = img  # (B, 3, R, R)
        for conv in self.convs:
            h = F.relu(conv(h))  # halves the side each time
        return h  # (B, C, R/8, R/8)


class LSTMCNN(nn.Module):
    trainable = True

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec
        self.text = TextLSTM(spec, layers=2)
        self.cnn = ImageCNN()
        cells = (spec.image_size // 8) ** 2
        self.head = mlp([self.text.out_dim + self.cnn.out_channels * cells, 256, 4])

    def forward(self, batch: Batch) -> BaselineOutput:
        _, q = self.text(batch.tokens, batch.token_mask)  # (B, H)
        v = self.cnn(render(batch, self.spec)).flatten(1)  # (B, C * cells)
        return points(self.head(torch.cat([q, v], 1)), self.spec)

    loss = staticmethod(regression_loss)


class LSTMCNNSA(nn.Module):
    trainable = True

    def __init__(self, spec: ModelSpec, hops: int = 2, att_dim: int = 64):
        super().__init__()
        self.spec = spec
        self.text = TextLSTM(spec, layers=2)
        self.cnn = ImageCNN()
        d = self.text.out_dim
        self.project = nn.Linear(self.cnn.out_channels + 2, d)  # cell feature (+ its x, y) -> question space
        self.w_image = nn.ModuleList(nn.Linear(d, att_dim) for _ in range(hops))
        self.w_question = nn.ModuleList(nn.Linear(d, att_dim) for _ in range(hops))
        self.w_score = nn.ModuleList(nn.Linear(att_dim, 1) for _ in range(hops))
        self.head = mlp([d, 128, 4])

    def forward(self, batch: Batch) -> BaselineOutput:
        _, u = self.text(batch.tokens, batch.token_mask)  # (B, d)
        f = self.cnn(render(batch, self.spec))  # (B, C, h, w)
        b, _, h, w = f.shape
        ys, xs = torch.meshgrid(torch.linspace(1, -1, h, device=f.device), torch.linspace(-1, 1, w, device=f.device),
                                indexing="ij")  # (h, w) each: board coordinates of the cells
        coords = torch.stack([xs, ys])[None].expand(b, -1, -1, -1)  # (B, 2, h, w)
        v = self.project(torch.cat([f, coords], 1).flatten(2).transpose(1, 2))  # (B, hw, d)
        att = None
        for wi, wq, ws in zip(self.w_image, self.w_question, self.w_score):
            a = torch.tanh(wi(v) + wq(u)[:, None])  # (B, hw, att_dim)
            att = F.softmax(ws(a).squeeze(-1), -1)  # (B, hw)
            u = u + (att[..., None] * v).sum(1)  # (B, d): the refined query
        out = points(self.head(u), self.spec)
        return BaselineOutput(out.start, out.end, {"attention": att})

    loss = staticmethod(regression_loss)
