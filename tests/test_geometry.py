import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cardbot.geometry import (DegenerateGeometry, apply_homography, board_to_table, fit_homography,
                              fit_rigid_2d, table_to_board)


def _random_h(rng):
    h = np.eye(3) + rng.normal(0, [[0.2, 0.2, 30], [0.2, 0.2, 30], [1e-4, 1e-4, 0]])
    return h / h[2, 2]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000))
def test_homography_recovered_from_exact_points(seed):
    rng = np.random.default_rng(seed)
    h = _random_h(rng)
    src = rng.uniform(-300, 300, size=(6, 2))
    dst = apply_homography(h, src)
    est = fit_homography(src, dst)
    probe = rng.uniform(-300, 300, size=(20, 2))
    assert np.allclose(apply_homography(est, probe), apply_homography(h, probe), atol=1e-6 * 300)


def test_homography_refuses_collinear_and_too_few():
    line = np.array([[0, 0], [1, 1], [2, 2], [3, 3], [4, 4.0]])
    with pytest.raises(DegenerateGeometry, match="collinear"):
        fit_homography(line, line)
    with pytest.raises(DegenerateGeometry, match="at least 4"):
        fit_homography(line[:3], line[:3])
    three_on_a_line = np.array([[0, 0], [1, 0], [2, 0], [0, 1.0]])
    with pytest.raises(DegenerateGeometry):
        fit_homography(three_on_a_line, three_on_a_line)


@settings(max_examples=40, deadline=None)
@given(st.floats(-180, 180), st.floats(-500, 500), st.floats(-500, 500))
def test_rigid_recovered(angle_deg, tx, ty):
    rng = np.random.default_rng(0)
    t = np.radians(angle_deg)
    r = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    src = rng.uniform(-200, 200, size=(5, 2))
    dst = src @ r.T + [tx, ty]
    fit = fit_rigid_2d(src, dst)
    assert np.allclose(fit.apply(src), dst, atol=1e-6)
    assert np.allclose(fit.inverse().apply(dst), src, atol=1e-6)


def test_rigid_reflection_only_when_allowed():
    src = np.array([[0, 0], [100, 0], [0, 50.0]])
    dst = src * [1, -1]  # a mirror
    assert not fit_rigid_2d(src, dst).reflected
    fit = fit_rigid_2d(src, dst, allow_reflection=True)
    assert fit.reflected and np.allclose(fit.apply(src), dst)
    with pytest.raises(DegenerateGeometry, match="coincide"):
        fit_rigid_2d([[1, 1], [1, 1]], [[0, 0], [0, 0]])


def test_board_units_one_pitch_is_a_sixth():
    pitch = (73.0, 98.0)
    assert np.allclose(table_to_board([[73.0, -98.0]], pitch), [[1 / 6, -1 / 6]])
    assert np.allclose(board_to_table(table_to_board([[12.5, 7.0]], pitch), pitch), [[12.5, 7.0]])
