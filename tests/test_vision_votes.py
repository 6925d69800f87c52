"""The thorough search: card-size boxes voted for by straight edges anywhere on the table
(cardbot/vision/rect_votes.py), on constructed frames and on a virtual-tabletop scene."""

from __future__ import annotations

import cv2
import numpy as np
from topdown import card_px, table_to_image

from cardbot.vision.outline import FrameContext
from cardbot.vision.rect_votes import rect_proposals
from cardbot.vision.segment import grey_blur_of, light_chroma, unclipped_cast, white_cast

PX_PER_MM = 2.0
W, H = 960, 640
SCALE = 640 / W  # the localiser's working scale for this frame


def _table_to_image() -> np.ndarray:
    """Table mm (y up, origin at the frame centre) -> image px, 2 px/mm, looking straight down."""
    return table_to_image(W, H, PX_PER_MM)


def _card_px(centre_mm, angle_deg: float) -> np.ndarray:
    return card_px(centre_mm, angle_deg, _table_to_image())


CARDS = [((-130.0, 40.0), 17.0), ((20.0, -50.0), -33.0), ((150.0, 60.0), 61.0)]


def _frame(table_bgr, cards=CARDS, card_bgr=(236, 238, 240)) -> tuple[np.ndarray, list[np.ndarray]]:
    """A frame of white cards on a table image, each with a soft shadow, lightly blurred and noised."""
    img = table_bgr.copy()
    quads = [_card_px(c, a) for c, a in cards]
    for q in quads:
        shade = np.zeros(img.shape[:2], np.uint8)
        cv2.fillPoly(shade, [np.round(q + [2.0, 2.0]).astype(np.int32)], 255)
        img[shade > 0] = (img[shade > 0] * 0.8).astype(np.uint8)
        cv2.fillPoly(img, [np.round(q * 16).astype(np.int32)], card_bgr, cv2.LINE_AA, shift=4)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    noise = np.random.default_rng(0).normal(0, 2.0, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8), quads


def _context(img: np.ndarray) -> FrameContext:
    small = cv2.resize(img, (round(W * SCALE), round(H * SCALE)), interpolation=cv2.INTER_AREA)
    lab = light_chroma(small)
    empty = np.zeros(small.shape[:2], np.uint8)
    return FrameContext(SCALE, (small.shape[1], small.shape[0]), (W, H), empty, empty, small, lab, white_cast(lab),
                        np.linalg.inv(_table_to_image()), (63.0, 88.0), grey_blur_of(lab), unclipped_cast(lab))


def _corner_error(q: np.ndarray, truth: np.ndarray) -> float:
    """Largest corner distance (px) for the best pairing of the corners (either way round)."""
    return min(float(np.abs(np.roll(order, k, axis=0) - truth).max()) for order in (q, q[::-1]) for k in range(4))


def test_votes_find_white_cards_on_a_pale_table_where_no_face_mask_helps():
    # a pale, grey table a little darker than the cards: the face mask given is empty on purpose
    img, quads = _frame(np.full((H, W, 3), 205, np.uint8))
    props = rect_proposals(_context(img), [])
    for t in quads:
        # coarse (the top view has 0.5 px per mm, 4 px of this frame): refinement makes it exact
        assert min(_corner_error(p, t) for p in props) < 10.0
    centres = np.array([t.mean(0) for t in quads])
    for p in props:  # nothing proposed away from the cards (their sides may propose neighbours)
        assert np.min(np.linalg.norm(centres - p.mean(0), axis=1)) < 120.0


def test_votes_leave_known_cards_alone():
    img, quads = _frame(np.full((H, W, 3), 205, np.uint8))
    assert rect_proposals(_context(img), quads) == []
    # knowing two of them, only the third is proposed
    props = rect_proposals(_context(img), quads[:2])
    assert props and all(_corner_error(p, quads[2]) < 10.0 for p in props[:1])


def _checks(colour_a, colour_b, pitch_px: int = 126) -> np.ndarray:
    """A cloth of squares of a card's width, in two colours."""
    yy, xx = np.mgrid[0:H, 0:W]
    light = ((xx // pitch_px + yy // pitch_px) % 2 == 0)[..., None]
    return np.where(light, np.array(colour_a, np.uint8), np.array(colour_b, np.uint8)).astype(np.uint8)


def test_no_boxes_on_a_coloured_cloth_whose_stripes_line_up_like_cards():
    # squares one card wide: every run of sides looks like a card's border, but the inside of a
    # box there is pink or green, not a card's grey-white margin
    coloured = _checks((150, 90, 230), (90, 200, 110))
    assert rect_proposals(_context(coloured), []) == []
    # the same cloth in greys: boxes are proposed (so the colour is what refused them above)
    grey = _checks((215, 215, 215), (120, 120, 120))
    assert rect_proposals(_context(grey), []) != []


def test_thorough_search_finds_more_cards_on_a_pale_patterned_table(monkeypatch):
    """A development scene (seed 900085: a grid of white cards on a pale table printed with a
    lattice of lines, where three cards are no region of the face mask): without the finder
    network (no weights installed), the thorough search finds cards the default misses, and
    every card it adds is a real one; with the network, the default finds them all."""
    from cardbot.sim.tabletop import random_camera, random_scene, render
    from cardbot.vision.detector import detect
    from cardbot.vision.finder import default_finder_path

    seed = 900085
    cam = random_camera(seed)
    shot = render(random_scene(seed, layout="grid", camera=cam), cam, seed)
    h = np.linalg.inv(cam.homography_table_to_image())
    truth = np.array([t.center_px for t in shot.cards])

    def matched(dets):
        return {int(np.argmin(np.linalg.norm(truth - d.center_px, axis=1))) for d in dets
                if np.min(np.linalg.norm(truth - d.center_px, axis=1)) < 15.0}

    with_network = detect(shot.image_bgr, h)
    monkeypatch.setattr("cardbot.vision.localise.finder_proposals", lambda *a, **k: None)
    fast = detect(shot.image_bgr, h)
    thorough = detect(shot.image_bgr, h, thorough=True)
    assert len(matched(thorough)) >= len(matched(fast)) + 2
    extra = len(thorough) - len(fast)
    assert len(matched(thorough)) - len(matched(fast)) == extra  # each added detection is a true card
    if default_finder_path().exists():
        assert len(matched(with_network)) == len(with_network) == len(truth)
