"""Read rank and suit: cut the corner indices out of a located card and classify them.

A located card is a quad whose corners are the upright card's TL, TR, BR, BL. Its corner
regions are warped straight out of the frame (one homography per crop, no full-card warp).
The index sits in the top-left and, turned 180 degrees, the bottom-right corner; four-index
decks repeat it in the other two corners. A card face is 180-degree symmetric, so the BR crop
is rotated to look like the TL one and the network never needs to know which end is up.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from .. import inference
from ..cards import RANKS, SUITS, UNKNOWN
from ..paths import PROJECT_ROOT
from .errors import IdentifierWeightsError

CROP_PX_PER_MM = 2.0  # resolution of the crops the network sees
CROP_W_MM, CROP_H_MM = 14.0, 28.0  # region of the card (from its corner) that holds the index
DEFAULT_WEIGHTS = PROJECT_ROOT / "weights" / "card-identifier.pt"
CORNERS = ("tl", "br", "tr", "bl")  # crop order; tr and bl only matter for four-index decks
# torch: each batch size up to this is run once at load. The first forward of a batch size costs
# about 2 ms more CPU (oneDNN builds its kernels per input shape), which a running detector would
# otherwise pay again and again as the number of cards on the table changes.
WARM_BATCHES = 24


@dataclass(frozen=True)
class CardReading:
    card: str  # e.g. "10h", or "unknown"
    confidence: float  # 0..1: P(rank) * P(suit) of the pooled corners, times their agreement
    rank_probs: np.ndarray  # (13,) pooled over the corners that show an index
    suit_probs: np.ndarray  # (4,)
    index_seen: float  # how sure the network is that some corner shows an index (0..1)


def crop_homographies(size_mm: tuple[float, float]) -> dict[str, np.ndarray]:
    """3x3 maps from crop pixels to card mm (x right, y down on the upright card), per corner."""
    return dict(_crop_homographies(tuple(float(v) for v in size_mm)))  # the arrays are read-only


@lru_cache(maxsize=8)
def _crop_homographies(size_mm: tuple[float, float]) -> dict[str, np.ndarray]:
    w, h = size_mm
    s = 1.0 / CROP_PX_PER_MM
    # pixel centres at integers: crop pixel (j, i) covers card mm [j s, (j+1) s] from the corner
    tl = np.array([[s, 0, s / 2], [0, s, s / 2], [0, 0, 1]])
    rot = np.array([[-1, 0, w], [0, -1, h], [0, 0, 1.0]])  # the card turned 180 degrees
    tr = np.array([[1, 0, w - CROP_W_MM], [0, 1, 0], [0, 0, 1.0]]) @ tl
    maps = {"tl": tl, "br": rot @ tl, "tr": tr, "bl": rot @ tr}
    for m in maps.values():
        m.setflags(write=False)  # shared by every call (cached)
    return maps


def card_to_image(corners_px: np.ndarray, size_mm: tuple[float, float]) -> np.ndarray:
    """Homography from card mm (upright, origin top-left) to image px, from the 4 corners."""
    w, h = size_mm
    src = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float32)
    return cv2.getPerspectiveTransform(src, np.asarray(corners_px, np.float32))


def corner_crops(image_bgr: np.ndarray, corners_px: np.ndarray, size_mm: tuple[float, float],
                 which: tuple[str, ...] = CORNERS) -> np.ndarray:
    """(len(which), H, W, 3) uint8 index crops of one card; corners_px are its TL, TR, BR, BL."""
    h_img = card_to_image(corners_px, size_mm)
    maps = crop_homographies(size_mm)
    size = (round(CROP_W_MM * CROP_PX_PER_MM), round(CROP_H_MM * CROP_PX_PER_MM))
    out = []
    for name in which:
        m = h_img @ maps[name]  # crop px -> image px (bilinear: frames rarely exceed 2 px/mm)
        out.append(cv2.warpPerspective(image_bgr, m, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                       borderMode=cv2.BORDER_REPLICATE))
    return np.stack(out)


class Identifier:
    """The corner-index classifier, loaded once from a weights file. It runs on numpy (no torch
    import: a second faster start for one-shot commands) or, for long sessions where torch's
    faster convolutions pay for its import, on torch: `backend` "numpy", "torch" or "auto" (the
    CARDBOT_INFERENCE environment variable, else numpy)."""

    def __init__(self, weights_path: str | Path = DEFAULT_WEIGHTS, backend: str = "auto", view: str = "index"):
        """view: what the checkpoint must read (its meta "view"; index readers before the face
        reader say nothing): "index" for corner crops, "face" for face_read.FaceReader."""
        self._init(Path(weights_path), backend)
        if self.meta.get("view", "index") != view:
            raise IdentifierWeightsError(f"{weights_path} holds {self.meta.get('view', 'index')}-reader weights, "
                                         f"not the {view} reader's; pass the right file")

    def _init(self, path: Path, backend: str) -> None:
        if not path.is_file():
            raise IdentifierWeightsError(
                f"card-identifier weights not found at {path}; train them with "
                "`cardbot train identifier --out weights/card-identifier.pt` or pass the right path")
        self.path = path
        if backend == "auto":
            backend = inference.backend()
        self.np_net = self.fast = None
        if backend == "numpy":
            from .. import torchfile
            from .np_index_net import NpIndexNet, supports

            try:
                ckpt = torchfile.load(path)
            except torchfile.TorchFileError as e:
                raise IdentifierWeightsError(f"{path} is not usable card-identifier weights ({e}); retrain with "
                                             "`cardbot train identifier`") from None
            if isinstance(ckpt, dict) and supports(ckpt):
                self.np_net, self.meta = NpIndexNet(ckpt), ckpt.get("meta", {})
                return
        self._load_torch(path)

    def _load_torch(self, path: Path) -> None:
        import torch

        from .index_net import fused_for_inference, model_from_checkpoint

        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
            self.model = model_from_checkpoint(ckpt)
        except Exception as e:  # torch.load raises many kinds on a damaged file; all mean the same
            raise IdentifierWeightsError(f"{path} is not usable card-identifier weights "
                                         f"({type(e).__name__}: {e}); retrain with `cardbot train identifier`") from None
        self.meta = ckpt.get("meta", {})
        self.fast = fused_for_inference(self.model)  # what probabilities() runs
        cfg = self.model.config
        for n in range(1, WARM_BATCHES + 1):  # the same path as real crops (memory layout too)
            self.probabilities(np.zeros((n, cfg.crop_h_px, cfg.crop_w_px, 3), np.uint8))

    def probabilities(self, crops_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, H, W, 3) uint8 crops -> (rank probs (N, 14), suit probs (N, 5)), last = none."""
        if len(crops_bgr) == 0:
            return np.zeros((0, len(RANKS) + 1)), np.zeros((0, len(SUITS) + 1))
        if self.np_net is not None:
            return self.np_net.probabilities(crops_bgr)
        import torch

        from .index_net import normalise_crops

        with torch.inference_mode():
            x = normalise_crops(torch.from_numpy(np.ascontiguousarray(crops_bgr)))  # (N, 3, H, W)
            rank_logits, suit_logits = self.fast(x)
            return (torch.softmax(rank_logits, 1).numpy().astype(np.float64),
                    torch.softmax(suit_logits, 1).numpy().astype(np.float64))


