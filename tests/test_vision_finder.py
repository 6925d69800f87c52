"""The card finder network: its labels, decoding, training loop and CLI (the shipped weights'
behaviour on frames is in test_vision_finder_weights.py)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from nets import randomise_batchnorm

from cardbot.vision.finder_data import CARD_FIELDS, card_targets, load_shards, render_shards
from cardbot.vision.finder_maps import OUT_CHANNELS, SIZE_UNIT_PX, STRIDE, decode, quads_of
from cardbot.vision.finder_net import load_finder
from cardbot.vision.train_finder import TrainConfig, flipped, targets, train

HW = (180, 320)


def _cards() -> np.ndarray:
    rows = []
    for cx, cy, deg, vis in ((40.3, 50.9, 10.0, 1.0), (200.0, 120.2, 95.0, 0.8), (281.7, 33.3, -40.0, 0.6)):
        a = math.radians(deg)
        rows.append([cx, cy, math.cos(2 * a), math.sin(2 * a), 18.0, 12.5, vis])
    return np.array(rows, np.float32)


def _maps_from_targets(cards: np.ndarray) -> np.ndarray:
    """The maps a perfect network would output for these labels."""
    heat, _, reg = targets(cards, HW)
    maps = np.zeros((OUT_CHANNELS,) + heat.shape, np.float32)
    maps[0] = -10.0
    for row, col, *vals in reg:
        maps[0, int(row), int(col)] = 10.0
        maps[1:, int(row), int(col)] = vals
    return maps


def test_decoding_a_perfect_output_gives_back_every_card():
    cards = _cards()
    found = decode(_maps_from_targets(cards), threshold=0.5)
    assert len(found) == len(cards)
    for t in cards:
        f = found[np.argmin(np.hypot(found[:, 1] - t[0], found[:, 2] - t[1]))]
        assert f[1:3] == pytest.approx(t[:2], abs=1e-4)
        assert math.cos(2 * f[3]) == pytest.approx(t[2], abs=1e-5)
        assert math.sin(2 * f[3]) == pytest.approx(t[3], abs=1e-5)
        assert f[4:6] == pytest.approx(t[4:6], abs=1e-4)


def test_mostly_hidden_cards_are_neither_rewarded_nor_punished():
    cards = _cards()
    cards[1, 6] = 0.3
    heat, weight, reg = targets(cards, HW)
    assert len(reg) == 2 and (heat >= 1.0).sum() == 2
    r, c = int(cards[1, 1] // STRIDE), int(cards[1, 0] // STRIDE)
    assert weight[r, c] == 0.0 and heat[r, c] < 0.01
    assert weight.mean() > 0.99


def _card_mask(cards: np.ndarray) -> np.ndarray:
    rows = np.c_[np.ones(len(cards)), cards[:, :2], 0.5 * np.arctan2(cards[:, 3], cards[:, 2]), cards[:, 4:6]]
    mask = np.zeros((HW[0] * 4, HW[1] * 4), np.uint8)
    for q in quads_of(rows, 1.0):
        # drawn at 4x with pixel i's centre at i + 3/8 (the label convention)
        cv2.fillConvexPoly(mask, np.int32(np.round((q - 0.375) * 4 + 1.5)), 255)
    return mask


@pytest.mark.parametrize("lr,ud", [(True, False), (False, True), (True, True)])
def test_flipped_labels_lie_on_the_flipped_cards(lr, ud):
    cards = _cards()
    mask = _card_mask(cards)
    mask = mask[:, ::-1] if lr else mask
    mask = mask[::-1] if ud else mask
    moved = _card_mask(flipped(cards, HW, lr, ud))
    inter = np.logical_and(mask > 0, moved > 0).sum()
    assert inter / np.logical_or(mask > 0, moved > 0).sum() > 0.97
    assert np.allclose(flipped(flipped(cards, HW, lr, ud), HW, lr, ud), cards, atol=1e-4)


def test_card_targets_from_corners():
    # an upright 40 x 60 px card at (100, 80) px, frame shrunk by 1/2
    corners = np.array([[80, 50], [120, 50], [120, 110], [80, 110]], np.float64)
    t = card_targets(corners, (100.0, 80.0), 0.9, 0.5)
    assert t.shape == (CARD_FIELDS,)
    assert t[:2] == pytest.approx([50.0, 40.0])
    assert t[2:4] == pytest.approx([-1.0, 0.0], abs=1e-6)  # long axis down the image: 2a = 180 deg
    assert t[4:7] == pytest.approx([15.0, 10.0, 0.9])


def test_rendered_shards_train_and_resume(tmp_path):
    data = tmp_path / "data"
    assert render_shards(data, scenes=6, shard=2, log=lambda s: None) == 3
    assert render_shards(data, scenes=6, shard=2, log=lambda s: None) == 0  # resumes: nothing left
    images, cards = load_shards(data)
    assert images.shape == (6, 180, 320, 3) and len(cards) == 6
    assert all(c.shape[1] == CARD_FIELDS and len(c) >= 1 for c in cards)
    assert all(((c[:, 0] > -40) & (c[:, 0] < 360) & (c[:, 4] > c[:, 5])).all() for c in cards)
    out = tmp_path / "f.pt"
    cfg = TrainConfig(epochs=1, batch=2, width=8, threads=1, val_images=2)
    train(data, out, cfg, log=lambda s: None)
    net = load_finder(out)
    with torch.no_grad():
        maps = net(torch.zeros(1, 3, 180, 320))
    assert maps.shape == (1, OUT_CHANNELS, 45, 80)
    lines = []
    train(data, out, TrainConfig(epochs=2, batch=2, width=8, threads=1, val_images=2), resume=True, log=lines.append)
    assert len(lines) == 1 and '"epoch": 2' in lines[0]
    assert torch.load(str(out.with_suffix(".last.pt")), weights_only=True)["epoch"] == 2


def test_size_unit_keeps_card_sizes_near_one():
    # a card's half sizes in input px (13 to 25 at 320 px) are predicted near 1 (what L1 suits)
    assert 0.5 < 13 / SIZE_UNIT_PX and 25 / SIZE_UNIT_PX < 2.0


def test_cli_errors(tmp_path):
    from typer.testing import CliRunner

    from cardbot.cli.app import app

    r = CliRunner().invoke(app, ["train", "finder", "--data", str(tmp_path)])
    assert r.exit_code != 0 and "holds no shards" in r.output
    r = CliRunner().invoke(app, ["data", "finder", "--out", str(tmp_path), "--worker", "2", "--workers", "2"])
    assert r.exit_code != 0 and "--worker" in r.output


def _small_net(seed: int):
    """An eval-mode FinderNet (width 8) whose BatchNorms are not the identity."""
    from cardbot.vision.finder_net import FinderConfig, FinderNet

    torch.manual_seed(seed)
    return randomise_batchnorm(FinderNet(FinderConfig(width=8)))


def test_numpy_inference_matches_torch():
    from cardbot.vision.np_finder_net import NpFinderNet

    net = _small_net(3)
    img = np.random.default_rng(0).integers(0, 256, (37, 70, 3), dtype=np.uint8)  # odd sizes: strides round up
    with torch.no_grad():
        want = net(torch.from_numpy(img.transpose(2, 0, 1).copy()).float()[None] / 255.0)[0].numpy()
    got = NpFinderNet({"state_dict": {k: v.numpy() for k, v in net.state_dict().items()}})(img)
    assert got.shape == want.shape
    assert np.abs(got - want).max() < 1e-4


def test_folded_batchnorm_gives_the_same_maps():
    from cardbot.vision.finder_net import fused_for_inference

    net = _small_net(1)
    fused = fused_for_inference(net)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    x = torch.rand(1, 3, 45, 61)
    with torch.no_grad():
        assert torch.allclose(net(x), fused(x), atol=1e-4)


def test_cli_says_when_there_are_too_few_frames(tmp_path):
    from typer.testing import CliRunner

    from cardbot.cli.app import app

    render_shards(tmp_path, scenes=2, shard=2, log=lambda s: None)
    r = CliRunner().invoke(app, ["train", "finder", "--data", str(tmp_path), "--out", str(tmp_path / "f.pt")])
    assert r.exit_code == 2 and "holds 2 frames" in r.output and "cardbot data finder" in r.output
    assert not (tmp_path / "f.pt").exists()
