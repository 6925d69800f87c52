"""FinderNet inference in numpy (finder_net.py without importing torch, for one-shot commands).

Each BatchNorm is folded into the convolution before it; a convolution is one matrix product
over its shifted inputs. Outputs match the torch network to float rounding
(tests/test_vision_finder.py).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from .np_index_net import conv3x3, fold_conv_bn


class NpFinderNet:
    def __init__(self, ckpt: Mapping):
        sd = {k: np.asarray(v) for k, v in ckpt["state_dict"].items()}

        def block(prefix: str, stride: int = 1) -> tuple:  # Conv-BN(-ReLU) at prefix.0, prefix.1
            return fold_conv_bn(sd, f"{prefix}.0.weight", f"{prefix}.1") + (stride,)

        def res(prefix: str) -> tuple:
            return block(f"{prefix}.a"), block(f"{prefix}.b")

        self.s4 = [block("s4.0", 2), block("s4.1", 2), res("s4.2")]
        self.s8 = [block("s8.0", 2), res("s8.1")]
        self.s16 = [block("s16.0", 2), res("s16.1"), res("s16.2")]
        self.mix8, self.mix4, self.head0 = block("mix8"), block("mix4"), block("head.0")
        f32 = lambda k: sd[k].astype(np.float32)  # noqa: E731
        self.lat16 = (f32("lat16.weight"), f32("lat16.bias"))
        self.lat8 = (f32("lat8.weight"), f32("lat8.bias"))
        self.out = (f32("head.1.weight"), f32("head.1.bias"))

    def __call__(self, small_bgr: np.ndarray) -> np.ndarray:
        """(h, w, 3) uint8 -> (OUT_CHANNELS, ceil(h / 4), ceil(w / 4)) raw maps."""
        x = np.ascontiguousarray(small_bgr.transpose(2, 0, 1)).astype(np.float32) / 255.0 - 0.5
        f4 = _stage(x, self.s4)
        f8 = _stage(f4, self.s8)
        f16 = _stage(f8, self.s16)
        u8 = _relu(_conv(f8 + _upsample(_conv1(f16, *self.lat16), f8.shape[1:]), *self.mix8))
        u4 = _relu(_conv(f4 + _upsample(_conv1(u8, *self.lat8), f4.shape[1:]), *self.mix4))
        return _conv1(_relu(_conv(u4, *self.head0)), *self.out)


def _stage(x: np.ndarray, layers: list) -> np.ndarray:
    for layer in layers:
        if len(layer) == 2:  # a residual block: relu(x + bn(conv(relu(bn(conv(x))))))
            a, b = layer
            x = _relu(x + _conv(_relu(_conv(x, *a)), *b))
        else:
            x = _relu(_conv(x, *layer))
    return x


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0, out=x)


def _conv(x: np.ndarray, w: np.ndarray, b: np.ndarray, stride: int) -> np.ndarray:
    """x (C, H, W), w (O, C, 3, 3), zero padding 1, stride 1 or 2 -> (O, H', W')."""
    return conv3x3(x[:, None], w, b, stride)[:, 0]


def _conv1(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, h, wd = x.shape
    out = w.reshape(w.shape[0], c) @ x.reshape(c, -1)
    out += b[:, None]
    return out.reshape(-1, h, wd)


def _axis_weights(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """torch's bilinear (align_corners=False) along one axis: low index, high index, high weight."""
    src = np.maximum((np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5, 0.0)
    lo = np.minimum(np.floor(src).astype(int), n_in - 1)
    hi = np.minimum(lo + 1, n_in - 1)
    return lo, hi, (src - lo).astype(np.float32)


def _upsample(x: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """x (C, h, w) resized to (C, *size) bilinearly, as F.interpolate(align_corners=False)."""
    r0, r1, rw = _axis_weights(x.shape[1], size[0])
    c0, c1, cw = _axis_weights(x.shape[2], size[1])
    rows = x[:, r0] * (1 - rw)[None, :, None] + x[:, r1] * rw[None, :, None]
    return rows[:, :, c0] * (1 - cw) + rows[:, :, c1] * cw
