"""The whole-face reader: its crop, its training data and loop, how its reading joins the
corners', and its CLI (the shipped weights on renders are tested at the end)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cardbot.cards import RANKS, SUITS, UNKNOWN
from cardbot.vision.errors import IdentifierWeightsError
from cardbot.vision.face_read import (FACE_H_PX, FACE_W_PX, FaceReader, default_face_path, face_crop,
                                      joined_reading, load_face_reader)
from cardbot.vision.identify import CardReading
from cardbot.vision.train_face import NONE_RANK, TrainConfig, load_shards, render_shards, scene_crops, train

SIZE_MM = (63.0, 88.0)


def test_the_crop_is_the_upright_card_whatever_its_turn_in_the_frame():
    # a grey card turned 30 degrees with a red square in its top-left corner and a blue one bottom-right
    img = np.full((400, 400, 3), 40, np.uint8)
    card = np.array([[0, 0], [63, 0], [63, 88], [0, 88]], np.float64) * 2.5
    a = np.radians(30)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    corners = (card - card.mean(0)) @ rot.T + 200
    to_img = cv2.getPerspectiveTransform(card.astype(np.float32), corners.astype(np.float32))
    face = np.full((220, 158, 3), 200, np.uint8)
    face[5:40, 5:40] = (0, 0, 255)
    face[180:215, 118:153] = (255, 0, 0)
    cv2.warpPerspective(face, to_img, (400, 400), img, borderMode=cv2.BORDER_TRANSPARENT)
    crop = face_crop(img, corners, SIZE_MM)
    assert crop.shape == (FACE_H_PX, FACE_W_PX, 3)
    assert tuple(crop[5, 5]) == pytest.approx((0, 0, 255), abs=40)  # red top left
    assert tuple(crop[-5, -5]) == pytest.approx((255, 0, 0), abs=40)  # blue bottom right
    assert tuple(crop[FACE_H_PX // 2, FACE_W_PX // 2]) == pytest.approx((200, 200, 200), abs=10)
    assert tuple(face_crop(img, corners[[2, 3, 0, 1]], SIZE_MM)[5, 5]) == pytest.approx((255, 0, 0), abs=40)


def test_training_crops_carry_the_rendered_cards_identities():
    from cardbot.sim.scene_random import LAYOUTS
    from cardbot.sim.tabletop import random_camera, random_scene, render

    seed = 3_000_007
    crops, ranks, suits = scene_crops(seed)
    cam = random_camera(seed)
    truth = render(random_scene(seed, layout=LAYOUTS[seed % len(LAYOUTS)], camera=cam), cam, seed).cards
    want = sorted(t.code for t in truth if t.visible_fraction >= 0.8 and not t.cut)
    got = sorted(RANKS[r] + SUITS[s] for r, s in zip(ranks, suits) if r != NONE_RANK)
    assert got == want and len(want) >= 3
    assert (ranks == NONE_RANK).sum() == 1 and crops.shape == (len(want) + 1, FACE_H_PX, FACE_W_PX, 3)


def _reading(rank: int, suit: int, sharp: float) -> CardReading:
    r = np.full(13, (1 - sharp) / 12)
    r[rank] = sharp
    s = np.full(4, (1 - sharp) / 3)
    s[suit] = sharp
    card = RANKS[rank] + SUITS[suit] if sharp > 0.8 else UNKNOWN
    return CardReading(card, sharp * sharp, r, s, 0.9)


def _face(rank: int, suit: int, sharp: float, none: float = 0.0):
    r = np.full(14, (1 - sharp - none) / 12)
    r[rank], r[-1] = sharp, none
    s = np.full(5, (1 - sharp - none) / 3)
    s[suit], s[-1] = sharp, none
    return r, s


def test_the_face_decides_where_the_corners_are_unsure():
    from cardbot.vision.detector import FACE_WEIGHT

    flat = CardReading(UNKNOWN, 0.1, np.full(13, 1 / 13), np.full(4, 0.25), 0.2)
    got = joined_reading(flat, *_face(7, 3, 0.99), 0.6, FACE_WEIGHT)
    assert got.card == "8s" and got.confidence > 0.9
    # a face the network does not see as a card changes nothing
    unsure = _reading(7, 0, 0.7)
    assert joined_reading(unsure, *_face(2, 3, 0.0, none=0.99), 0.6, FACE_WEIGHT).card == UNKNOWN
    # agreeing views make each other surer, disagreeing ones less sure
    agree = joined_reading(unsure, *_face(7, 0, 0.8), 0.6, FACE_WEIGHT)
    clash = joined_reading(unsure, *_face(7, 3, 0.8), 0.6, FACE_WEIGHT)
    assert agree.card == "8c" and agree.confidence > 0.9 > unsure.confidence
    assert clash.confidence < agree.confidence


def test_a_face_sure_of_itself_does_not_overrule_a_clearly_read_suit():
    """A real deck's diamonds read as hearts by the face network at 1.00: the floor keeps the
    corners' clear reading of the suit."""
    from cardbot.vision.detector import FACE_WEIGHT

    corner = _reading(5, 1, 0.999)  # 6d
    assert joined_reading(corner, *_face(5, 2, 0.9999), 0.6, FACE_WEIGHT).card == "6d"
    assert joined_reading(corner, *_face(5, 2, 0.9999), 0.6, FACE_WEIGHT, floor=0.0).card == "6h"


