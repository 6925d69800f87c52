"""Card outlines proposed by the finder network (finder_net.py), for the detector to snap and judge.

With a calibration, only the network's centre and direction are used: the outline is the card's
known size laid out on the table there, which is exact where the network's sizes are not.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from .. import inference
from ..paths import weights_dir
from .finder_data import shrink
from .size_prior import inverse, rect_corners, to_image, to_table

FINDER_WEIGHTS = "card-finder.pt"
THRESHOLD = 0.3  # heat map peak a proposal needs (the network's own validation: see weights/FINDER.md)


@lru_cache(maxsize=2)
def _net(path: str, backend: str):
    """A callable: (h, w, 3) uint8 input frame -> (OUT_CHANNELS, h / 4, w / 4) raw maps."""
    if backend == "numpy":
        from .. import torchfile
        from .np_finder_net import NpFinderNet

        return NpFinderNet(torchfile.load(path))
    import torch

    from .finder_net import fused_for_inference, load_finder, to_input

    # each BatchNorm folded into its convolution, channels-last: about a fifth less time on a CPU
    net = fused_for_inference(load_finder(path)).to(memory_format=torch.channels_last)

    def run(small_bgr: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return net(to_input(small_bgr).contiguous(memory_format=torch.channels_last))[0].numpy()
    return run


def default_finder_path() -> Path:
    return weights_dir() / FINDER_WEIGHTS


def finder_proposals(image_bgr: np.ndarray, h_img_to_table: np.ndarray | None, card_size_mm: tuple[float, float],
                     image_scale: float = 1.0, weights: Path | None = None,
                     threshold: float = THRESHOLD) -> list[tuple[np.ndarray, float]] | None:
    """(quad (4, 2) frame px, heat score) per card centre the network marks, best first; None when
    no finder weights are installed. image_bgr may be the frame shrunk by image_scale (the
    localiser's working copy: area averaging twice is area averaging once)."""
    from .finder_maps import decode, quads_of

    path = Path(weights) if weights is not None else default_finder_path()
    if not path.exists():
        return None
    small, scale = shrink(image_bgr)
    scale *= image_scale  # input px per frame px
    maps = _net(str(path), inference.backend())(small)
    found = decode(maps, threshold)
    if h_img_to_table is None:
        return list(zip(quads_of(found, scale), found[:, 0]))
    if not len(found):
        return []
    # each card's centre and a point 10 frame px along its long axis, onto the table in one go
    c_px = found[:, 1:3] / scale
    tip_px = c_px + 10.0 * np.stack([np.cos(found[:, 3]), np.sin(found[:, 3])], axis=1)
    mm = to_table(h_img_to_table, np.concatenate([c_px, tip_px])).reshape(2, -1, 2)  # (2, P, 2)
    wmm, hmm = card_size_mm
    rects, scores = [], []
    for c_mm, tip_mm, score in zip(mm[0], mm[1], found[:, 0]):
        along = tip_mm - c_mm
        n = float(np.linalg.norm(along))
        if not np.isfinite(n) or n < 1e-9:
            continue
        along /= n
        rects.append(rect_corners(c_mm, np.array([along[1], -along[0]]), along, wmm / 2, hmm / 2))
        scores.append(float(score))
    if not rects:
        return []
    quads = to_image(inverse(h_img_to_table), np.concatenate(rects)).reshape(-1, 4, 2)
    return list(zip(quads, scores))
