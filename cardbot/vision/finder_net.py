"""The card finder network: a small fully convolutional net that marks every card's centre on a
shrunk frame (a heat map at 1/4 of its input) and, at each centre, the card's long-axis direction
and half sizes, like CenterNet (Zhou et al. 2019, "Objects as Points") for one class.

Why: the edge-based stages of the detector need a card's borders or its white face to stand out;
a white card on a white table, or a card half under two others, shows neither, but its ink and
shape still say where it is. The network only proposes outlines; the detector snaps them onto
the edges and judges them like its other guesses (localise.py), so where edges exist they decide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .finder_maps import OUT_CHANNELS


def _block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class _Res(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        self.a = _block(c, c)
        self.b = nn.Sequential(nn.Conv2d(c, c, 3, 1, 1, bias=False), nn.BatchNorm2d(c))

    def forward(self, x):
        return F.relu(x + self.b(self.a(x)))


@dataclass(frozen=True)
class FinderConfig:
    width: int = 32  # channels at stride 4 (x1.5 at 8, x2 at 16)

    def to_dict(self) -> dict:
        return {"width": self.width}


class FinderNet(nn.Module):
    """(B, 3, H, W) BGR in [0, 1] -> (B, OUT_CHANNELS, ceil(H / 4), ceil(W / 4)) raw maps."""

    def __init__(self, config: FinderConfig = FinderConfig()):
        super().__init__()
        c4, c8, c16 = config.width, config.width * 3 // 2, config.width * 2
        self.config = config
        self.s4 = nn.Sequential(_block(3, 16, 2), _block(16, c4, 2), _Res(c4))
        self.s8 = nn.Sequential(_block(c4, c8, 2), _Res(c8))
        self.s16 = nn.Sequential(_block(c8, c16, 2), _Res(c16), _Res(c16))  # sees a whole card and its neighbours
        self.lat16 = nn.Conv2d(c16, c8, 1)
        self.mix8 = _block(c8, c8)
        self.lat8 = nn.Conv2d(c8, c4, 1)
        self.mix4 = _block(c4, c4)
        self.head = nn.Sequential(_block(c4, c4), nn.Conv2d(c4, OUT_CHANNELS, 1))
        with torch.no_grad():  # start with few centres everywhere (CenterNet's prior)
            self.head[-1].bias[0] = -2.19

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f4 = self.s4(x - 0.5)
        f8 = self.s8(f4)
        f16 = self.s16(f8)
        u8 = self.mix8(f8 + F.interpolate(self.lat16(f16), size=f8.shape[-2:], mode="bilinear", align_corners=False))
        u4 = self.mix4(f4 + F.interpolate(self.lat8(u8), size=f4.shape[-2:], mode="bilinear", align_corners=False))
        return self.head(u4)


def to_input(small_bgr: np.ndarray) -> torch.Tensor:
    """(1, 3, h, w) float tensor of a shrunk uint8 frame."""
    return torch.from_numpy(np.ascontiguousarray(small_bgr.transpose(2, 0, 1))).float().div_(255.0)[None]


def fused_for_inference(net: FinderNet) -> FinderNet:
    """A copy of an eval-mode FinderNet with each BatchNorm folded into its conv (same outputs)."""
    import copy

    from .index_net import fold_batchnorms

    fused = copy.deepcopy(net).eval()
    for module in list(fused.modules()):
        if isinstance(module, nn.Sequential):
            layers = fold_batchnorms(list(module))
            for k in list(module._modules):
                del module._modules[k]
            for k, layer in enumerate(layers):
                module.add_module(str(k), layer)
    return fused


def load_finder(path: str | Path) -> FinderNet:
    """The finder network saved by train_finder.py (weights_only)."""
    ck = torch.load(str(path), map_location="cpu", weights_only=True)
    net = FinderNet(FinderConfig(**ck["config"]))
    net.load_state_dict(ck["state_dict"])
    return net.eval()


def macs(config: FinderConfig = FinderConfig(), hw: tuple[int, int] = (180, 320)) -> float:
    """Multiply-accumulates of one forward pass (for the model card)."""
    total = 0.0
    net = FinderNet(config)
    h, w = hw

    def hook(m, _inp, out):
        nonlocal total
        total += m.weight.numel() * out.shape[-1] * out.shape[-2] / max(m.groups, 1)

    hs = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        net.eval()(torch.zeros(1, 3, h, w))
    for x in hs:
        x.remove()
    return total if not math.isnan(total) else 0.0
