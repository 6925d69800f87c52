"""IndexNet: a tiny CNN that reads a card's corner index (rank and suit) from a small colour crop.

Imports only torch. The checkpoint carries its own config and class lists, so the network is
rebuilt from the file alone.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from ..cards import RANKS, SUITS

NONE_CLASS = "none"  # the crop shows no index (a blank corner, pips, a sideways index)
RANK_CLASSES = RANKS + (NONE_CLASS,)  # 14 outputs
SUIT_CLASSES = SUITS + (NONE_CLASS,)  # 5 outputs


@dataclass(frozen=True)
class IndexNetConfig:
    crop_w_px: int = 28  # crop width (14 mm of card at 2 px/mm)
    crop_h_px: int = 56  # crop height (28 mm of card)
    widths: tuple[int, int, int] = (16, 32, 64)  # channels of the three conv stages
    hidden: int = 96  # width of the shared fully connected layer
    dropout: float = 0.2  # before the heads, training only


class IndexNet(nn.Module):
    def __init__(self, config: IndexNetConfig = IndexNetConfig()):
        super().__init__()
        self.config = config
        c1, c2, c3 = config.widths

        def block(cin: int, cout: int) -> list[nn.Module]:
            return [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]

        self.features = nn.Sequential(
            *block(3, c1), nn.MaxPool2d(2),  # (B, c1, H/2, W/2)
            *block(c1, c2), *block(c2, c2), nn.MaxPool2d(2),  # (B, c2, H/4, W/4)
            *block(c2, c3), nn.MaxPool2d(2),  # (B, c3, H/8, W/8)
        )
        flat = c3 * (config.crop_h_px // 8) * (config.crop_w_px // 8)
        self.shared = nn.Sequential(nn.Flatten(), nn.Linear(flat, config.hidden), nn.ReLU(inplace=True),
                                    nn.Dropout(config.dropout))
        self.rank_head = nn.Linear(config.hidden, len(RANK_CLASSES))
        self.suit_head = nn.Linear(config.hidden, len(SUIT_CLASSES))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: (B, 3, H, W) normalised crops -> (rank logits (B, 14), suit logits (B, 5))."""
        z = self.shared(self.features(x))  # (B, hidden)
        return self.rank_head(z), self.suit_head(z)


def fused_for_inference(model: IndexNet) -> nn.Module:
    """A copy of an eval-mode IndexNet with each BatchNorm folded into the conv before it (the
    same outputs, about a tenth less work per crop); for inference only."""
    import copy

    fused = copy.deepcopy(model).eval()
    fused.features = nn.Sequential(*fold_batchnorms(list(fused.features)))
    return fused.eval()


def fold_batchnorms(layers: list[nn.Module]) -> list[nn.Module]:
    """The layers with each eval-mode BatchNorm that follows a conv folded into that conv."""
    out: list[nn.Module] = []
    for layer in layers:
        if isinstance(layer, nn.BatchNorm2d) and out and isinstance(out[-1], nn.Conv2d):
            conv = out[-1]
            scale = layer.weight / torch.sqrt(layer.running_var + layer.eps)  # (C,)
            new = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                            conv.padding, bias=True)
            with torch.no_grad():
                new.weight.copy_(conv.weight * scale[:, None, None, None])
                bias = conv.bias if conv.bias is not None else torch.zeros_like(layer.running_mean)
                new.bias.copy_(layer.bias + (bias - layer.running_mean) * scale)
            out[-1] = new
            continue
        out.append(layer)
    return out


def normalise_crops(crops_bgr: torch.Tensor) -> torch.Tensor:
    """(B, H, W, 3) uint8 BGR -> (B, 3, H, W) float, each crop scaled by its own brightness and
    contrast (one mean and std over all channels, so the red/black colour ratio survives)."""
    x = crops_bgr.permute(0, 3, 1, 2).float() / 255.0  # (B, 3, H, W)
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    std = x.std(dim=(1, 2, 3), keepdim=True).clamp_min(0.02)
    return (x - mean) / std


def checkpoint_dict(model: IndexNet, meta: dict) -> dict:
    return {"kind": "cardbot-index-net", "version": 1, "config": asdict(model.config),
            "rank_classes": list(RANK_CLASSES), "suit_classes": list(SUIT_CLASSES),
            "state_dict": model.state_dict(), "meta": meta}


def model_from_checkpoint(ckpt: dict) -> IndexNet:
    """Rebuild the network from a checkpoint dict; raise ValueError saying what does not fit."""
    if not isinstance(ckpt, dict) or ckpt.get("kind") != "cardbot-index-net":
        raise ValueError("not a cardbot index-net checkpoint (no kind 'cardbot-index-net')")
    if tuple(ckpt.get("rank_classes", ())) != RANK_CLASSES or tuple(ckpt.get("suit_classes", ())) != SUIT_CLASSES:
        raise ValueError("checkpoint class lists differ from this cardbot's ranks and suits")
    cfg = dict(ckpt["config"])
    cfg["widths"] = tuple(cfg["widths"])
    model = IndexNet(IndexNetConfig(**cfg))
    model.load_state_dict(ckpt["state_dict"])
    model.eval()
    return model
