"""Train the card finder network (finder_net.py) on shards written by finder_data.py.

Loss as in CenterNet: a focal loss on the centre heat map (Gaussian bumps, cards with less than
half their face visible neither rewarded nor punished), L1 on the offset, direction and sizes at
the true centres. Frames are flipped (left-right, up-down) with the labels flipped to match, and
their brightness, contrast and colour balance jittered. The last shard is held out for
validation; checkpoints are written every epoch (resumable) and the best on validation is kept.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from .finder_data import load_shards
from .finder_maps import SIZE_UNIT_PX, STRIDE, decode
from .finder_net import FinderConfig, FinderNet
from .train_common import optimiser, resume_from

MIN_VISIBLE = 0.5  # cards at least this visible must be found (the benchmark's rule)


@dataclass
class TrainConfig:
    epochs: int = 12
    batch: int = 32
    lr: float = 2e-3
    weight_decay: float = 1e-4
    width: int = 32
    seed: int = 0
    threads: int = 2
    val_images: int = 200


def targets(cards: np.ndarray, hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(heat (h, w), weight of the heat loss (h, w), regression rows (K, 8): row, col, off x, off y,
    cos 2a, sin 2a, long, short in SIZE_UNIT_PX) on the output grid of an input of size hw."""
    h, w = -(-hw[0] // STRIDE), -(-hw[1] // STRIDE)
    heat = np.zeros((h, w), np.float32)
    weight = np.ones((h, w), np.float32)
    rows = []
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32) + 0.5
    for cx, cy, c2, s2, long_px, short_px, vis in cards:
        gx, gy = cx / STRIDE, cy / STRIDE
        if vis < MIN_VISIBLE:
            weight[(xx - gx) ** 2 + (yy - gy) ** 2 <= 4.0] = 0.0
            continue
        col, row = int(math.floor(gx)), int(math.floor(gy))
        if not (0 <= col < w and 0 <= row < h):
            continue
        sigma = max(0.7, short_px / STRIDE / 3.0)
        heat = np.maximum(heat, np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2) / (2 * sigma ** 2)))
        heat[row, col] = 1.0
        rows.append([row, col, gx - col, gy - row, c2, s2, long_px / SIZE_UNIT_PX, short_px / SIZE_UNIT_PX])
    return heat, weight, np.array(rows, np.float32).reshape(-1, 8)


def flipped(cards: np.ndarray, hw: tuple[int, int], lr: bool, ud: bool) -> np.ndarray:
    """The labels of a frame flipped left-right and/or up-down (input px: pixel i's centre is
    at i + 3/8, so a flip maps x to w - 1/4 - x)."""
    c = cards.copy()
    if lr:
        c[:, 0] = hw[1] - 0.25 - c[:, 0]
    if ud:
        c[:, 1] = hw[0] - 0.25 - c[:, 1]
    if lr != ud:
        c[:, 3] = -c[:, 3]
    return c


def make_batch(images: np.ndarray, cards: list, idx: np.ndarray, rng: np.random.Generator | None):
    """(x (B, 3, h, w), heat, weight (B, h', w'), regression rows (N, 9) with the batch index first)."""
    hw = images.shape[1:3]
    xs, heats, weights, regs = [], [], [], []
    for b, i in enumerate(idx):
        img, c = images[i], cards[i]
        if rng is not None:
            lr, ud = bool(rng.random() < 0.5), bool(rng.random() < 0.5)
            img = img[:, ::-1] if lr else img
            img = img[::-1] if ud else img
            c = flipped(c, hw, lr, ud)
            x = img.astype(np.float32) / 255.0
            gain = rng.uniform(0.75, 1.25) * rng.uniform(0.9, 1.1, 3)  # exposure and colour balance
            x = np.clip((x - x.mean()) * rng.uniform(0.7, 1.3) + x.mean(), 0, 1) * gain
            x = (np.clip(x, 0, 1) ** rng.uniform(0.8, 1.25)).astype(np.float32)
        else:
            x = img.astype(np.float32) / 255.0
        heat, wt, reg = targets(c, hw)
        xs.append(x.transpose(2, 0, 1))
        heats.append(heat)
        weights.append(wt)
        regs.append(np.concatenate([np.full((len(reg), 1), b, np.float32), reg], 1))
    return (torch.from_numpy(np.ascontiguousarray(np.stack(xs))), torch.from_numpy(np.stack(heats)),
            torch.from_numpy(np.stack(weights)), torch.from_numpy(np.concatenate(regs)))


