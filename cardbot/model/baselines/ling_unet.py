"""LSTM+UNet: Ling-UNet (Misra et al. 2018) end to end from the rendered image of the scene.

Image encoder: 3 stride-2 Conv5x5 (16 channels; 48 -> 24 -> 12 -> 6 px). The instruction's last
LSTM state is split in 3 parts; each part, through a Linear, becomes a 1x1 kernel (16 -> 16)
applied to that level's feature map (the "language kernels" on the skip connections). The
decoder goes back up with transposed convolutions, concatenating each filtered level, to 2 maps
(start, end) at full resolution; a spatial softmax and soft-argmax over the pixel centres give
the points. Trained from scratch (no ImageNet weights here).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .common import BaselineOutput, Batch, ModelSpec, TextLSTM, regression_loss, render, soft_argmax


class LingUNet(nn.Module):
    trainable = True

    def __init__(self, spec: ModelSpec, channels: int = 16, levels: int = 3):
        super().__init__()
        self.spec = spec
        self.text = TextLSTM(spec, layers=2)
        c = channels
        self.down = nn.ModuleList(nn.Conv2d(3 if i == 0 else c, c, 5, stride=2, padding=2) for i in range(levels))
        part = self.text.out_dim // levels
        self.parts = [part * i for i in range(levels + 1)]
        self.kernels = nn.ModuleList(nn.Linear(part, c * c) for _ in range(levels))
        self.up = nn.ModuleList(nn.ConvTranspose2d(c if i == 0 else 2 * c, c, 5, stride=2, padding=2,
                                                   output_padding=1) for i in range(levels))
        self.out = nn.Conv2d(c, 2, 1)
        self.channels = c

    def forward(self, batch: Batch) -> BaselineOutput:
        _, q = self.text(batch.tokens, batch.token_mask)  # (B, H)
        h = render(batch, self.spec)  # (B, 3, R, R)
        b, c = h.shape[0], self.channels
        filtered = []
        for i, conv in enumerate(self.down):
            h = F.relu(conv(h))  # (B, c, R / 2^(i+1), .)
            k = self.kernels[i](q[:, self.parts[i]:self.parts[i + 1]]).view(b, c, c)  # (B, c_out, c_in)
            g = torch.einsum("boi,bihw->bohw", k, h)  # (B, c, ., .): a 1x1 convolution per example
            filtered.append(F.normalize(g, dim=1))
        x = filtered.pop()
        for i, up in enumerate(self.up):
            x = F.relu(up(x))  # doubles the side
            if filtered:
                x = torch.cat([x, filtered.pop()], 1)  # (B, 2c, ., .)
        logits = self.out(x)  # (B, 2, R, R)
        r, ext = self.spec.image_size, self.spec.image_extent
        xs = (torch.arange(r, device=logits.device) + 0.5) * (2 * ext / r) - ext  # (R,)
        pts, prob = soft_argmax(logits, xs, xs.flip(0))  # (B, 2, 2)
        end = pts[:, 1] if self.spec.predicts_end else pts[:, 0]
        return BaselineOutput(pts[:, 0], end, {"heat": prob})

    loss = staticmethod(regression_loss)
