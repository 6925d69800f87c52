"""Read rank and suit from the whole card face: a second opinion for cards the corner index
reader (identify.py) cannot read.

Why: on a small, blurred card (about 1 px per mm) the corner index is a smudge, but the face
still shows what it is: big pips in their count and layout, their shape (spade against club),
or a court picture. The same small network as the index reader (IndexNet) sees the whole face
warped upright to FACE_W_PX x FACE_H_PX, and its probabilities are joined with the corners'
(`joined_reading`). It only ever speaks where the corners are unsure, so a deck the network has
not seen keeps the index reader's readings.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from .. import inference
from ..paths import weights_dir
from .errors import IdentifierWeightsError
from .identify import CardReading, card_to_image, reading_of

FACE_W_PX, FACE_H_PX = 48, 64  # the upright face (about 0.75 px per mm of a 63 x 88 mm card)
SUPERSAMPLE = 2  # warp at twice the size, then average down: no aliasing from sharp frames
FACE_WEIGHTS = "card-face.pt"  # in the weights folder
FACE_FLOOR = 0.1  # share of a uniform guess mixed into the face's probabilities (joined_reading)
VIEW = "face"  # the checkpoint's meta["view"]: an index reader checkpoint does not fit here


def face_crop(image_bgr: np.ndarray, corners_px: np.ndarray, size_mm: tuple[float, float]) -> np.ndarray:
    """(FACE_H_PX, FACE_W_PX, 3) uint8: the card whose TL, TR, BR, BL corners are corners_px."""
    w, h = size_mm
    big = (FACE_W_PX * SUPERSAMPLE, FACE_H_PX * SUPERSAMPLE)
    # crop px (pixel centres at integers) -> card mm -> image px
    to_mm = np.array([[w / big[0], 0, w / big[0] / 2], [0, h / big[1], h / big[1] / 2], [0, 0, 1.0]])
    m = card_to_image(corners_px, size_mm) @ to_mm
    warped = cv2.warpPerspective(image_bgr, m, big, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REPLICATE)
    return cv2.resize(warped, (FACE_W_PX, FACE_H_PX), interpolation=cv2.INTER_AREA)


class FaceReader:
    """The whole-face network, loaded once (numpy or torch backend, like identify.Identifier)."""

    def __init__(self, weights_path: str | Path, backend: str = "auto"):
        from .identify import Identifier

        path = Path(weights_path)
        if not path.is_file():
            raise IdentifierWeightsError(f"card-face weights not found at {path}; train them with "
                                         "`cardbot train faces` or pass the right path")
        try:
            self.net = Identifier(path, backend, view=VIEW)  # the same network type, read the same way
        except IdentifierWeightsError as e:
            raise IdentifierWeightsError(f"card-face weights at {path} are not usable ({e}); train them with "
                                         "`cardbot train faces`") from None
        self.path = path

    def probabilities(self, crops_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, FACE_H_PX, FACE_W_PX, 3) uint8 -> (rank probs (N, 14), suit probs (N, 5)), last = none."""
        return self.net.probabilities(crops_bgr)


def joined_reading(corner: CardReading, face_rank: np.ndarray, face_suit: np.ndarray,
                   min_confidence: float, weight: float = 1.0, floor: float = FACE_FLOOR) -> CardReading:
    """The corners' reading joined with the face's probabilities (14,), (5,) (last = none): their
    product, the face's raised to `weight` and counted only as far as it sees a card.

    The face's probabilities are mixed with `floor` of a uniform guess first: the network is
    overconfident on decks unlike the renders (a real deck's diamonds read as hearts at 1.00).
    With the floor 0.1 it changes the odds between two suits by at most (0.925 / 0.025) ** weight
    (about 1400 at weight 2), so a corner that reads its suit at 0.999 keeps it.
    """
    seen = float(min(1.0 - face_rank[-1], 1.0 - face_suit[-1]))
    fr = face_rank[:-1] / max(face_rank[:-1].sum(), 1e-9)
    fs = face_suit[:-1] / max(face_suit[:-1].sum(), 1e-9)
    fr, fs = (1 - floor) * fr + floor / len(fr), (1 - floor) * fs + floor / len(fs)
    w = weight * seen
    # where the corners saw no index their probabilities are nearly flat and the face decides
    r = corner.rank_probs * fr ** w
    s = corner.suit_probs * fs ** w
    return reading_of(r / max(r.sum(), 1e-12), s / max(s.sum(), 1e-12), max(corner.index_seen, seen), min_confidence)


def default_face_path() -> Path:
    return weights_dir() / FACE_WEIGHTS


def load_face_reader(weights_path: str | Path | None = None) -> FaceReader | None:
    """The face reader (the shipped one unless a path is given), or None where its weights are
    not installed: the detector then reads the corners only."""
    path = Path(weights_path) if weights_path is not None else default_face_path()
    if not path.is_file():
        return None
    return _load(str(path), inference.backend())


@lru_cache(maxsize=4)
def _load(weights_path: str, backend: str) -> FaceReader:
    return FaceReader(weights_path, backend)
