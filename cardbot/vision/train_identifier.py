"""Train the corner-index classifier (IndexNet) on synthetic crops made from rendered card faces.

Each training crop goes through the same geometry as at detection time: a card face (the
virtual tabletop's face renderer, with decks drawn far more varied than its own scenes) is put
into a low-resolution "camera" view with a random rotation and slight perspective, degraded
(lighting gradient, colour cast, glare, shadow, blur, noise, JPEG), and the index crop is
cut back out through a card->image homography whose corners are jittered like a localiser's
errors. Negatives ("none"): blank corners of two-index decks and indices seen sideways
(a card whose long side was mistaken), so the network can say when a corner shows no index.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..cards import RANKS, SUITS
from .identify import CROP_H_MM, CROP_PX_PER_MM, CROP_W_MM, crop_homographies

FACE_PX_PER_MM = 5.0  # resolution the faces are drawn at before being "photographed"
STRIP_MM = 34.0  # only the top of a face is kept (the index region), to save memory
CARD_MM = (63.0, 88.0)
NONE = len(RANKS)  # label of "no index" in the rank head; len(SUITS) in the suit head


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 4000  # optimiser steps
    batch: int = 128  # crops per step, drawn from a pool of synthetic crops ...
    pool: int = 40_000  # ... of this size (drawing a crop costs ~5 ms, a step uses 128) ...
    refresh: int = 16  # ... of which this many are replaced by fresh crops every step
    lr: float = 2e-3  # peak AdamW learning rate (cosine decay, short warm-up)
    weight_decay: float = 1e-4
    n_styles: int = 28  # random deck styles drawn for training (x 52 faces each)
    synthetic_per_card: int = 16  # extra corners per card in system fonts (synth_index), 0 = none
    init: str = ""  # start from this checkpoint's weights ("" = from scratch)
    val_samples: int = 3000  # held-out crops from decks not used for training
    seed: int = 0
    threads: int = 1  # torch threads (other jobs share this machine's cores)
    hard_fraction: float = 0.0  # share of crops made "hard": a spade or club seen at low resolution
    suit_weight: float = 1.0  # weight of the suit loss (> 1 pushes on spade/club)
    freeze_bn: bool = False  # fine-tuning: keep BatchNorm's running statistics as they are, so a
    # harder data mix does not shift the normalisation every other input is read through
    keep_checkpoints: bool = False  # also keep a copy per evaluation (out.stepN.pt), to select from
    max_blur_px: float = 1.0  # camera blur drawn up to this std (camera px); the virtual tabletop's
    # random cameras blur up to 1.4 px, and a real webcam out of focus more


def random_face_style(rng: np.random.Generator):
    """A deck style, deliberately broader than the virtual tabletop's own (for real decks)."""
    from ..sim.card_face import RANK_STYLES, SUIT_STYLES, FaceStyle

    index_h = float(rng.uniform(5.0, 9.5))
    paper = np.clip(rng.uniform(205, 255) + rng.normal(0, 6, 3), 0, 255)
    return FaceStyle(
        rank_font=str(rng.choice(RANK_STYLES)), suit_font=str(rng.choice(SUIT_STYLES)),
        four_index=bool(rng.random() < 0.35), index_height_mm=index_h,
        index_inset_mm=(float(rng.uniform(3.8, 5.8) + (index_h - 7) * 0.15), float(rng.uniform(2.2, 5.0))),
        pip_scale=float(rng.uniform(0.8, 1.2)), paper_bgr=tuple(int(v) for v in paper),
        red_bgr=(int(rng.uniform(0, 90)), int(rng.uniform(0, 70)), int(rng.uniform(140, 240))),
        black_bgr=tuple(int(rng.uniform(0, 60)) for _ in range(3)),
        corner_radius_mm=float(rng.uniform(2.0, 4.5)), court_seed=int(rng.integers(0, 1000)))


class FaceBank:
    """Top strips (BGRA, STRIP_MM of card) of every card in a set of random decks, plus
    synthetic corners in other typefaces (synth_index)."""

    def __init__(self, n_styles: int, seed: int, synthetic_per_card: int = 0):
        from ..sim.card_face import draw_face
        from .synth_index import synthetic_strip

        rng = np.random.default_rng(seed)
        self.styles = [random_face_style(rng) for _ in range(n_styles)]
        strip_px = int(round(STRIP_MM * FACE_PX_PER_MM))
        self.strips: list[tuple[np.ndarray, int, int, bool]] = []
        for style in self.styles:
            for ri, rank in enumerate(RANKS):
                for si, suit in enumerate(SUITS):
                    face = draw_face(rank + suit, style, CARD_MM, FACE_PX_PER_MM)
                    self.strips.append((np.ascontiguousarray(face[:strip_px]), ri, si, style.four_index))
        for _ in range(synthetic_per_card):
            for ri, rank in enumerate(RANKS):
                for si, suit in enumerate(SUITS):
                    strip, four = synthetic_strip(rank, suit, rng, FACE_PX_PER_MM, CARD_MM, STRIP_MM)
                    self.strips.append((strip, ri, si, four))
        # spades and clubs of the face renderer's decks: the pair the network confuses most, drawn
        # more often by hard crops (not the synth_index suits: blurred, their shapes taught a
        # spade->club bias on the tabletop's own cards in development runs)
        black = {SUITS.index("s"), SUITS.index("c")}
        n_faces = len(self.styles) * len(RANKS) * len(SUITS)
        self.black_idx = np.array([k for k, t in enumerate(self.strips[:n_faces]) if t[2] in black])


