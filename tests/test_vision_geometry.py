"""The localiser's vectorised geometry (point-in-polygon against OpenCV's own test, the hull's
best quad, region coverage, corner angles, the size prior's area reading) and how the detector
reads a card that others overlap (which corners, how disagreeing corners are pooled)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cardbot.vision.outline import angles_ok
from cardbot.vision.quad_fit import order_clockwise, points_in_polygon, poly_area, quad_from_hull
from cardbot.vision.region_candidates import coverage, coverages
from cardbot.vision.size_prior import TOO_SMALL, classify_region


def _star_polygon(rng, n: int) -> np.ndarray:
    """A simple (star-shaped) polygon with integer vertices, as findContours gives them."""
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = rng.uniform(20, 60, n)
    return np.round(np.stack([100 + r * np.cos(ang), 100 + r * np.sin(ang)], 1))


@pytest.mark.parametrize("seed", range(20))
def test_points_in_polygon_agrees_with_opencv(seed):
    rng = np.random.default_rng(seed)
    poly = _star_polygon(rng, int(rng.integers(5, 40)))
    pts = np.vstack([rng.uniform(30, 170, (200, 2)),
                     poly[:5],  # vertices: on the border, so inside
                     (poly[:4] + poly[1:5]) / 2])  # edge midpoints: on the border too
    ref = np.array([cv2.pointPolygonTest(poly.astype(np.float32).reshape(-1, 1, 2), (float(x), float(y)), False) >= 0
                    for x, y in pts])
    assert np.array_equal(points_in_polygon(pts, poly), ref)


def test_points_in_polygon_ignores_repeated_vertices():
    square = np.array([[0, 0], [10, 0], [10, 0], [10, 10], [0, 10]], float)  # a vertex twice
    got = points_in_polygon(np.array([[5, 5], [15, 5], [5, -1], [10, 5]]), square)
    assert got.tolist() == [True, False, False, True]


def test_quad_from_hull_finds_a_card_with_a_clipped_corner():
    # a card with one corner hidden (cut off diagonally): the quad rebuilds the corner
    card = np.array([[100, 100], [200, 100], [200, 240], [100, 240]], float)
    clipped = np.array([[100, 100], [200, 100], [200, 210], [170, 240], [100, 240]], np.int32)
    quad = quad_from_hull(cv2.convexHull(clipped.reshape(-1, 1, 2)))
    assert quad is not None
    err = np.abs(order_clockwise(quad)[:, None, :] - card[None]).sum(2).min(1)  # each corner to its nearest truth
    assert err.max() < 1e-6


def test_quad_from_hull_refuses_a_triangle():
    tri = np.array([[0, 0], [100, 0], [50, 80]], np.int32).reshape(-1, 1, 2)
    assert quad_from_hull(cv2.convexHull(tri)) is None


def test_coverages_of_quads_inside_half_and_outside_a_region():
    region = np.array([[0, 0], [100, 0], [100, 100], [0, 100]], float)
    quads = np.array([[[10, 10], [90, 10], [90, 90], [10, 90]],  # inside
                      [[50, 10], [150, 10], [150, 90], [50, 90]],  # half in
                      [[200, 200], [260, 200], [260, 260], [200, 260]]], float)  # outside
    got = coverages(quads, region)
    assert got[0] == 1.0 and got[2] == 0.0 and 0.35 <= got[1] <= 0.65
    assert coverage(quads[1], region) == pytest.approx(got[1])


def test_angles_ok_accepts_a_rectangle_and_refuses_a_sliver():
    assert angles_ok(np.array([[0, 0], [63, 0], [63, 88], [0, 88]], float))
    assert not angles_ok(np.array([[0, 0], [100, 0], [130, 20], [30, 20]], float))  # 34 deg corners


def test_classify_region_reports_its_area_in_cards():
    h = np.eye(3)  # image px = table mm
    card = np.array([[0, 0], [63, 0], [63, 88], [0, 88]], float)
    whole = classify_region(card, h, (63.0, 88.0))
    assert whole.kind == "card" and whole.area_cards == pytest.approx(1.0, abs=0.01)
    assert poly_area(whole.quads_px[0]) == pytest.approx(63 * 88, rel=0.01)
    scrap = classify_region(card * 0.3, h, (63.0, 88.0))
    assert scrap.kind == "reject" and scrap.area_cards < TOO_SMALL


def test_an_index_under_another_card_is_not_read():
    from cardbot.vision.detector import _visible_corners

    upright = np.array([[100, 100], [163, 100], [163, 188], [100, 188]], float)  # 1 px per mm, TL..BL
    # a card lying over the top-left corner of this one (its own corner on the index)
    over_tl = np.array([[60, 60], [123, 60], [123, 148], [60, 148]], float)
    got = _visible_corners(upright, [over_tl], (63.0, 88.0))
    assert "tl" not in got and {"br", "tr"} <= set(got)
    # nothing over it: every corner; everything covered: every corner too (the reading decides)
    assert _visible_corners(upright, [], (63.0, 88.0)) == ("tl", "br", "tr", "bl")
    blanket = np.array([[0, 0], [300, 0], [300, 300], [0, 300]], float)
    assert _visible_corners(upright, [blanket], (63.0, 88.0)) == ("tl", "br", "tr", "bl")


def _corner_probs(rank: str, suit: str, p: float) -> tuple[np.ndarray, np.ndarray]:
    """One corner's (14,), (5,) probabilities: p on the given rank and suit, an index seen."""
    from cardbot.cards import RANKS, SUITS

    r = np.full(14, (1 - p) / 13)
    r[RANKS.index(rank)] = p
    r[-1] = 0.0
    s = np.full(5, (1 - p) / 4)
    s[SUITS.index(suit)] = p
    s[-1] = 0.0
    return r / r.sum(), s / s.sum()


def test_one_sure_corner_outvotes_a_corner_showing_another_index():
    from cardbot.cards import UNKNOWN
    from cardbot.vision.detector import _pool

    a, b = _corner_probs("2", "h", 0.999), _corner_probs("K", "h", 0.5)  # a neighbour's index, unsure
    got = _pool(np.stack([a[0], b[0]]), np.stack([a[1], b[1]]), 0.6)
    assert got.card == "2h" and got.confidence >= 0.97
    # two sure corners that disagree: no guess
    c = _corner_probs("5", "s", 0.999)
    got = _pool(np.stack([a[0], c[0]]), np.stack([a[1], c[1]]), 0.6)
    assert got.card == UNKNOWN
