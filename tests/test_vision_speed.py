"""The detector's faster paths give exactly what the plain computations they replace give:
numpy's percentile and histogram, OpenCV's contour areas, the float32 local threshold of the face mask, the
hole filling, the watershed split with Grana's labelling, the small geometry helpers, the cached
homography inverse, and the identifier's reuse of first-corner probabilities. (Speed itself is
measured in benchmarks/bench_detect_speed.py, never asserted here.)"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from cardbot.vision import npfast
from cardbot.vision.quad_fit import contour_areas, order_clockwise, side_lengths
from cardbot.vision.region_candidates import split_region
from cardbot.vision.segment import _above_local, fill_holes
from cardbot.vision.size_prior import inverse, rect_corners


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.uint8])
def test_percentile_is_numpys_bit_for_bit(dtype):
    rng = np.random.default_rng(7)
    for k in range(300):
        n = int(rng.integers(1, 3000))
        a = (rng.random(n) * rng.choice([1.0, 90.0, 255.0])).astype(dtype)
        if k % 3 == 0:
            a[: n // 2] = a[0]  # many equal values, as a masked gradient image has
        if k % 5 == 0:
            a = a.reshape(1, -1)[:, ::2]  # a strided 2-D view
        for q in (0, 50, 85, 90, 99, 100):
            want, got = np.percentile(a, q), npfast.percentile(a, q)
            assert got == want and type(got) is type(want), (n, q)


def test_histogram_is_numpys_bit_for_bit():
    rng = np.random.default_rng(11)
    for k in range(300):
        n = int(rng.integers(1, 3000))
        gx, gy = (rng.normal(size=n) * 50).astype(np.float32), (rng.normal(size=n) * 50).astype(np.float32)
        ang = np.degrees(np.arctan2(gy, gx)) % 90.0  # what court_candidates bins
        if k % 4 == 0:
            ang = np.round(ang / 2) * 2  # values on the bin edges, 90 included
        if k % 7 == 0:
            ang = ang.astype(np.float64) * 1.1 - 5  # some outside the range
        w = np.hypot(gx, gy)
        want = np.histogram(ang, bins=45, range=(0, 90), weights=w)[0]
        got = npfast.histogram(ang, 45, 0, 90, w)
        assert got.dtype == want.dtype and np.array_equal(got, want)


def test_percentile_refuses_what_it_does_not_reproduce():
    with pytest.raises(TypeError, match="real arrays"):
        npfast.percentile(np.array([1 + 2j, 3j]), 50)


def _speckled_mask(seed: int) -> np.ndarray:
    """(240, 320) uint8 0/255: blobs with holes, specks and thin lines, like a textured table's face mask."""
    rng = np.random.default_rng(seed)
    mask = (rng.random((240, 320)) > 0.55).astype(np.uint8) * 255
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    for _ in range(6):
        x, y = (int(v) for v in rng.integers(0, 280, 2))
        cv2.rectangle(mask, (x, y % 200), (x + int(rng.integers(10, 60)), y % 200 + int(rng.integers(10, 50))), 255, -1)
        cv2.circle(mask, (x + 5, y % 200 + 5), int(rng.integers(1, 6)), 0, -1)  # a hole in it
    cv2.line(mask, (0, 120), (319, 130), 255, 1)
    return mask


