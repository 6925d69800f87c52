"""Training data and training for the whole-face reader (face_read.py).

Data: virtual tabletop scenes (seeds from SEED_BASE, away from the benchmark's 700000.., the
dev scenes' 900000.. and the finder's 2000000..) under random cameras; every card at least
MIN_VISIBLE visible and inside the frame is cut out through its true corners, jittered like
the localiser's outlines. One outline per scene, shifted off its card by a third to two thirds
of the short side, is a "none" example (the face reader must not name a misplaced outline).
Shards are written resumably, like the finder's.

Training: IndexNet on FACE_H_PX x FACE_W_PX crops, cross-entropy on rank and suit, AdamW with
a cosine schedule, crops turned by 180 degrees at random (the detector's outlines do not know
which end of a card is up) and their brightness and colour balance jittered. The last shard is
validation; a checkpoint every epoch (resumable) and the best on validation kept.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..cards import RANKS, SUITS
from .face_read import FACE_H_PX, FACE_W_PX, VIEW, face_crop
from .train_common import optimiser, resume_from
from .train_identifier import NONE, evaluate

SEED_BASE = 3_000_000
MIN_VISIBLE = 0.8
JITTER_SHARE = 0.012  # corner jitter, of the short side (the localiser's outlines are mostly within 1 px)
NONE_RANK, NONE_SUIT = NONE, len(SUITS)  # the index reader's "none" labels


def scene_crops(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(crops (N, FACE_H_PX, FACE_W_PX, 3) uint8, rank (N,), suit (N,)) of training scene seed."""
    from ..sim.scene_random import LAYOUTS
    from ..sim.tabletop import random_camera, random_scene, render

    rng = np.random.default_rng(seed)
    cam = random_camera(seed)
    scene = random_scene(seed, layout=LAYOUTS[seed % len(LAYOUTS)], camera=cam)
    r = render(scene, cam, seed)
    size_mm = scene.card_size_mm
    crops, ranks, suits = [], [], []
    for t in r.cards:
        if t.visible_fraction < MIN_VISIBLE or t.cut:
            continue
        c = np.asarray(t.corners_px, np.float64)
        short = float(np.linalg.norm(c[1] - c[0]))
        sigma = JITTER_SHARE * short * (3.0 if rng.random() < 0.1 else 1.0)
        crops.append(face_crop(r.image_bgr, c + rng.normal(0, sigma, c.shape), size_mm))
        ranks.append(RANKS.index(t.code[:-1]))
        suits.append(SUITS.index(t.code[-1]))
    ok = [t for t in r.cards if not t.cut]
    if ok:  # an outline off its card: table, an edge, a part of a neighbour
        c = np.asarray(ok[int(rng.integers(len(ok)))].corners_px, np.float64)
        short = float(np.linalg.norm(c[1] - c[0]))
        a = rng.uniform(0, 2 * math.pi)
        crops.append(face_crop(r.image_bgr, c + rng.uniform(0.33, 0.67) * short * np.array([math.cos(a), math.sin(a)]),
                               size_mm))
        ranks.append(NONE_RANK)
        suits.append(NONE_SUIT)
    empty = np.zeros((0, FACE_H_PX, FACE_W_PX, 3), np.uint8)
    return (np.stack(crops) if crops else empty, np.array(ranks, np.int64), np.array(suits, np.int64))


def write_shard(path: Path, seeds: range) -> None:
    """Render `seeds` into one .npz of crops (N, FACE_H_PX, FACE_W_PX, 3), ranks (N,), suits (N,)."""
    parts = [scene_crops(s) for s in seeds]
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, crops=np.concatenate([p[0] for p in parts]),
                        ranks=np.concatenate([p[1] for p in parts]), suits=np.concatenate([p[2] for p in parts]))
    tmp.replace(path)


def render_shards(out: Path, scenes: int, shard: int = 100, worker: int = 0, workers: int = 1, log=print) -> int:
    """Render scenes 0..scenes-1 into shard-NNNNN.npz files of `shard` scenes, resumably and
    split over workers like the finder's renders (finder_data.render_shards)."""
    from .finder_data import render_shards as resumable

    return resumable(out, scenes, shard, worker, workers, log, write=write_shard, seed_base=SEED_BASE)


def load_shards(folder: Path) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each shard's (crops, ranks, suits), in name order."""
    out = []
    for p in sorted(Path(folder).glob("shard-*.npz")):
        if p.name.endswith(".tmp.npz"):
            continue
        with np.load(p) as z:
            out.append((z["crops"], z["ranks"], z["suits"]))
    return out