def loss_of(maps: torch.Tensor, heat, weight, reg) -> tuple[torch.Tensor, dict]:
    p = torch.sigmoid(maps[:, 0]).clamp(1e-4, 1 - 1e-4)
    pos = heat >= 1.0
    n_pos = max(int(pos.sum()), 1)
    focal = -(torch.log(p) * (1 - p) ** 2 * pos).sum() \
        - (torch.log(1 - p) * p ** 2 * (1 - heat) ** 4 * (~pos) * weight).sum()
    focal = focal / n_pos
    if len(reg):
        b, r, c = reg[:, 0].long(), reg[:, 1].long(), reg[:, 2].long()
        pred = maps[b, 1:, r, c]  # (N, 6)
        l1 = torch.abs(pred - reg[:, 3:9]).mean(0)  # off x, off y, cos, sin, long, short
        reg_loss = l1[:2].sum() + l1[2:4].sum() + l1[4:].sum()
    else:
        reg_loss = maps.sum() * 0
    return focal + reg_loss, {"focal": float(focal.detach()), "reg": float(reg_loss.detach())}


def evaluate(net: FinderNet, images: np.ndarray, cards: list, threshold: float = 0.3) -> dict:
    """Recall and precision of the decoded centres (a hit within 3 input px), mean direction error."""
    net.eval()
    hits = want = got = 0
    ang_err = []
    with torch.no_grad():
        for k in range(0, len(images), 16):
            x, *_ = make_batch(images, cards, np.arange(k, min(k + 16, len(images))), None)
            maps = net(x).numpy()
            for j in range(len(maps)):
                found = decode(maps[j], threshold)
                truth = cards[k + j]
                truth = truth[truth[:, 6] >= MIN_VISIBLE]
                want += len(truth)
                got += len(found)
                used = set()
                for t in truth:
                    if not len(found):
                        break
                    d = np.hypot(found[:, 1] - t[0], found[:, 2] - t[1])
                    d[list(used)] = np.inf
                    m = int(np.argmin(d))
                    if d[m] < 3.0:
                        used.add(m)
                        hits += 1
                        a_true = 0.5 * math.atan2(t[3], t[2])
                        da = (found[m, 3] - a_true + math.pi / 2) % math.pi - math.pi / 2
                        ang_err.append(abs(math.degrees(da)))
    net.train()
    return {"recall": hits / max(want, 1), "precision": hits / max(got, 1),
            "angle_err_deg": float(np.mean(ang_err)) if ang_err else None, "cards": want}


def train(data: Path, out: Path, config: TrainConfig, resume: bool = False, log=print) -> dict:
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    rng = np.random.default_rng(config.seed)
    images, cards = load_shards(data)
    if len(images) <= config.val_images:
        raise ValueError(f"{data} holds {len(images)} frames, not more than the {config.val_images} kept for "
                         f"validation; render more with `cardbot data finder --out {data} --scenes N`")
    val = (images[-config.val_images:], cards[-config.val_images:])
    images, cards = images[:-config.val_images], cards[:-config.val_images]
    net = FinderNet(FinderConfig(width=config.width))
    steps_per_epoch = len(images) // config.batch
    opt, sched = optimiser(net, config.lr, config.weight_decay, config.epochs * steps_per_epoch, warmup_steps=200)
    start, best, seconds = 0, -1.0, 0.0
    last = out.with_suffix(".last.pt")
    if resume and last.exists():
        start, best, seconds = resume_from(last, net, opt, sched)
        rng = np.random.default_rng(config.seed + start)
    net.train()
    for epoch in range(start, config.epochs):
        t0 = time.time()
        order = rng.permutation(len(images))
        run = {"focal": 0.0, "reg": 0.0}
        for s in range(steps_per_epoch):
            x, heat, weight, reg = make_batch(images, cards, order[s * config.batch:(s + 1) * config.batch], rng)
            loss, parts = loss_of(net(x), heat, weight, reg)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            for k in run:
                run[k] += parts[k] / steps_per_epoch
        metrics = evaluate(net, *val)
        seconds += time.time() - t0
        score = metrics["recall"] + metrics["precision"]
        ck = {"config": FinderConfig(width=config.width).to_dict(), "state_dict": net.state_dict(),
              "train_config": asdict(config), "val": metrics, "epoch": epoch + 1, "seconds": seconds}
        if score > best:
            best = score
            torch.save(ck, str(out))
        torch.save({**ck, "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "best": best}, str(last))
        log(json.dumps({"epoch": epoch + 1, **run, **metrics, "s": round(time.time() - t0, 1)}))
    return {"best": best, "seconds": seconds}