@pytest.mark.parametrize("seed", range(4))
def test_contour_areas_are_opencvs(seed):
    contours, _ = cv2.findContours(_speckled_mask(seed), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    assert len(contours) > 50
    want = np.array([cv2.contourArea(c) for c in contours])
    assert np.array_equal(contour_areas(contours), want)
    assert contour_areas([]).shape == (0,)


def _contour_rule(mask: np.ndarray, top: float | None) -> np.ndarray:
    """The holes' contours (those with a parent in OpenCV's two-level hierarchy), of area in
    (0, top], drawn filled together."""
    contours, hier = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    want = mask.copy()
    limit = np.inf if top is None else top
    keep = [c for c, hh in zip(contours, hier[0]) if hh[3] >= 0 and limit >= cv2.contourArea(c) > 0]
    cv2.drawContours(want, keep, -1, 255, thickness=cv2.FILLED)
    return want


def _card_in_a_hole(pip: bool, speck: bool) -> np.ndarray:
    """(200, 300) uint8 0/255: a pale table with a dark hole, a card lying in it (with a dark
    pip, and a bright speck in the pip), and a card with pips outside."""
    mask = np.full((200, 300), 255, np.uint8)
    cv2.rectangle(mask, (20, 20), (170, 180), 0, -1)  # the dark hole in the table
    cv2.rectangle(mask, (50, 50), (110, 140), 255, -1)  # a card lying in it
    if pip:
        cv2.circle(mask, (80, 95), 12, 0, -1)
        if speck:
            cv2.circle(mask, (80, 95), 3, 255, -1)
    cv2.rectangle(mask, (200, 40), (280, 150), 0, 2)  # a card outside: its shadow ring ...
    cv2.circle(mask, (240, 95), 9, 0, -1)  # ... and a pip
    return mask


@pytest.mark.parametrize("seed", range(4))
def test_hole_filling_matches_the_per_contour_rule(seed):
    mask = _speckled_mask(seed)
    for top in (None, 40.0, 5000.0):
        assert np.array_equal(fill_holes(mask, top), _contour_rule(mask, top)), top
    assert not np.array_equal(fill_holes(mask, None), mask)  # there were holes to fill


@pytest.mark.parametrize("pip,speck", [(False, False), (True, False), (True, True)])
@pytest.mark.parametrize("top", [None, 100.0, 3000.0, 20000.0])
def test_hole_filling_keeps_the_contour_rule_where_holes_nest(pip, speck, top):
    # a card lying in a hole (the flood alone would fill its pip; the contours leave it dark),
    # holes larger than the limit, and a bright speck inside a pip inside the card
    mask = _card_in_a_hole(pip, speck)
    got = fill_holes(mask, top)
    assert np.array_equal(got, _contour_rule(mask, top))
    if pip and top is None:
        assert got[95, 80 + 8] == 0  # the pip of the card in the filled hole stays dark


def test_a_hole_is_measured_with_the_cards_lying_in_it():
    # the table's hole, dilated, has fewer dark pixels than the limit, but its outline encloses
    # more (the card lying in it): it is not filled
    mask = _card_in_a_hole(pip=True, speck=True)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(255 - mask, connectivity=4)  # the dark regions
    x, y, w, h = stats[:, 0], stats[:, 1], stats[:, 2], stats[:, 3]
    enclosed = ~((x == 0) | (y == 0) | (x + w == mask.shape[1]) | (y + h == mask.shape[0]))
    dark = np.isin(labels, np.flatnonzero(enclosed[1:]) + 1).astype(np.uint8) * 255
    dilated = cv2.countNonZero(cv2.dilate(dark, np.ones((3, 3), np.uint8)))
    outline = cv2.contourArea(np.array([[20, 20], [170, 20], [170, 180], [20, 180]], np.float32))
    top = (dilated + outline) / 2
    assert dilated < top < outline
    got = fill_holes(mask, top)
    assert np.array_equal(got, _contour_rule(mask, top))
    assert got[30, 30] == 0  # the table's hole is not filled


@pytest.mark.parametrize("thr", [0.0, 37.5, 101.3, 180.0, 254.6, 255.0])
def test_local_threshold_table_is_the_float32_rule(thr):
    rng = np.random.default_rng(int(thr))
    score = rng.integers(0, 256, (90, 160)).astype(np.uint8)
    local = rng.integers(0, 256, (90, 160)).astype(np.uint8)
    local[:5] = 255  # the brightest local white, where the threshold is thr itself
    thr_map = np.minimum(thr, np.maximum(0.75 * local.astype(np.float32), 0.35 * thr))
    want = ((score > thr_map) * 255).astype(np.uint8)
    assert np.array_equal(_above_local(score, local, thr), want)


def _split_reference(cnt: np.ndarray, small_bgr: np.ndarray) -> list:
    """region_candidates.split_region as first written: default labelling of the whole region."""
    x, y, bw, bh = cv2.boundingRect(cnt)
    x0, y0 = max(x - 3, 0), max(y - 3, 0)
    x1, y1 = min(x + bw + 3, small_bgr.shape[1]), min(y + bh + 3, small_bgr.shape[0])
    region = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.drawContours(region, [cnt - [x0, y0]], -1, 255, thickness=cv2.FILLED)
    dist = cv2.distanceTransform(region, cv2.DIST_L2, 3)
    peak, min_core = float(dist.max()), 0.02 * cv2.contourArea(cnt)
    for level in (0.35, 0.5, 0.65, 0.8):
        n, labels, stats, _ = cv2.connectedComponentsWithStats((dist > level * peak).astype(np.uint8))
        big = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_core]
        if len(big) < 2:
            continue
        markers = np.zeros(region.shape, np.int32)
        for k, i in enumerate(big, start=1):
            markers[labels == i] = k
        markers[region == 0] = len(big) + 1
        cv2.watershed(np.ascontiguousarray(small_bgr[y0:y1, x0:x1]), markers)
        out = []
        for k in range(1, len(big) + 1):
            cs, _ = cv2.findContours(((markers == k) * 255).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            if cs:
                out.append(max(cs, key=cv2.contourArea) + [x0, y0])
        return out
    return []


@pytest.mark.parametrize("seed", [0, 1, 3, 4, 5])  # (layouts whose region does split)
def test_split_region_is_unchanged(seed):
    rng = np.random.default_rng(seed)
    img = np.full((240, 320, 3), 60, np.uint8)
    mask = np.zeros((240, 320), np.uint8)
    for k in range(int(rng.integers(2, 5))):  # cards touching in a row, slightly turned
        centre = (70.0 + 52 * k + rng.uniform(-3, 3), 120.0 + rng.uniform(-10, 10))
        box = cv2.boxPoints((centre, (50, 72), float(rng.uniform(-8, 8)))).astype(np.int32)
        cv2.fillConvexPoly(img, box, (235, 235, 235))
        cv2.polylines(img, [box], True, (150, 150, 150), 1)
        cv2.fillConvexPoly(mask, box, 255)
    cnt = max(cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)[0], key=cv2.contourArea)
    want, got = _split_reference(cnt, img), split_region(cnt, img)
    assert len(want) >= 2
    assert len(got) == len(want)
    assert all(np.array_equal(a, b) for a, b in zip(got, want))


