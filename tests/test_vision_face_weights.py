"""The shipped face reader (weights/card-face.pt) on virtual tabletop scenes it never saw
(development seeds, not its training seeds), and on the detector's output."""

from __future__ import annotations

import numpy as np
import pytest
from nets import dev_frame

from cardbot.cards import RANKS, SUITS
from cardbot.vision.face_read import default_face_path, face_crop, load_face_reader

pytestmark = pytest.mark.skipif(not default_face_path().exists(), reason="no shipped face reader weights")


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_faces_are_read_through_their_true_outlines(backend, monkeypatch):
    monkeypatch.setenv("CARDBOT_INFERENCE", backend)
    right = total = 0
    for seed, layout in ((900121, "grid"), (900092, "scatter"), (900110, "touching")):
        img, truth, _ = dev_frame(seed, layout)
        clear = [t for t in truth if t.visible_fraction >= 0.9]
        crops = np.stack([face_crop(img, t.corners_px, (63.0, 88.0)) for t in clear])
        # either end up: the detector's outlines do not know which end of a card is the top
        crops = np.concatenate([crops, crops[:, ::-1, ::-1]])
        rank_p, suit_p = load_face_reader().probabilities(crops)
        got = [RANKS[r] + SUITS[s] for r, s in zip(rank_p[:, :-1].argmax(1), suit_p[:, :-1].argmax(1))]
        right += sum(g == t.code for g, t in zip(got, clear + clear))
        total += 2 * len(clear)
    assert right >= 0.95 * total


def test_a_patch_of_table_is_no_card():
    img, truth, _ = dev_frame(900121, "grid")
    c = np.asarray(truth[0].corners_px, np.float64)
    away = c - c.mean(0) + np.array([60.0, 60.0])  # a card-size patch in the frame's top-left corner
    assert not any(np.hypot(*(np.asarray(t.center_px) - away.mean(0))) < 80 for t in truth)
    rank_p, suit_p = load_face_reader().probabilities(face_crop(img, away, (63.0, 88.0))[None])
    assert rank_p[0, -1] > 0.5


@pytest.mark.parametrize("seed,layout", [(900121, "grid"), (900110, "touching")])
def test_the_detector_reads_the_small_blurred_cards_the_corners_cannot(seed, layout, monkeypatch):
    """Dev scenes where the corner reader alone left two cards unknown (small, blurred indexes)."""
    from cardbot.vision import detector

    img, truth, h = dev_frame(seed, layout)
    want = sorted(t.code for t in truth)
    assert sorted(d.card for d in detector.detect(img, h)) == want
    monkeypatch.setattr(detector, "load_face_reader", lambda *a, **k: None)
    assert sorted(d.card for d in detector.detect(img, h)).count("unknown") >= 2