def test_a_missing_or_wrong_weights_file(tmp_path):
    from cardbot.vision.identify import Identifier

    assert load_face_reader(tmp_path / "none.pt") is None
    with pytest.raises(IdentifierWeightsError, match="not found"):
        FaceReader(tmp_path / "none.pt")
    for backend in ("numpy", "torch"):  # each reader refuses the other's weights
        with pytest.raises(IdentifierWeightsError, match="index-reader weights, not the face reader's"):
            FaceReader(default_face_path().parent / "card-identifier.pt", backend)
        if default_face_path().exists():
            with pytest.raises(IdentifierWeightsError, match="face-reader weights, not the index reader's"):
                Identifier(default_face_path(), backend)


def test_renders_train_into_a_reader_that_loads_and_resumes(tmp_path):
    data = tmp_path / "faces"
    assert render_shards(data, scenes=4, shard=2, log=lambda _: None) == 2
    assert render_shards(data, scenes=4, shard=2, log=lambda _: None) == 0  # resumable: nothing left
    assert len(load_shards(data)) == 2
    out = tmp_path / "face.pt"
    lines = []
    train(data, out, TrainConfig(epochs=2, batch=8, threads=1), log=lines.append)
    assert len(lines) == 2 and '"card_acc"' in lines[0]
    reader = FaceReader(out, backend="torch")
    crops = load_shards(data)[-1][0]
    rank_p, suit_p = reader.probabilities(crops)
    assert rank_p.shape == (len(crops), 14) and np.allclose(rank_p.sum(1), 1)
    np_rank, np_suit = FaceReader(out, backend="numpy").probabilities(crops)
    assert np.abs(np_rank - rank_p).max() < 1e-4 and np.abs(np_suit - suit_p).max() < 1e-4
    train(data, out, TrainConfig(epochs=3, batch=8, threads=1), resume=True, log=lines.append)
    assert len(lines) == 3 and '"epoch": 3' in lines[-1]


def test_cli_errors(tmp_path):
    from typer.testing import CliRunner

    from cardbot.cli.app import app

    r = CliRunner().invoke(app, ["train", "faces", "--data", str(tmp_path)])
    assert r.exit_code != 0 and "holds no shards" in r.output
    r = CliRunner().invoke(app, ["data", "faces", "--out", str(tmp_path), "--worker", "2", "--workers", "2"])
    assert r.exit_code != 0 and "--worker" in r.output
    (tmp_path / "shard-00000.npz").write_bytes(b"")
    r = CliRunner().invoke(app, ["train", "faces", "--data", str(tmp_path), "--out", str(tmp_path / "f.txt")])
    assert r.exit_code != 0 and "should end in .pt" in r.output