@dataclass
class TrainConfig:
    epochs: int = 12
    batch: int = 128
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    threads: int = 2
    shift_px: float = 3.0  # geometric augmentation (_augment); 0 = none


def _augment(crops: np.ndarray, rng: np.random.Generator, shift_px: float = 0.0) -> np.ndarray:
    """Turned by 180 degrees at random, brightness and colour balance jittered (uint8 out); with
    shift_px, half the crops also shifted by up to that many px and turned by up to 3 degrees
    (the network's outlines of hidden cards can sit several px off)."""
    if shift_px > 0:
        crops = crops.copy()
        centre = (FACE_W_PX / 2 - 0.5, FACE_H_PX / 2 - 0.5)
        for k in np.flatnonzero(rng.random(len(crops)) < 0.5):
            m = cv2.getRotationMatrix2D(centre, float(rng.uniform(-3, 3)), 1.0)
            m[:, 2] += rng.uniform(-shift_px, shift_px, 2)
            crops[k] = cv2.warpAffine(crops[k], m, (FACE_W_PX, FACE_H_PX), flags=cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_REPLICATE)
    x = crops.astype(np.float32)
    turn = rng.random(len(x)) < 0.5
    x[turn] = x[turn, ::-1, ::-1]
    gain = rng.uniform(0.8, 1.2, (len(x), 1, 1, 1)) * rng.uniform(0.92, 1.08, (len(x), 1, 1, 3))
    return np.clip(x * gain + rng.normal(0, 2.0, x.shape), 0, 255).astype(np.uint8)


def train(data: Path, out: Path, config: TrainConfig, resume: bool = False, log=print) -> dict:
    import torch

    from .index_net import IndexNet, IndexNetConfig, checkpoint_dict, normalise_crops

    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    shards = load_shards(data)
    if len(shards) < 2:
        raise ValueError(f"{data} holds {len(shards)} shards; at least 2 are needed (the last is validation): "
                         f"render them with `cardbot data faces --out {data}`")
    val = shards[-1]
    crops = np.concatenate([s[0] for s in shards[:-1]])
    ranks = np.concatenate([s[1] for s in shards[:-1]])
    suits = np.concatenate([s[2] for s in shards[:-1]])
    model = IndexNet(IndexNetConfig(crop_w_px=FACE_W_PX, crop_h_px=FACE_H_PX))
    steps = max(1, len(crops) // config.batch)
    opt, sched = optimiser(model, config.lr, config.weight_decay, config.epochs * steps, warmup_steps=100)
    start, best, seconds = 0, -1.0, 0.0
    last = out.with_suffix(".last.pt")
    if resume and last.exists():
        start, best, seconds = resume_from(last, model, opt, sched)
    model.train()
    for epoch in range(start, config.epochs):
        rng = np.random.default_rng(config.seed * 1000 + epoch)
        t0, run = time.time(), 0.0
        order = rng.permutation(len(crops))
        for s in range(steps):
            idx = order[s * config.batch:(s + 1) * config.batch]
            x = normalise_crops(torch.from_numpy(_augment(crops[idx], rng, config.shift_px)))
            rl, sl = model(x)
            loss = torch.nn.functional.cross_entropy(rl, torch.from_numpy(ranks[idx])) + \
                torch.nn.functional.cross_entropy(sl, torch.from_numpy(suits[idx]))
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            run += float(loss.detach()) / steps
        metrics = evaluate(model, val)  # "index_card_acc": over the crops that show a card
        model.train()
        seconds += time.time() - t0
        meta = {"view": VIEW, "epoch": epoch + 1, "train_config": dataclasses.asdict(config), "val_metrics": metrics,
                "train_seconds": round(seconds), "train_crops": int(len(crops)),
                "data": f"virtual tabletop renders, seeds {SEED_BASE}.. (cardbot.vision.train_face)",
                "code_hash": hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]}
        ck = checkpoint_dict(model, meta)
        if metrics["index_card_acc"] > best:
            best = metrics["index_card_acc"]
            torch.save(ck, str(out))
        torch.save({**ck, "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "best": best,
                    "epoch": epoch + 1, "seconds": seconds}, str(last))
        log(json.dumps({"epoch": epoch + 1, "loss": round(run, 4), **metrics, "s": round(time.time() - t0, 1)}))
    return {"best_card_acc": best, "seconds": round(seconds)}
