"""What the finder network's output maps mean (finder_net.py), without torch: decoding them into
cards, and cards into outlines."""

from __future__ import annotations

import numpy as np

STRIDE = 4  # heat map cell, input px
OUT_CHANNELS = 7  # heat (1), centre offset in the cell (2), (cos 2a, sin 2a) of the long axis (2), half sizes (2)
SIZE_UNIT_PX = 16.0  # half sizes are predicted in this unit


def decode(maps: np.ndarray, threshold: float, max_out: int = 40) -> np.ndarray:
    """(P, 6) [score, cx, cy (input px), angle rad of the long axis, long half, short half (input px)]
    of the heat map's local maxima above threshold, best first. maps: (OUT_CHANNELS, h, w)."""
    heat = 1.0 / (1.0 + np.exp(-maps[0]))
    pad = np.pad(heat, 1, constant_values=0.0)
    h, w = heat.shape
    top = np.max(np.stack([pad[r:r + h, c:c + w] for r in range(3) for c in range(3)]), axis=0)
    rows, cols = np.nonzero((heat >= threshold) & (heat >= top))
    order = np.argsort(-heat[rows, cols])[:max_out]
    rows, cols = rows[order], cols[order]
    out = np.zeros((len(rows), 6))
    out[:, 0] = heat[rows, cols]
    out[:, 1] = (cols + maps[1, rows, cols]) * STRIDE
    out[:, 2] = (rows + maps[2, rows, cols]) * STRIDE
    out[:, 3] = 0.5 * np.arctan2(maps[4, rows, cols], maps[3, rows, cols])
    out[:, 4] = np.maximum(maps[5, rows, cols], 0.05) * SIZE_UNIT_PX
    out[:, 5] = np.maximum(maps[6, rows, cols], 0.05) * SIZE_UNIT_PX
    return out


def quads_of(found: np.ndarray, scale: float) -> np.ndarray:
    """(P, 4, 2) frame px corner quads of decode()'s rows (input px / scale = frame px)."""
    if not len(found):
        return np.zeros((0, 4, 2))
    a = found[:, 3]
    along = np.stack([np.cos(a), np.sin(a)], 1) * found[:, 4:5]
    across = np.stack([-np.sin(a), np.cos(a)], 1) * found[:, 5:6]
    c = found[:, 1:3]
    quads = np.stack([c - along - across, c - along + across, c + along + across, c + along - across], 1)
    return quads / scale
