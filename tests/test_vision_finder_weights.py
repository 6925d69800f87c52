"""The shipped finder network (weights/card-finder.pt) on virtual tabletop frames it never saw
(development seeds, not its training seeds), through both inference backends."""

from __future__ import annotations

import numpy as np
import pytest
from nets import dev_frame

from cardbot.vision.finder import default_finder_path, finder_proposals

pytestmark = pytest.mark.skipif(not default_finder_path().exists(), reason="no shipped finder weights")


def _nearest(props, truth):
    centres = np.array([q.mean(axis=0) for q, _ in props]).reshape(-1, 2)
    return [float(np.min(np.hypot(*(centres - np.asarray(t.center_px)).T))) if len(centres) else np.inf
            for t in truth]


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_white_cards_on_a_white_table_are_marked(backend, monkeypatch):
    # dev scene 900028: a near-white cloth, the cards' borders 0 to 15 grey levels from it
    monkeypatch.setenv("CARDBOT_INFERENCE", backend)
    img, truth, h = dev_frame(900028, "scatter")
    props = finder_proposals(img, h, (63.0, 88.0))
    assert max(_nearest(props, truth)) < 8.0
    assert len(props) <= len(truth) + 1


def test_backends_agree():
    img, _, h = dev_frame(900043, "overlap")
    got = {}
    for backend in ("numpy", "torch"):
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("CARDBOT_INFERENCE", backend)
            got[backend] = finder_proposals(img, h, (63.0, 88.0))
    assert len(got["numpy"]) == len(got["torch"])
    for (qa, sa), (qb, sb) in zip(got["numpy"], got["torch"]):
        assert abs(sa - sb) < 1e-3 and np.abs(qa - qb).max() < 0.05


def test_overlapping_cards_are_marked_at_their_centres():
    img, truth, h = dev_frame(900043, "overlap")
    near = _nearest(finder_proposals(img, h, (63.0, 88.0)), truth)
    assert np.median(near) < 4.0 and max(near) < 10.0


def test_detector_finds_and_reads_white_cards_on_a_white_table():
    """Dev scene 900028: before the network the detector found 1 of its 5 cards."""
    from cardbot.vision.detector import detect

    img, truth, h = dev_frame(900028, "scatter")
    dets = detect(img, h)
    assert sorted(d.card for d in dets) == sorted(t.code for t in truth)
    for d in dets:
        t = next(t for t in truth if t.code == d.card)
        assert np.hypot(*(np.asarray(d.center_px) - t.center_px)) < 10.0
        assert "occluded" not in d.flags  # scattered: nothing lies on any of them


def test_without_the_network_the_detector_still_works(monkeypatch):
    from cardbot.vision.detector import detect

    img, truth, h = dev_frame(900043, "overlap")
    monkeypatch.setattr("cardbot.vision.localise.finder_proposals", lambda *a, **k: None)
    dets = detect(img, h)
    assert len(dets) >= len(truth) - 3
