"""The detector's error paths, its pure parts (crops, pooling, quads) and the identifier trainer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cardbot.cards import UNKNOWN
from cardbot.cli.common import new_app
from cardbot.errors import BadInput, CardbotError
from cardbot.vision.detector import detect
from cardbot.vision.errors import BadImage, IdentifierWeightsError
from cardbot.vision.identify import CROP_H_MM, CROP_PX_PER_MM, CROP_W_MM, Identifier, corner_crops, pool_reading
from cardbot.vision.index_net import IndexNet, checkpoint_dict
from cardbot.vision.localise import find_card_quads, refine_quad


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory):
    """An untrained but well-formed checkpoint, so these tests do not need the shipped weights."""
    path = tmp_path_factory.mktemp("w") / "tiny.pt"
    torch.manual_seed(0)
    torch.save(checkpoint_dict(IndexNet(), {"note": "untrained"}), path)
    return Identifier(path)


@pytest.mark.parametrize("bad, words", [
    ("not an image", "numpy image array"),
    (np.zeros((100, 100), np.uint8), "grey"),
    (np.zeros((100, 100, 3), np.float32), "uint8"),
    (np.zeros((20, 30, 3), np.uint8), "too small"),
    (np.zeros((100, 100, 5), np.uint8), "BGR"),
])
def test_bad_images_are_refused_with_a_reason(bad, words, tiny_weights):
    with pytest.raises(BadImage, match=words) as e:
        detect(bad, identifier=tiny_weights)
    assert isinstance(e.value, CardbotError)


@pytest.mark.parametrize("h", [np.eye(2), np.full((3, 3), np.nan), np.zeros((3, 3))])
def test_bad_homography_is_refused(h, tiny_weights):
    with pytest.raises(BadInput, match="3x3 homography"):
        detect(np.full((120, 160, 3), 90, np.uint8), h, identifier=tiny_weights)


def test_missing_and_corrupt_weights(tmp_path):
    with pytest.raises(IdentifierWeightsError, match="not found"):
        Identifier(tmp_path / "nope.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a checkpoint")
    with pytest.raises(IdentifierWeightsError, match="not usable"):
        Identifier(junk)
    other = tmp_path / "other.pt"
    torch.save({"kind": "something-else"}, other)
    with pytest.raises(IdentifierWeightsError, match="not usable"):
        Identifier(other)


def test_empty_tables_give_no_cards(tiny_weights):
    rng = np.random.default_rng(0)
    flat = np.full((360, 640, 3), (40, 90, 30), np.uint8)  # green cloth
    noisy = np.clip(flat + rng.normal(0, 12, flat.shape), 0, 255).astype(np.uint8)
    white = np.full((360, 640, 3), 235, np.uint8)
    for img in (flat, noisy, white):
        assert detect(img, identifier=tiny_weights) == []


def _card_image(angle_deg: float = 20.0):
    """A plain white card (63 x 88 units, 2 px/unit) on dark cloth, and its true corners."""
    img = np.full((480, 640, 3), (50, 60, 45), np.uint8)
    t = np.radians(angle_deg)
    rot = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
    local = np.array([[-63, -88], [63, -88], [63, 88], [-63, 88]], np.float64)
    corners = local @ rot.T + [320.3, 240.6]
    import cv2

    # area-exact rendering: draw 8x finer, then average (pixel centres at integer coordinates)
    k = 8
    big = cv2.resize(img, None, fx=k, fy=k, interpolation=cv2.INTER_NEAREST)
    fine = (corners + 0.5) * k - 0.5
    cv2.fillPoly(big, [np.round(fine * 16).astype(np.int32)], (235, 238, 240), cv2.LINE_8, shift=4)
    return cv2.resize(big, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_AREA), corners


def test_localiser_finds_a_plain_card_to_sub_pixel():
    img, corners = _card_image()
    quads = find_card_quads(img)
    assert len(quads) == 1
    q = quads[0]
    err = min(np.abs(np.roll(q.corners_px, k, axis=0) - corners).max() for k in range(4))
    assert err < 0.6
    assert not q.cut and q.fill > 0.9


def test_refine_moves_a_shifted_quad_back_onto_the_edges():
    img, corners = _card_image(0.0)
    gray = img.mean(axis=2).astype(np.uint8)
    clockwise = corners[[0, 1, 2, 3]]  # TL, TR, BR, BL (v down): clockwise on screen
    shrunk = clockwise + np.array([[3, 3], [-3, 3], [-3, -3], [3, -3]])
    out, support, locked = refine_quad(gray, shrunk, 6.0)
    assert support == 1.0 and locked == (0, 1, 2, 3)
    assert np.abs(out - clockwise).max() < 0.5


def test_card_at_the_image_edge_is_cut(tiny_weights):
    img, corners = _card_image(0.0)
    shifted = img[:, 300:].copy()  # the card's left part leaves the frame
    dets = detect(shifted, identifier=tiny_weights)
    assert len(dets) == 1 and "cut" in dets[0].flags


def test_crops_come_from_the_right_corners():
    # an image that is the card itself at 2 px/unit: TL crop = top-left pixels, BR crop = the
    # bottom-right ones turned 180 degrees
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, (176, 126, 3), dtype=np.uint8)
    corners = np.array([[-0.5, -0.5], [125.5, -0.5], [125.5, 175.5], [-0.5, 175.5]])
    crops = corner_crops(img, corners, (63.0, 88.0), ("tl", "br", "tr", "bl"))
    h, w = round(CROP_H_MM * CROP_PX_PER_MM), round(CROP_W_MM * CROP_PX_PER_MM)
    assert crops.shape == (4, h, w, 3)
    assert np.array_equal(crops[0], img[:h, :w])
    assert np.array_equal(crops[1], img[::-1, ::-1][:h, :w])
    assert np.array_equal(crops[2], img[:h, -w:])
    assert np.array_equal(crops[3], img[::-1, ::-1][:h, -w:])


def test_pooling_agreement_and_unknown():
    def onehot(rank, suit, p=0.98):
        r = np.full(14, (1 - p) / 13)
        r[rank] = p
        s = np.full(5, (1 - p) / 4)
        s[suit] = p
        return r, s

    a, b = onehot(9, 2), onehot(9, 2)  # two corners agree: 10 of hearts
    r = pool_reading(np.stack([a[0], b[0]]), np.stack([a[1], b[1]]), 0.6)
    assert r.card == "10h" and r.confidence > 0.9
    c = onehot(4, 0)  # the other corner says 5 of clubs: not sure any more
    r = pool_reading(np.stack([a[0], c[0]]), np.stack([a[1], c[1]]), 0.6)
    assert r.card == UNKNOWN and r.confidence < 0.6
    blank = onehot(13, 4)  # both corners show no index
    r = pool_reading(np.stack([blank[0], blank[0]]), np.stack([blank[1], blank[1]]), 0.6)
    assert r.card == UNKNOWN and r.index_seen < 0.1


def test_train_identifier_command_writes_usable_weights(tmp_path):
    from cardbot.cli.train_identifier_cmd import add_to

    train_app = new_app("train")

    @train_app.callback()
    def _group() -> None:  # a group, as `cardbot train` is once other commands join it
        pass

    add_to(train_app)
    out = tmp_path / "w.pt"
    runner = CliRunner()
    res = runner.invoke(train_app, ["identifier", "--out", str(out), "--steps", "2", "--pool", "256",
                                    "--styles", "1", "--synthetic", "1"])
    assert res.exit_code == 0, res.output
    ident = Identifier(out)
    assert ident.meta["trained_steps"] == 2
    rank_p, suit_p = ident.probabilities(np.zeros((3, 56, 28, 3), np.uint8))
    assert rank_p.shape == (3, 14) and np.allclose(rank_p.sum(1), 1)
    bad = runner.invoke(train_app, ["identifier", "--out", str(tmp_path / "w.bin"), "--steps", "2"])
    assert bad.exit_code == 2 and "should end in .pt" in bad.output
