"""The card detector on golden virtual-tabletop frames (tests/data/vision, see make_golden.py)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from cardbot.cards import ALL_CODES, UNKNOWN
from cardbot.vision.detector import Detection, card_angle_deg, detect, diagonal_centre, upright_corners
from cardbot.vision.identify import DEFAULT_WEIGHTS

DATA = Path(__file__).resolve().parent / "data" / "vision"
pytestmark = pytest.mark.skipif(not DEFAULT_WEIGHTS.exists(), reason="shipped identifier weights missing")


def load(name: str):
    image = cv2.imread(str(DATA / f"{name}.jpg"))
    truth = json.loads((DATA / f"{name}.json").read_text())
    return image, truth["cards"], np.array(truth["image_to_table"])


def nearest(dets: list[Detection], centre) -> tuple[Detection | None, float]:
    if not dets:
        return None, float("inf")
    dists = [float(np.hypot(d.center_px[0] - centre[0], d.center_px[1] - centre[1])) for d in dets]
    k = int(np.argmin(dists))
    return dets[k], dists[k]


@pytest.fixture(scope="module")
def golden():
    out = {}
    for name in ("scatter_overhead", "touching_oblique", "grid_oblique", "scatter_cut"):
        image, cards, h = load(name)
        out[name] = (image, cards, h, detect(image, h))
    return out


@pytest.mark.parametrize("name", ["scatter_overhead", "touching_oblique", "grid_oblique"])
def test_every_visible_card_found_on_its_edges(golden, name):
    image, cards, h, dets = golden[name]
    whole = [c for c in cards if c["visible_fraction"] >= 0.9 and not c["cut"]]
    errors, good, missed = [], 0, []
    for c in whole:
        d, dist = nearest(dets, c["center_px"])
        if dist > 15.0:
            missed.append(c["code"])
            continue
        errors.append(dist)
        # every corner on the true corner (either way round: a card face looks the same at 180 deg)
        true = np.array(c["corners_px"])
        corner_err = min(np.abs(np.roll(true, k, axis=0) - d.corners_px).max() for k in (0, 2))
        good += dist < 3.0 and corner_err < 6.0
    assert len(missed) <= 1, f"{name}: cards not found: {missed}"
    assert good >= 0.85 * len(whole), f"{name}: only {good}/{len(whole)} outlines on the card edges"
    assert np.median(errors) < 1.0


@pytest.mark.parametrize("name", ["scatter_overhead", "touching_oblique", "grid_oblique"])
def test_no_false_cards(golden, name):
    image, cards, h, dets = golden[name]
    for d in dets:
        _, dist = nearest([d], min((c["center_px"] for c in cards),
                                   key=lambda p: np.hypot(p[0] - d.center_px[0], p[1] - d.center_px[1])))
        assert dist < 15.0, f"{name}: detection at {d.center_px} matches no card"


def test_identities_on_golden_frames(golden):
    right = total = wrong = 0
    for name in ("scatter_overhead", "touching_oblique", "grid_oblique"):
        _, cards, _, dets = golden[name]
        for c in cards:
            if c["visible_fraction"] < 0.9 or c["cut"]:
                continue
            d, dist = nearest(dets, c["center_px"])
            total += 1
            right += d.card == c["code"]
            wrong += d.card not in (c["code"], UNKNOWN)
    assert right / total >= 0.9, f"{right}/{total} cards read right"
    assert wrong <= 1, f"{wrong} cards read confidently wrong"


def test_cut_card_is_flagged(golden):
    image, cards, h, dets = golden["scatter_cut"]
    cut = [c for c in cards if c["cut"]]
    assert cut, "the golden cut frame must contain a cut card"
    for c in cut:
        d, dist = nearest(dets, c["center_px"])
        if d is not None and dist < 40:
            assert "cut" in d.flags
    for d in dets:
        if d.corners_px[:, 0].min() > 5:
            assert "cut" not in d.flags, f"{d.card} at {d.center_px} is inside the frame but flagged cut"


def test_table_centre_and_angle_follow_the_homography(golden):
    image, cards, h, dets = golden["touching_oblique"]
    for d in dets:
        p = cv2.perspectiveTransform(np.array([[d.center_px]], np.float64), h)[0, 0]
        assert np.allclose(d.center_mm, p, atol=1e-6)
        assert -90.0 < d.angle_deg <= 90.0


def test_to_json_is_the_cli_object(golden):
    _, _, h, dets = golden["scatter_overhead"]
    obj = dets[0].to_json()
    assert set(obj) == {"card", "center_px", "corners_px", "angle_deg", "confidence", "flags", "center_mm"}
    assert obj["card"] in ALL_CODES + (UNKNOWN,)
    assert len(obj["corners_px"]) == 4 and all(len(p) == 2 for p in obj["corners_px"])
    json.dumps(obj)  # plain JSON types only
    plain = detect(load("scatter_overhead")[0])[0].to_json()
    assert "center_mm" not in plain


def test_rotating_the_frame_rotates_the_cards(golden):
    image, cards, h, dets = golden["scatter_overhead"]
    turned = cv2.rotate(image, cv2.ROTATE_90_COUNTERCLOCKWISE)  # (u, v) -> (v, W-1-u)
    w = image.shape[1]
    to_turned = np.array([[0.0, 1, 0], [-1, 0, w - 1], [0, 0, 1]])  # original px -> turned px
    moved = detect(turned, h @ np.linalg.inv(to_turned))
    read = [d for d in dets if d.card != UNKNOWN]
    consistent = 0
    for d in read:
        target = (d.center_px[1], w - 1 - d.center_px[0])
        m, dist = nearest(moved, target)
        if dist > 2.0 or m.card != d.card:
            continue
        # the table did not move: same centre and angle on the table ...
        same_table = np.allclose(m.center_mm, d.center_mm, atol=1.0) and _angle_gap(m.angle_deg, d.angle_deg) < 2.0
        # ... while in the image the card turned 90 deg counter-clockwise with the frame
        turned_img = _angle_gap(card_angle_deg(m.corners_px, None), card_angle_deg(d.corners_px, None) + 90.0) < 2.0
        consistent += same_table and turned_img
    assert consistent >= 0.85 * len(read), f"{consistent}/{len(read)} cards consistent after turning the frame"


def _angle_gap(a: float, b: float) -> float:
    diff = (a - b) % 180.0
    return min(diff, 180.0 - diff)


def test_upright_corners_and_angle_pure():
    # a portrait card, clockwise from its bottom-left corner in the image (v down)
    quad = np.array([[10.0, 100.0], [10.0, 10.0], [70.0, 10.0], [70.0, 100.0]])
    c = upright_corners(quad, None)
    assert np.allclose(c, [[10, 10], [70, 10], [70, 100], [10, 100]])  # TL, TR, BR, BL
    assert card_angle_deg(c, None) == pytest.approx(0.0)
    assert np.allclose(diagonal_centre(c), [40, 55])
    # turned 30 deg counter-clockwise as seen in the image
    t = np.radians(30)
    rot = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])  # CCW on screen (v down)
    turned = (quad - [40, 55]) @ rot.T + [40, 55]
    assert card_angle_deg(upright_corners(turned, None), None) == pytest.approx(30.0)
    # landscape: the angle is reported in (-90, 90]
    side = (quad - [40, 55]) @ np.array([[0, 1], [-1, 0]]).T + [40, 55]
    assert card_angle_deg(upright_corners(side, None), None) == pytest.approx(90.0)


def test_a_callable_calibration_works_like_its_homography(golden):
    image, cards, h, dets = golden["grid_oblique"]

    def to_mm(px):  # a calibration handed over as a function, as cardbot.perception keeps it
        return cv2.perspectiveTransform(np.asarray(px, np.float64).reshape(1, -1, 2), h)[0]

    again = detect(image, to_mm)
    assert [d.card for d in again] == [d.card for d in dets]
    for a, b in zip(again, dets):
        assert np.allclose(a.center_px, b.center_px, atol=0.05)
        assert np.allclose(a.center_mm, b.center_mm, atol=0.1)


def test_a_tinted_white_card_is_a_card_and_a_coloured_note_is_not():
    """Coloured light: the brightest card is blown out (no tint left) while another still shows
    the light's purple; both are cards. A yellow note of a card's size is not."""
    from cardbot.vision import segment

    img = np.zeros((600, 900, 3), np.uint8)
    img[:] = (150, 60, 140)  # purple cloth (BGR)
    img = np.clip(img + np.random.default_rng(0).normal(0, 4, img.shape), 0, 255).astype(np.uint8)
    for centre_px, colour in (((200, 300), (255, 255, 255)), ((450, 300), (235, 190, 235)), ((700, 300), (60, 215, 240))):
        cv2.fillPoly(img, [cv2.boxPoints((centre_px, (126, 176), 10)).astype(np.int32)], colour, lineType=cv2.LINE_AA)
    lab = segment.light_chroma(img)
    assert segment.white_cast(lab) < 20 < segment.unclipped_cast(lab)
    found = sorted(round(d.center_px[0]) for d in detect(img, np.diag([0.5, 0.5, 1.0])))  # 2 px per mm
    assert len(found) == 2 and abs(found[0] - 200) <= 2 and abs(found[1] - 450) <= 2


def test_nudged_outlines_shift_and_turn_about_the_card():
    from cardbot.vision.detector import NUDGE_DEG, NUDGE_SHARE, _nudged

    q = np.array([[100.0, 50.0], [160.0, 50.0], [160.0, 134.0], [100.0, 134.0]])
    out = _nudged(q)
    assert len(out) == 27 and np.allclose(out[0], q)
    shifts = {tuple(np.round(v.mean(axis=0) - q.mean(axis=0), 6)) for v in out}
    step = NUDGE_SHARE * 60.0
    assert shifts == {(i * step, j * step) for i in (0, -1, 1) for j in (0, -1, 1)}
    angles = {round(np.degrees(np.arctan2(*(v[1] - v[0])[::-1])), 6) for v in out}
    assert angles == {0.0, -NUDGE_DEG, NUDGE_DEG}
    for v in out:  # a turn and a shift: the card keeps its size
        assert np.allclose(np.linalg.norm(v[1] - v[0]), 60.0) and np.allclose(np.linalg.norm(v[3] - v[0]), 84.0)
