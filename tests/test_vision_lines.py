"""Cards rebuilt from straight edges and the card size, the batched edge snapping, the fused
identifier, and the slight-overlap / pile layouts of the virtual tabletop."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from nets import randomise_batchnorm
from topdown import card_px, table_to_image

from cardbot.sim.scene import card_corners_mm
from cardbot.sim.scene_random import LAYOUTS, STRESS_LAYOUTS, random_scene
from cardbot.sim.tabletop import default_camera
from cardbot.vision.index_net import IndexNet, IndexNetConfig, fused_for_inference, normalise_crops
from cardbot.vision.line_hypotheses import line_proposals
from cardbot.vision.localise import find_card_quads
from cardbot.vision.quad_fit import order_clockwise, refine_quad, refine_quads

PX_PER_MM = 2.0
W, H = 800, 600


def _table_to_image() -> np.ndarray:
    """Table mm (y up, origin at the frame centre) -> image px, 2 px/mm, looking straight down."""
    return table_to_image(W, H, PX_PER_MM)


def _card_px(centre_mm, angle_deg: float) -> np.ndarray:
    return card_px(centre_mm, angle_deg, _table_to_image())


def _overlapping_pair():
    """Card B lies over card A (B covers 15 % of A), both plain white on dark cloth; B casts a
    soft shadow on A. The white faces form one region. Returns (image, [A corners, B corners])."""
    a = _card_px((-28.0, 0.0), 8.0)
    b = _card_px((26.0, 4.0), 8.0)
    k = 8  # draw 8x finer, then average: exact, anti-aliased edges
    big = np.full((H * k, W * k, 3), (40, 70, 45), np.uint8)

    def poly(canvas, q, colour):
        cv2.fillPoly(canvas, [np.round(((q + 0.5) * k - 0.5) * 16).astype(np.int32)], colour, cv2.LINE_8, shift=4)

    poly(big, a, (232, 236, 238))
    on_a, shade = np.zeros(big.shape[:2], np.uint8), np.zeros(big.shape[:2], np.uint8)
    poly(on_a, a, 255)
    poly(shade, b + np.array([-2.5, 1.5]), 255)  # B's shadow falls left of it, on A only
    big[(on_a > 0) & (shade > 0)] = (150, 155, 160)
    poly(big, b, (236, 240, 242))
    img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)
    img = cv2.GaussianBlur(img, (0, 0), 0.8)
    rng = np.random.default_rng(0)
    img = np.clip(img + rng.normal(0, 2.0, img.shape), 0, 255).astype(np.uint8)
    return img, [a, b]


def _corner_error(q: np.ndarray, truth: np.ndarray) -> float:
    """Largest corner distance (px) for the best pairing of the corners (either way round)."""
    return min(float(np.abs(np.roll(order, k, axis=0) - truth).max()) for order in (q, q[::-1]) for k in range(4))


def test_line_proposals_rebuild_both_cards_of_an_overlapping_pair():
    img, truth = _overlapping_pair()
    h_i2t = np.linalg.inv(_table_to_image())
    small = cv2.resize(img, (640, 480), interpolation=cv2.INTER_AREA)
    gray = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
    face = ((gray > 150) * 255).astype(np.uint8)
    props = [p for p, _ in line_proposals(gray, face, 640 / W, h_i2t, (63.0, 88.0), [])]
    assert props, "no proposal along the straight edges"
    for t in truth:
        assert min(_corner_error(p, t) for p in props) < 4.0  # coarse: working resolution


def test_overlapping_pair_is_found_as_two_cards_on_their_edges():
    img, truth = _overlapping_pair()
    quads = find_card_quads(img, np.linalg.inv(_table_to_image()))
    assert len(quads) == 2
    for t in truth:
        errs = [_corner_error(q.corners_px, t) for q in quads]
        # A's right end is hidden under B, so its corners there come from the card size
        assert min(errs) < 1.5


def test_batched_refinement_equals_one_quad_at_a_time():
    img, truth = _overlapping_pair()
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    rng = np.random.default_rng(1)
    quads = np.array([order_clockwise(t) + rng.normal(0, 1.5, (4, 2)) for t in truth])  # (2, 4, 2)
    search = np.array([6.0, 4.0])
    out, support, locked = refine_quads(gray, quads, search, np.zeros(2), np.zeros((2, 4), bool))
    for i in range(2):
        one, s1, l1 = refine_quad(gray, quads[i], float(search[i]))
        assert np.allclose(one, out[i]) and s1 == support[i] and l1 == tuple(np.flatnonzero(locked[i]))
    # B shows all four sides: they lock onto the edges, its corners to under a pixel
    assert support[1] == 1.0 and _corner_error(out[1], truth[1]) < 0.75


def test_fused_identifier_gives_the_same_outputs():
    torch.manual_seed(0)
    model = randomise_batchnorm(IndexNet(IndexNetConfig()), mean=0.5)
    fused = fused_for_inference(model)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    x = normalise_crops(torch.randint(0, 256, (5, 56, 28, 3), dtype=torch.uint8))
    with torch.inference_mode():
        for a, b in zip(model(x), fused(x)):
            assert torch.allclose(a, b, atol=1e-4)


def _covered_share(scene) -> list[float]:
    """Per card: the share of its area covered by the cards listed after it (laid on top)."""
    size = scene.card_size_mm
    polys = [card_corners_mm(c, size).astype(np.float32) for c in scene.cards]
    out = []
    for i, p in enumerate(polys):
        over = sum(cv2.intersectConvexConvex(p, q)[0] for q in polys[i + 1:])
        out.append(over / (size[0] * size[1]))
    return out


def test_overlap_layout_covers_little_and_pile_covers_more():
    cam = default_camera()
    overlap = [s for seed in range(6) for s in _covered_share(random_scene(seed, layout="overlap", camera=cam,
                                                                             cut_probability=0.0))]
    pile = [s for seed in range(6) for s in _covered_share(random_scene(seed, layout="pile", camera=cam,
                                                                          cut_probability=0.0))]
    assert max(overlap) <= 0.20 + 1e-6 and max(overlap) > 0.02  # slight, but real, overlaps
    assert max(pile) > 0.25
    assert "pile" in STRESS_LAYOUTS and "pile" not in LAYOUTS  # "random" never draws a pile
    for seed in range(20):
        assert dict(random_scene(seed, layout="random", camera=cam).meta)["layout"] in LAYOUTS


@pytest.mark.parametrize("layout", ["spiral", "piles"])
def test_unknown_layouts_are_refused(layout):
    from cardbot.sim.scene import SceneError

    with pytest.raises(SceneError, match="pile"):
        random_scene(0, layout=layout)


def test_the_card_on_top_is_told_from_the_one_under_it():
    """B lies on A: A is flagged occluded and B, whose whole face shows, is not; A's index
    corner under B is not read (B's outline crosses A with an edge, A's does not cross B)."""
    from cardbot.vision.detector import detect

    img, (a, b) = _overlapping_pair()
    dets = detect(img, np.linalg.inv(_table_to_image()))
    by_side = sorted(dets, key=lambda d: d.center_px[0])
    assert len(by_side) == 2
    under, top = by_side
    assert np.hypot(*(np.asarray(under.center_px) - a.mean(0))) < 3 and np.hypot(*(np.asarray(top.center_px) - b.mean(0))) < 3
    assert "occluded" in under.flags and "occluded" not in top.flags


def test_stacking_reads_the_order_from_the_edges_even_for_two_whole_outlines():
    """Two outlines both rebuilt whole (fill 1): only the edges tell which lies on top. Swapping
    which card is drawn last swaps the answer; a busy picture under an outline is no edge."""
    from cardbot.vision.detector import _occluded, _stacking
    from cardbot.vision.localise import CardQuad

    img, (a, b) = _overlapping_pair()
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    quads = [CardQuad(order_clockwise(q), 1.0, False, 1.0) for q in (a, b)]
    on_top, maybe = _stacking(quads, [[1], [0]], gray)
    assert on_top == [[1], []] and maybe == [[], []]
    assert _occluded(quads, on_top, maybe) == [True, False]
    assert _occluded(quads, [[], []], [[1], [0]]) == [True, True]  # order unknown: both (neither looks free)

    # A drawn over B instead: A's outline is the one that shows inside B
    flipped = np.full_like(gray, 45)
    cv2.fillPoly(flipped, [np.round(b).astype(np.int32)], 236)
    cv2.polylines(flipped, [np.round(a).astype(np.int32)], True, 150, 2)  # A's edge (its shadow)
    cv2.fillPoly(flipped, [np.round(a).astype(np.int32)], 232)
    assert _stacking(quads, [[1], [0]], flipped)[0] == [[], [0]]

    # noise inside B where A's outline runs: a picture, not an edge, so the order stays unknown
    busy = np.full_like(gray, 45)
    cv2.fillPoly(busy, [np.round(a).astype(np.int32)], 232)
    cv2.fillPoly(busy, [np.round(b).astype(np.int32)], 236)
    noise = np.random.default_rng(1).integers(0, 255, busy.shape, dtype=np.uint8)
    inside_a = np.zeros_like(busy)
    cv2.fillPoly(inside_a, [np.round(a).astype(np.int32)], 1)
    inside_b = np.zeros_like(busy)
    cv2.fillPoly(inside_b, [np.round(b).astype(np.int32)], 1)
    both = (inside_a > 0) & (inside_b > 0)
    busy[both] = noise[both]
    assert _stacking(quads, [[1], [0]], busy)[0] == [[], []]
