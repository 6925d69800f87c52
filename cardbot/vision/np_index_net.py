"""IndexNet inference in numpy: the corner-index reader of index_net.py without importing torch.

The checkpoint (read by cardbot.torchfile) is folded once: each BatchNorm into the conv before
it, as index_net.fused_for_inference does. The outputs match the torch network to float
rounding (tests/test_np_runtime.py).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from ..model.np_lang_unet import softmax

BN_EPS = 1e-5  # torch's BatchNorm2d default, which IndexNet uses


# IndexNet.features, layer by layer: a conv (its BatchNorm and ReLU follow at +1, +2) or a pool
LAYOUT = (("conv", 0), ("pool", 3), ("conv", 4), ("conv", 7), ("pool", 10), ("conv", 11), ("pool", 14))


def supports(ckpt: Mapping) -> bool:
    """Whether the checkpoint has exactly the layers this module computes."""
    sd = ckpt.get("state_dict", {})
    want = {f"features.{i}.weight" for kind, i in LAYOUT if kind == "conv"}
    want |= {f"features.{i + 1}.{n}" for kind, i in LAYOUT if kind == "conv"
             for n in ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")}
    want |= {f"{m}.{n}" for m in ("shared.1", "rank_head", "suit_head") for n in ("weight", "bias")}
    return ckpt.get("kind") == "cardbot-index-net" and set(sd) == want


class NpIndexNet:
    """Conv3x3-BN-ReLU stages with 2x2 max pooling, a shared ReLU layer, rank and suit heads."""

    def __init__(self, ckpt: Mapping):
        if not supports(ckpt):
            raise ValueError("this identifier checkpoint needs the torch network")
        sd = {k: np.asarray(v) for k, v in ckpt["state_dict"].items()}
        self.stages: list[tuple] = []  # ("conv", w, b) with the BatchNorm folded in | ("pool",)
        for kind, i in LAYOUT:
            if kind == "pool":
                self.stages.append(("pool",))
                continue
            self.stages.append(("conv",) + fold_conv_bn(sd, f"features.{i}.weight", f"features.{i + 1}"))
        f32 = lambda k: sd[k].astype(np.float32)  # noqa: E731
        self.fc = (f32("shared.1.weight"), f32("shared.1.bias"))
        self.rank = (f32("rank_head.weight"), f32("rank_head.bias"))
        self.suit = (f32("suit_head.weight"), f32("suit_head.bias"))

    def probabilities(self, crops_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, H, W, 3) uint8 -> (rank probs (N, 14), suit probs (N, 5)), float64."""
        x = np.ascontiguousarray(crops_bgr).astype(np.float32).transpose(0, 3, 1, 2) / 255.0  # (N, 3, H, W)
        n = x.shape[0]
        flat = x.reshape(n, -1)
        mean = flat.mean(1)
        std = np.maximum(flat.std(1, ddof=1), 0.02)  # torch's std is the unbiased one
        x = (x - mean[:, None, None, None]) / std[:, None, None, None]
        z = np.ascontiguousarray(x.transpose(1, 0, 2, 3))  # (C, N, H, W): channels first for the products
        for stage in self.stages:
            if stage[0] == "conv":
                z = np.maximum(conv3x3(z, stage[1], stage[2]), 0)
            else:
                c, b, h, w = z.shape
                z = z[:, :, :h // 2 * 2, :w // 2 * 2].reshape(c, b, h // 2, 2, w // 2, 2).max(axis=(3, 5))
        feats = z.transpose(1, 0, 2, 3).reshape(n, -1)  # (N, C*H*W) in torch's flatten order
        hidden = np.maximum(feats @ self.fc[0].T + self.fc[1], 0)  # (N, hidden)
        rank = hidden @ self.rank[0].T + self.rank[1]
        suit = hidden @ self.suit[0].T + self.suit[1]
        return softmax(rank, 1).astype(np.float64), softmax(suit, 1).astype(np.float64)


def fold_conv_bn(sd: Mapping[str, np.ndarray], weight_key: str, bn: str) -> tuple[np.ndarray, np.ndarray]:
    """(weight (O, C, 3, 3), bias (O,)) float32 of the bias-free conv at weight_key with the
    eval-mode BatchNorm named bn (its weight, bias, running_mean, running_var) folded in."""
    w = sd[weight_key].astype(np.float64)
    scale = sd[f"{bn}.weight"] / np.sqrt(sd[f"{bn}.running_var"] + BN_EPS)  # (O,)
    return ((w * scale[:, None, None, None]).astype(np.float32),
            (sd[f"{bn}.bias"] - sd[f"{bn}.running_mean"] * scale).astype(np.float32))


def conv3x3(x: np.ndarray, w: np.ndarray, b: np.ndarray, stride: int = 1) -> np.ndarray:
    """x (C, N, H, W), w (O, C, 3, 3), zero padding 1, stride 1 or 2 -> (O, N, H', W') with
    H' = ceil(H / stride) (as torch), one matrix product."""
    c, n, h, wd = x.shape
    ho, wo = (h - 1) // stride + 1, (wd - 1) // stride + 1
    xp = np.pad(x, ((0, 0), (0, 0), (1, 1), (1, 1)))
    cols = np.empty((c, 3, 3, n, ho, wo), dtype=x.dtype)
    for i in range(3):
        for j in range(3):
            cols[:, i, j] = xp[:, :, i:i + stride * (ho - 1) + 1:stride, j:j + stride * (wo - 1) + 1:stride]
    out = w.reshape(w.shape[0], -1) @ cols.reshape(c * 9, -1) + b[:, None]  # (O, N*H'*W')
    return out.reshape(-1, n, ho, wo)
