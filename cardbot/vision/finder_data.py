"""Training data for the card finder network (finder_net.py): virtual tabletop frames shrunk to
the network's input size, with every card's centre, long-axis direction and half sizes.

Why renders: the virtual tabletop knows every card exactly, including cards partly under others
and white cards on white tables, which is where the edge-based stages of the detector fail.
Seeds start at SEED_BASE, far from the benchmark's (700000..) and the dev scenes (900000..).
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

INPUT_LONG_SIDE_PX = 320  # the network sees frames at this long side (a 1280 x 720 frame / 4)
SEED_BASE = 2_000_000
PILE_EVERY = 5  # one scene in this many is a pile (cards mostly under others), the rest cycle the layouts
# per card: centre x, y (input px), long-axis direction as (cos 2a, sin 2a), long and short half
# lengths (input px), the visible share of its face
CARD_FIELDS = 7


def shrink(image_bgr: np.ndarray) -> tuple[np.ndarray, float]:
    """The frame at the network's input size and the scale used (input px per frame px)."""
    h, w = image_bgr.shape[:2]
    scale = INPUT_LONG_SIDE_PX / max(h, w)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(image_bgr, size, interpolation=cv2.INTER_AREA), scale


def card_targets(corners_px: np.ndarray, center_px, visible: float, scale: float) -> np.ndarray:
    """CARD_FIELDS numbers of one card from its sharp corners (TL, TR, BR, BL of the face, frame px)."""
    c = np.asarray(corners_px, np.float64) * scale
    along = (c[3] + c[2] - c[0] - c[1]) / 2  # top edge's middle to bottom edge's middle
    across = (c[1] + c[2] - c[0] - c[3]) / 2
    a = np.arctan2(along[1], along[0])
    cx, cy = np.asarray(center_px, np.float64) * scale
    return np.array([cx, cy, np.cos(2 * a), np.sin(2 * a), np.linalg.norm(along) / 2,
                     np.linalg.norm(across) / 2, visible], np.float32)


def render_sample(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(input image uint8 (h, w, 3), cards float32 (K, CARD_FIELDS)) of training scene `seed`."""
    from ..sim.scene_random import LAYOUTS
    from ..sim.tabletop import random_camera, random_scene, render

    layout = "pile" if seed % PILE_EVERY == 0 else LAYOUTS[seed % len(LAYOUTS)]
    cam = random_camera(seed)
    r = render(random_scene(seed, layout=layout, camera=cam), cam, seed)
    small, scale = shrink(r.image_bgr)
    cards = [card_targets(t.corners_px, t.center_px, t.visible_fraction, scale) for t in r.cards]
    return small, np.array(cards, np.float32).reshape(-1, CARD_FIELDS)


def write_shard(path: Path, seeds: range) -> None:
    """Render `seeds` into one .npz: images (N, h, w, 3), cards (M, CARD_FIELDS), offsets (N + 1,)."""
    images, cards, offsets = [], [], [0]
    for s in seeds:
        img, c = render_sample(s)
        images.append(img)
        cards.append(c)
        offsets.append(offsets[-1] + len(c))
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, images=np.stack(images), cards=np.concatenate(cards), offsets=np.array(offsets),
                        seeds=np.array(list(seeds)))
    tmp.replace(path)


def load_shards(folder: Path) -> tuple[np.ndarray, list[np.ndarray]]:
    """(images (N, h, w, 3), per image its cards (K, CARD_FIELDS)) of every shard in folder."""
    images, cards = [], []
    for p in sorted(Path(folder).glob("shard-*.npz")):
        if p.name.endswith(".tmp.npz"):
            continue
        with np.load(p) as z:
            images.append(z["images"])
            off = z["offsets"]
            cards.extend(z["cards"][off[i]:off[i + 1]] for i in range(len(off) - 1))
    if not images:
        return np.zeros((0, 1, 1, 3), np.uint8), []
    return np.concatenate(images), cards


def render_shards(out: Path, scenes: int, shard: int = 100, worker: int = 0, workers: int = 1, log=print,
                  write=None, seed_base: int = SEED_BASE) -> int:
    """Render training scenes 0..scenes-1 into shards of `shard` scenes; this process takes the
    shards k with k % workers == worker (run several at once), skipping those already written
    (so a stopped run resumes). write(path, seeds) writes one shard (default: the finder's
    write_shard). Returns the number of shards written."""
    write = write or write_shard
    out.mkdir(parents=True, exist_ok=True)
    t0, done = time.time(), 0
    for k in range(worker, (scenes + shard - 1) // shard, workers):
        path = out / f"shard-{k:05d}.npz"
        if path.exists():
            continue
        lo = seed_base + k * shard
        write(path, range(lo, min(lo + shard, seed_base + scenes)))
        done += 1
        log(f"{path.name} {time.time() - t0:.0f} s")
    return done