def _background(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A table patch: flat colour, noise texture or stripes (wood grain, cloth weave)."""
    h, w = shape
    base = rng.uniform(0, 255, 3)
    img = np.empty((h, w, 3), np.float32)
    img[:] = base
    kind = rng.integers(0, 3)
    if kind == 1:
        img += rng.normal(0, rng.uniform(5, 40), (h, w, 1)).astype(np.float32)
    elif kind == 2:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        a = rng.uniform(0, math.pi)
        stripes = np.sin((xx * math.cos(a) + yy * math.sin(a)) * rng.uniform(0.3, 2.0))
        img += (stripes[..., None] * rng.uniform(5, 50) * rng.uniform(0.3, 1.0, 3)).astype(np.float32)
    return img


def _jittered(points: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    return points + rng.normal(0, sigma, points.shape)


def make_crop(bank: FaceBank, rng: np.random.Generator, hard: bool = False,
              max_blur_px: float = 1.0) -> tuple[np.ndarray, int, int]:
    """One (H, W, 3) uint8 training crop and its (rank, suit) labels (NONE for no index).
    hard: a spade or club index at low resolution (1.2-3.0 px/mm), where the two suits differ
    by a few pixels (what the benchmarks' wrong readings look like)."""
    pick = int(bank.black_idx[rng.integers(len(bank.black_idx))]) if hard else int(rng.integers(len(bank.strips)))
    strip, ri, si, four = bank.strips[pick]
    maps = crop_homographies(CARD_MM)
    u = rng.random() * (0.72 if hard else 1.0)  # hard crops always show the index
    if u < 0.72:
        corner, sideways = "tl", False
    elif u < 0.88:
        corner, sideways = "tr", False
        if not four:
            ri, si = NONE, len(SUITS)
    else:  # the index seen sideways: the localiser took the card's long side for its short one
        corner, sideways = ("tl" if rng.random() < 0.5 else "tr"), True
        ri, si = NONE, len(SUITS)
    crop_to_card = maps[corner]
    if sideways:
        # crop pixel (j, i) -> card mm with the axes swapped, anchored on the left edge
        k = 1.0 / CROP_PX_PER_MM
        crop_to_card = np.array([[0, k, k / 2], [-k, 0, CROP_W_MM - k / 2], [0, 0, 1]])
        if rng.random() < 0.5:  # or turned the other way round
            crop_to_card = np.array([[0, -k, CROP_H_MM - k / 2], [k, 0, k / 2], [0, 0, 1]])

    # the part of the card the crop can reach (plus a margin of table around the card's edge)
    x0_mm = CARD_MM[0] - CROP_W_MM - 3 if corner == "tr" and not sideways else -3.0
    reach_w = (CROP_H_MM if sideways else CROP_W_MM) + 6
    reach_h = (CROP_W_MM if sideways else CROP_H_MM) + 5
    region = np.array([[x0_mm, -3], [x0_mm + reach_w, -3], [x0_mm + reach_w, reach_h - 3],
                       [x0_mm, reach_h - 3]], np.float64)

    # camera: resolution r px/mm, random rotation and a little perspective
    lo_r, hi_r = (1.2, 3.0) if hard else (1.1, 4.5)
    r = float(np.exp(rng.uniform(np.log(lo_r), np.log(hi_r))))
    theta = rng.uniform(0, 2 * math.pi)
    c, s = math.cos(theta), math.sin(theta)
    card_to_cam = np.array([[r * c, -r * s, 0], [r * s, r * c, 0], [0, 0, 1.0]])
    card_to_cam[2, :2] = rng.normal(0, 0.002, 2)
    cam_pts = cv2.perspectiveTransform(region[None], card_to_cam)[0]
    lo = np.floor(cam_pts.min(0)) - 1
    card_to_cam = np.array([[1, 0, -lo[0]], [0, 1, -lo[1]], [0, 0, 1]]) @ card_to_cam
    size = tuple(int(v) for v in np.ceil(cam_pts.max(0) - lo) + 2)
    # only the strip's pixels under the region are blurred and warped
    fx0 = int(max(0, math.floor((x0_mm - 2) * FACE_PX_PER_MM)))
    fx1 = int(min(strip.shape[1], math.ceil((x0_mm + reach_w + 2) * FACE_PX_PER_MM)))
    fy1 = int(min(strip.shape[0], math.ceil((reach_h + 2) * FACE_PX_PER_MM)))
    face_to_card = np.array([[1 / FACE_PX_PER_MM, 0, (fx0 + 0.5) / FACE_PX_PER_MM],
                             [0, 1 / FACE_PX_PER_MM, 0.5 / FACE_PX_PER_MM], [0, 0, 1]])
    src = strip[:fy1, fx0:fx1]
    blur = 0.45 * FACE_PX_PER_MM / r  # anti-alias before shrinking to the camera's resolution
    src = cv2.GaussianBlur(src, (0, 0), blur)
    warped = cv2.warpPerspective(src, card_to_cam @ face_to_card, size, flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0))
    alpha = warped[..., 3:4].astype(np.float32) / 255.0
    cam = _background(rng, (size[1], size[0])) * (1 - alpha) + warped[..., :3] * alpha  # (h, w, 3)

    # light: gain gradient, colour cast, glare spot, shadow edge
    h, w = cam.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    grad = 1 + rng.normal(0, 0.25) * (xx / w - 0.5) + rng.normal(0, 0.25) * (yy / h - 0.5)
    gain = rng.uniform(0.45, 1.15) * rng.uniform(0.85, 1.15, 3)
    cam = cam * grad[..., None] * gain
    if rng.random() < 0.25:
        gx, gy, gs = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(0.1, 0.6) * max(w, h)
        cam += rng.uniform(40, 180) * np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2) / (2 * gs * gs))[..., None]
    if rng.random() < 0.2:
        a = rng.uniform(0, 2 * math.pi)
        side = (xx - w / 2) * math.cos(a) + (yy - h / 2) * math.sin(a) > rng.normal(0, w / 4)
        cam = np.where(side[..., None], cam * rng.uniform(0.5, 0.85), cam)
    sigma = rng.uniform(0, max_blur_px)
    if sigma > 0.3:
        cam = cv2.GaussianBlur(cam, (0, 0), sigma)
    cam = cam + rng.normal(0, rng.uniform(0, 7), cam.shape)
    cam = np.clip(cam, 0, 255).astype(np.uint8)
    if rng.random() < 0.5:
        ok, buf = cv2.imencode(".jpg", cam, [cv2.IMWRITE_JPEG_QUALITY, int(rng.uniform(35, 95))])
        cam = cv2.imdecode(buf, cv2.IMREAD_COLOR)

    # the localiser's corner errors: about a pixel in the camera image, plus a small bias
    card_corners = np.array([[0, 0], [CARD_MM[0], 0], [CARD_MM[0], CARD_MM[1]], [0, CARD_MM[1]]], np.float64)
    true_img = cv2.perspectiveTransform(card_corners[None], card_to_cam)[0]
    err_px = rng.uniform(0.2, 1.6)
    noisy = _jittered(true_img, rng, err_px) + rng.normal(0, 0.6, 2)
    card_to_img = cv2.getPerspectiveTransform(card_corners.astype(np.float32), noisy.astype(np.float32))
    out_size = (round(CROP_W_MM * CROP_PX_PER_MM), round(CROP_H_MM * CROP_PX_PER_MM))
    crop = cv2.warpPerspective(cam, card_to_img @ crop_to_card, out_size,
                               flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
    return crop, ri, si


def make_batch(bank: FaceBank, rng: np.random.Generator, n: int,
               hard_fraction: float = 0.0, max_blur_px: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # (n,) which crops are hard spade/club examples (no draw when off: older stages repeat exactly)
    hard = rng.random(n) < hard_fraction if hard_fraction > 0 else np.zeros(n, bool)
    crops, ranks, suits = zip(*(make_crop(bank, rng, bool(h), max_blur_px) for h in hard))
    return np.stack(crops), np.array(ranks), np.array(suits)


def train(out_path: Path, config: TrainConfig, log=print) -> dict:
    """Train, save a self-describing checkpoint (with its validation metrics) and return them."""
    import torch
    import torch.nn.functional as F

    from .index_net import IndexNet, normalise_crops

    torch.set_num_threads(config.threads)
    cv2.setNumThreads(1)
    torch.manual_seed(config.seed)
    t0 = time.time()
    bank = FaceBank(config.n_styles, config.seed, config.synthetic_per_card)
    val_bank = FaceBank(max(2, config.n_styles // 6), config.seed + 10_000,
                        max(1, config.synthetic_per_card // 6) if config.synthetic_per_card else 0)  # unseen decks
    val_rng = np.random.default_rng(config.seed + 20_000)
    blur = config.max_blur_px
    val = make_batch(val_bank, val_rng, min(config.val_samples, config.pool), max_blur_px=blur)
    log(f"faces drawn ({len(bank.strips)} train, {len(val_bank.strips)} val) in {time.time() - t0:.0f} s")
    rng = np.random.default_rng(config.seed + 1)
    pool_crops, pool_ranks, pool_suits = make_batch(bank, rng, config.pool, config.hard_fraction, blur)
    # a hard validation set too: spade and club indices at low resolution, from the unseen decks
    val_hard = make_batch(val_bank, val_rng, min(config.val_samples, config.pool) // 2, 1.0, blur) \
        if config.hard_fraction > 0 else None
    log(f"pool of {config.pool} crops drawn ({time.time() - t0:.0f} s)")
    model = IndexNet()
    if config.init:
        from .index_net import model_from_checkpoint

        model = model_from_checkpoint(torch.load(config.init, map_location="cpu", weights_only=True))
        log(f"starting from {config.init}")
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    warm = max(1, config.steps // 40)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: min(1.0, (k + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(k, config.steps) / config.steps)))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    metrics: dict = {}
    for step in range(1, config.steps + 1):
        fresh = rng.integers(0, config.pool, config.refresh)
        pool_crops[fresh], pool_ranks[fresh], pool_suits[fresh] = make_batch(bank, rng, config.refresh,
                                                                             config.hard_fraction, blur)
        pick = rng.integers(0, config.pool, config.batch)
        x = _tensor_augment(normalise_crops(torch.from_numpy(pool_crops[pick])), rng)
        model.train()
        if config.freeze_bn:
            for m in model.modules():
                if isinstance(m, torch.nn.BatchNorm2d):
                    m.eval()  # running mean/var fixed; its scale and shift still learn
        rank_logits, suit_logits = model(x)
        loss = F.cross_entropy(rank_logits, torch.from_numpy(pool_ranks[pick])) + config.suit_weight * \
            F.cross_entropy(suit_logits, torch.from_numpy(pool_suits[pick]))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % 250 == 0 or step == config.steps:
            metrics = evaluate(model, val)
            if val_hard is not None:
                metrics["hard_card_acc"] = evaluate(model, val_hard)["index_card_acc"]
            log(f"step {step}/{config.steps} loss {loss.item():.3f} val {json.dumps(metrics)} "
                f"({time.time() - t0:.0f} s)")
            _save(model, out_path, config, metrics, step, time.time() - t0)
            if config.keep_checkpoints:
                _save(model, out_path.with_suffix(f".step{step}.pt"), config, metrics, step, time.time() - t0)
    return metrics


def _tensor_augment(x, rng: np.random.Generator):
    """Cheap extra variety for pooled crops: a shift of up to 2 px and a contrast change."""
    import torch

    dx, dy = (int(v) for v in rng.integers(-2, 3, 2))
    x = torch.roll(x, shifts=(dy, dx), dims=(2, 3))
    gain = torch.from_numpy(rng.uniform(0.8, 1.25, (x.shape[0], 1, 1, 1)).astype(np.float32))
    return x * gain


def evaluate(model, val: tuple) -> dict:
    import torch

    from .index_net import normalise_crops

    crops, ranks, suits = val
    model.eval()
    pr, ps = [], []
    with torch.inference_mode():
        for k in range(0, len(crops), 512):  # in pieces: a big validation set would fill the memory
            rl, sl = model(normalise_crops(torch.from_numpy(crops[k:k + 512])))
            pr.append(rl.argmax(1).numpy())
            ps.append(sl.argmax(1).numpy())
    pr, ps = np.concatenate(pr), np.concatenate(ps)
    has = ranks != NONE
    return {"card_acc": round(float(np.mean((pr == ranks) & (ps == suits))[()]), 4),
            "index_card_acc": round(float(np.mean(((pr == ranks) & (ps == suits))[has])), 4),
            "none_acc": round(float(np.mean((pr == NONE)[~has])), 4) if (~has).any() else None}


def _save(model, out_path: Path, config: TrainConfig, metrics: dict, step: int, seconds: float) -> None:
    import dataclasses

    import torch

    from .index_net import checkpoint_dict

    meta = {"trained_steps": step, "train_config": dataclasses.asdict(config), "val_metrics": metrics,
            "train_seconds": round(seconds), "crop": {"w_mm": CROP_W_MM, "h_mm": CROP_H_MM,
                                                     "px_per_mm": CROP_PX_PER_MM},
            "data": "synthetic crops from cardbot.sim.card_face faces (train_identifier.make_crop)",
            "code_hash": hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]}
    tmp = out_path.with_suffix(out_path.suffix + ".tmp")
    torch.save(checkpoint_dict(model, meta), tmp)
    tmp.replace(out_path)