def pool_reading(rank_p: np.ndarray, suit_p: np.ndarray, min_confidence: float) -> CardReading:
    """Combine the corners of one card: (K, 14) and (K, 5) probabilities -> one reading.

    Each corner votes with the weight it gives to "there is an index here". Two corners that
    both see an index but disagree lower the confidence (their agreement multiplies it).
    """
    seen = np.minimum(1.0 - rank_p[:, -1], 1.0 - suit_p[:, -1])  # (K,)
    weight = seen ** 2 + 1e-6
    r = (weight[:, None] * rank_p[:, :-1]).sum(0) / weight.sum()  # (13,)
    s = (weight[:, None] * suit_p[:, :-1]).sum(0) / weight.sum()  # (4,)
    r, s = r / max(r.sum(), 1e-9), s / max(s.sum(), 1e-9)
    ri, si = int(np.argmax(r)), int(np.argmax(s))
    confident = seen > 0.5
    if confident.sum() >= 2:  # agreement: how much each confident corner backs the pooled answer
        rn = rank_p[confident, :-1] / rank_p[confident, :-1].sum(1, keepdims=True)
        sn = suit_p[confident, :-1] / suit_p[confident, :-1].sum(1, keepdims=True)
        agree = float(np.min(rn[:, ri] * sn[:, si])) ** 0.25
    else:
        agree = 1.0
    return reading_of(r, s, float(seen.max()) if len(seen) else 0.0, min_confidence, agree)


def reading_of(rank_p: np.ndarray, suit_p: np.ndarray, index_seen: float, min_confidence: float,
               agree: float = 1.0) -> CardReading:
    """The reading of normalised rank (13,) and suit (4,) probabilities: the likeliest card, as
    sure as its rank and suit times agree, and less where an index was hardly seen (below 0.8);
    unknown below min_confidence."""
    ri, si = int(np.argmax(rank_p)), int(np.argmax(suit_p))
    confidence = float(rank_p[ri] * suit_p[si] * agree * min(1.0, index_seen / 0.8))
    card = RANKS[ri] + SUITS[si] if confidence >= min_confidence else UNKNOWN
    return CardReading(card, confidence, rank_p, suit_p, index_seen)


def load_identifier(weights_path: str = str(DEFAULT_WEIGHTS)) -> Identifier:
    return _load_identifier(weights_path, inference.backend())


@lru_cache(maxsize=4)
def _load_identifier(weights_path: str, backend: str) -> Identifier:
    return Identifier(weights_path, backend)
