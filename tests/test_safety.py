"""Safety checks and kinematics: unit cases and property-based tests (hypothesis)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cardbot.arm import kinematics as kin
from cardbot.arm.base import Unreachable
from cardbot.arm.safety import (DEFAULT_LIMITS, SafetyLimits, check_path, check_speed, check_target, in_polygon,
                                motion_time_s)

L = DEFAULT_LIMITS
coord = st.floats(min_value=-500, max_value=500, allow_nan=False, allow_infinity=False)
rot = st.floats(min_value=-200, max_value=200, allow_nan=False, allow_infinity=False)


def _within_all_limits(x, y, z, r, limits=L) -> bool:
    radius = math.hypot(x, y)
    if not (limits.radius_mm[0] <= radius <= limits.radius_mm[1] and limits.z_mm[0] <= z <= limits.z_mm[1]):
        return False
    if abs(math.degrees(math.atan2(y, x))) > limits.base_deg:
        return False
    try:
        joints = kin.inverse(x, y, z, r)
    except kin.NoSolution:
        return False
    return kin.joint_violation(joints, limits.joints) is None


@settings(max_examples=400, deadline=None)
@given(coord, coord, coord, rot)
def test_no_target_outside_the_limits_passes(x, y, z, r):
    """Independent re-statement of the limits: check_target passes exactly the points inside."""
    if _within_all_limits(x, y, z, r):
        checked = check_target(x, y, z, r)
        assert (checked.x_mm, checked.y_mm, checked.z_mm) == (x, y, z)
        fx, fy, fz, fr = kin.forward(*checked.joints.as_tuple())
        assert math.dist((fx, fy, fz), (x, y, z)) < 1e-6 and abs(fr - r) < 1e-6
    else:
        with pytest.raises(Unreachable) as info:
            check_target(x, y, z, r)
        assert info.value.coordinate and info.value.limit


@settings(max_examples=200, deadline=None)
@given(st.floats(85, 320), st.floats(-90, 90), st.floats(-90, 150))
def test_inverse_then_forward_is_identity(radius, base_deg, z):
    x, y = radius * math.cos(math.radians(base_deg)), radius * math.sin(math.radians(base_deg))
    try:
        joints = kin.inverse(x, y, z, 10.0)
    except kin.NoSolution:
        return
    assert math.dist(kin.forward(*joints.as_tuple())[:3], (x, y, z)) < 1e-6


square = ((150.0, -100.0), (300.0, -100.0), (300.0, 100.0), (150.0, 100.0))
AREA = SafetyLimits(task_area_mm=square)


@settings(max_examples=300, deadline=None)
@given(coord, coord, st.floats(-90, 19.9))
def test_below_travel_height_only_inside_the_task_area(x, y, z):
    inside_area = 150 <= x <= 300 and -100 <= y <= 100
    if not inside_area:
        with pytest.raises(Unreachable):
            check_target(x, y, z, 0.0, AREA)
    elif _within_all_limits(x, y, z, 0.0):
        check_target(x, y, z, 0.0, AREA)


@settings(max_examples=150, deadline=None)
@given(st.tuples(coord, coord, st.floats(-90, 150)), st.tuples(coord, coord, st.floats(-90, 150)),
       st.sampled_from(["movl", "movj", "jump"]))
def test_every_point_of_a_passing_path_is_inside(a, b, mode):
    start, end = (*a, 0.0), (*b, 0.0)
    try:
        check_path(start, end, mode, L)
    except Unreachable:
        return
    assert _within_all_limits(*end)
    if mode == "movl" and _within_all_limits(*start):  # the straight line itself stays inside
        for i in range(21):
            t = i / 20
            point = tuple(p + (q - p) * t for p, q in zip(start, end))
            assert _within_all_limits(*point[:3], 0.0) or min(
                math.dist(point[:3], s[:3]) for s in (start, end)) < L.path_step_mm


def test_refusals_name_the_coordinate_and_the_limit():
    cases = [((400, 0, 0), "radius", "radius_mm[1]", "farther than 320"),
             ((50, 0, 0), "radius", "radius_mm[0]", "closer than 85"),
             ((200, 0, -120), "z", "z_mm[0]", "below"),
             ((200, 0, 200), "z", "z_mm[1]", "above"),
             ((-150, 100, 0), "base angle", "base_deg", "beyond +-90"),
             ((90, 0, -60), "j3", "joints.j3_deg", "j3 ="),
             ((200, 0, 0, 120), "j4", "joints.j4_deg", "j4 =")]
    for args, coordinate, limit, words in cases:
        with pytest.raises(Unreachable) as info:
            check_target(*args)
        assert info.value.coordinate == coordinate and info.value.limit == limit, args
        assert words in str(info.value) and limit in str(info.value)


def test_nan_and_inf_are_refused():
    for bad in (math.nan, math.inf):
        with pytest.raises(Unreachable, match="finite"):
            check_target(200, 0, bad)


def test_low_travel_across_the_table_is_refused_but_jump_is_allowed():
    start, end = (200.0, -80.0, -40.0, 0.0), (200.0, 80.0, -40.0, 0.0)
    with pytest.raises(Unreachable, match="safe travel height") as info:
        check_path(start, end, "movl", L)
    assert info.value.limit == "travel_z_mm"
    check_path(start, end, "jump", L)  # up to the travel height, across, down
    check_path((200.0, 0.0, -40.0, 0.0), (205.0, 0.0, -40.0, 0.0), "movl", L)  # a small nudge is fine
    with pytest.raises(Unreachable, match="jump height"):
        check_path(start, end, "jump", L, jump_top_z_mm=0.0)


def test_straight_line_through_the_base_is_refused():
    with pytest.raises(Unreachable) as info:
        check_path((150.0, 100.0, 60.0, 0.0), (150.0, -100.0, 60.0, 0.0), "movl", L)
    assert "radius" in info.value.coordinate or info.value.coordinate.startswith("j")
    check_path((250.0, 100.0, 60.0, 0.0), (250.0, -100.0, 60.0, 0.0), "movl", L)


def test_a_start_outside_the_limits_may_move_back_in():
    check_path((250.0, 0.0, 160.0, 0.0), (250.0, 0.0, 80.0, 0.0), "movl", L)  # start above z max
    with pytest.raises(Unreachable):  # but once inside, the path may not leave again
        check_path((250.0, 0.0, 80.0, 0.0), (250.0, 0.0, 160.0, 0.0), "movl", L)


def test_speed_limits():
    assert check_speed(100, 200) == (100.0, 200.0)
    for speed, accel, limit in ((301, 100, "max_speed_mm_s"), (0, 100, "max_speed_mm_s"),
                                (100, 500, "max_accel_mm_s2"), (math.nan, 100, "max_speed_mm_s")):
        with pytest.raises(Unreachable) as info:
            check_speed(speed, accel)
        assert info.value.limit == limit


def test_polygon_and_motion_time():
    assert in_polygon(200, 0, square) and not in_polygon(100, 0, square)
    assert in_polygon(200, 0, tuple(reversed(square)))
    assert motion_time_s(0, 100, 200) == 0
    assert motion_time_s(200, 100, 200) == pytest.approx(2.5)  # cruise 2 s + ramps 0.5 s
    assert motion_time_s(10, 100, 200) == pytest.approx(2 * math.sqrt(10 / 200))