def test_small_geometry_helpers_equal_the_numpy_forms():
    rng = np.random.default_rng(3)
    for _ in range(500):
        q = rng.normal(size=(4, 2)) * rng.choice([1.0, 300.0])
        assert side_lengths(q) == list(np.linalg.norm(q - q[[1, 2, 3, 0]], axis=1))
        c = q.mean(axis=0)
        assert np.array_equal(order_clockwise(q), q[np.argsort(np.arctan2(q[:, 1] - c[1], q[:, 0] - c[0]))])
        t = rng.uniform(0, 6.3)
        au, av = np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])
        hu, hv = rng.uniform(5, 50), rng.uniform(5, 50)
        want = np.array([c - hu * au - hv * av, c + hu * au - hv * av, c + hu * au + hv * av, c - hu * au + hv * av])
        assert np.array_equal(rect_corners(c, au, av, hu, hv), want)
    q32 = (rng.normal(size=(4, 2)) * 100).astype(np.float32)
    assert [float(v) for v in side_lengths(q32)] == [float(v) for v in np.linalg.norm(q32 - q32[[1, 2, 3, 0]], axis=1)]


def test_margin_median_is_numpys():
    from cardbot.vision.snap import _median_u8

    rng = np.random.default_rng(5)
    for n in (1, 2, 35, 36, 37):
        for _ in range(200):
            x = rng.integers(0, 256, n).astype(np.uint8)
            assert _median_u8(x) == np.median(x)


def test_inverse_follows_the_homography_asked_for():
    a = np.array([[2.0, 0.1, 5.0], [0.0, -2.0, 300.0], [0.0, 1e-4, 1.0]])
    b = a.copy()
    b[0, 2] = 7.0
    for h in (a, b, a):
        got = inverse(h)
        assert np.array_equal(got, np.linalg.inv(h))
        assert not got.flags.writeable  # shared between callers: nobody may change it


def test_second_corner_reuses_first_corner_probabilities():
    """Reading a card's two corners from kept first-corner probabilities gives what one
    forward pass over both crops gives (up to float noise of batch composition)."""
    from cardbot.vision.detector import _pool, _read
    from cardbot.vision.identify import DEFAULT_WEIGHTS, Identifier

    if not DEFAULT_WEIGHTS.exists():
        pytest.skip("shipped identifier weights missing")
    ident = Identifier(DEFAULT_WEIGHTS, backend="numpy")
    rng = np.random.default_rng(0)
    tl = [rng.integers(0, 256, (1, 56, 28, 3), dtype=np.uint8) for _ in range(3)]
    br = [rng.integers(0, 256, (1, 56, 28, 3), dtype=np.uint8) for _ in range(3)]
    first, probs = _read(ident, tl, 0.6, keep_probs=True)
    assert [r.card for r in first] == [r.card for r in _read(ident, tl, 0.6)]
    _, extra = _read(ident, br, 0.6, keep_probs=True)
    both = _read(ident, [np.concatenate([a, b]) for a, b in zip(tl, br)], 0.6)
    for (r1, s1), (r2, s2), want in zip(probs, extra, both):
        got = _pool(np.concatenate([r1, r2]), np.concatenate([s1, s2]), 0.6)
        assert got.card == want.card
        assert got.confidence == pytest.approx(want.confidence, abs=1e-5)
