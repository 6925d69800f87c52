"""The motion planner: refusals in plain words, and property-based tests (hypothesis) that no
plan ever leaves the arm's limits, that the pick lands on the card centre and that every
refusal names its limit."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cardbot.arm import kinematics as kin
from cardbot.arm.safety import DEFAULT_LIMITS, SafetyLimits, check_path, check_target, in_polygon
from cardbot.calibration import Calibration, Sample, compute_calibration
from cardbot.geometry import Rigid2D, apply_homography
from cardbot.planner import (DEFAULT_SETTINGS, LABELS, Plan, PlanSettings, Refusal, TableCard, card_name, check_plan,
                             limits_for, placement_error, plan_pick_place, plan_to_rows, table_card)
from cardbot.sim.camera_model import random_camera

L = DEFAULT_LIMITS


def make_cal(theta_deg=-90.0, origin_arm=(230.0, 0.0), half=(150.0, 90.0), table_z=-50.0) -> Calibration:
    """A calibration built directly: table -> arm a rotation by theta plus the origin; a simple
    image whose centre is the table origin, 2 px per mm."""
    t = math.radians(theta_deg)
    rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    img = np.array([[0.5, 0.0, -320.0], [0.0, -0.5, 180.0], [0.0, 0.0, 1.0]])  # px -> table mm
    hx, hy = half
    return Calibration(name="test", created="2025-01-01T00:00:00+00:00", camera="sim", frame_size_px=(1280, 720),
                       image_to_table=img, table_to_arm=Rigid2D(rot, np.asarray(origin_arm, float)),
                       table_z_mm=table_z, card_size_mm=(63.0, 88.0), card_gap_mm=10.0, residuals_mm=(), rms_mm=0.0,
                       task_area_mm=((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)))


CAL = make_cal()


def arm_xy(cal, table_mm):
    return cal.table_to_arm_mm(np.array([table_mm], float))[0]


def test_the_plan_has_the_seven_steps_in_order_with_the_right_heights_and_suction():
    plan = plan_pick_place(TableCard("7h", (-60.0, 20.0), 10.0), (60.0, -30.0), CAL)
    assert tuple(w.label for w in plan.waypoints) == LABELS
    assert [w.suction for w in plan.waypoints] == ["off", "on", "on", "on", "on", "release", "off"]
    travel = max(CAL.table_z_mm + DEFAULT_SETTINGS.travel_height_mm, L.travel_z_mm)
    grip = CAL.table_z_mm + DEFAULT_SETTINGS.card_thickness_mm - DEFAULT_SETTINGS.press_mm
    zs = [w.z_mm for w in plan.waypoints]
    assert zs == pytest.approx([travel, grip, travel, travel, grip, grip, travel])
    assert plan.waypoint("pick").dwell_s > 0 and plan.waypoint("release").dwell_s > 0
    assert plan.waypoints[0].mode == "jump" and all(w.frame == "arm" for w in plan.waypoints)
    assert np.allclose(arm_xy(CAL, (60.0, -30.0)), (plan.waypoint("place").x_mm, plan.waypoint("place").y_mm))
    # no angle asked: the card keeps its angle, the wrist does not turn
    assert plan.rotation_deg == 0.0 and plan.place_angle_deg == 10.0
    assert plan.waypoint("pick").r_deg == plan.waypoint("place").r_deg


def test_travel_height_is_the_setting_but_never_below_the_arm_travel_limit():
    pick = TableCard("7h", (-60.0, 20.0), 0.0)
    plan = plan_pick_place(pick, (60.0, -30.0), CAL, settings=PlanSettings(travel_height_mm=5.0))
    assert plan.waypoint("above place").z_mm == L.travel_z_mm  # table_z + 5 = -45 would drag the card
    plan = plan_pick_place(pick, (60.0, -30.0), CAL, settings=PlanSettings(travel_height_mm=90.0))
    assert plan.waypoint("above place").z_mm == pytest.approx(CAL.table_z_mm + 90.0)


@pytest.mark.parametrize("now, asked, turn", [(10.0, 30.0, 20.0), (0.0, 100.0, -80.0), (80.0, -80.0, 20.0),
                                              (0.0, 90.0, 90.0), (-45.0, 45.0, 90.0), (5.0, 5.0 + 180.0, 0.0)])
def test_the_wrist_turns_the_card_the_short_way(now, asked, turn):
    plan = plan_pick_place(TableCard("Qs", (-40.0, 0.0), now), (40.0, 0.0), CAL, angle_deg=asked)
    assert plan.rotation_deg == pytest.approx(turn)
    assert plan.waypoint("place").r_deg - plan.waypoint("pick").r_deg == pytest.approx(turn)
    assert (plan.place_angle_deg - asked) % 180.0 == pytest.approx(0.0, abs=1e-9) or \
        (plan.place_angle_deg - asked) % 180.0 == pytest.approx(180.0)


def test_a_cut_card_is_never_picked():
    with pytest.raises(Refusal, match="7 of hearts runs off the edge of the camera's view") as info:
        plan_pick_place(TableCard("7h", (0.0, 0.0), 0.0, flags=("cut",)), (40.0, 0.0), CAL)
    assert info.value.limit == "cut"


def test_outside_the_task_area_is_refused_with_the_distance():
    with pytest.raises(Refusal, match=r"that spot is outside the task area: \(200, 0\) table mm is 50 mm beyond"):
        plan_pick_place(TableCard("7h", (0.0, 0.0), 0.0), (200.0, 0.0), CAL)
    with pytest.raises(Refusal, match="the 7 of hearts lies outside the task area"):
        plan_pick_place(TableCard("7h", (0.0, 95.0), 0.0), (0.0, 0.0), CAL)


def test_out_of_reach_is_refused_in_plain_words():
    cal = make_cal(theta_deg=0.0, origin_arm=(250.0, 0.0), half=(150.0, 150.0))  # table x = arm x
    with pytest.raises(Refusal) as info:
        plan_pick_place(TableCard("Kd", (-20.0, 0.0), 0.0), (92.0, 10.0), cal)
    assert str(info.value) == ("that spot is outside the arm's reach: (342, 10) mm is 342 mm from the base, "
                               "the limit is 320 mm")
    assert info.value.limit == "radius_mm[1]" and info.value.value == pytest.approx(math.hypot(342, 10))
    with pytest.raises(Refusal, match=r"the king of diamonds is too close to the arm's base: \(100, 0\) mm is "
                                      r"100 mm from the base, the closest it can work is 110 mm"):
        plan_pick_place(TableCard("Kd", (-150.0, 0.0), 0.0), (0.0, 0.0), cal,
                        limits=SafetyLimits(radius_mm=(110.0, 320.0)))


def test_a_wrist_turn_beyond_its_limit_is_refused_naming_the_wrist():
    # pick at base angle ~ +60, place at ~ -60, turn +90: the wrist would need |j4| > 90
    cal = make_cal(theta_deg=0.0, origin_arm=(150.0, 0.0), half=(150.0, 280.0))
    pick = TableCard("2c", (0.0, 240.0), -45.0)
    with pytest.raises(Refusal, match=r"the wrist \(turning the card\) would have to go to -?\d+ deg, "
                                      r"the limit is -90 to 90 deg") as info:
        plan_pick_place(pick, (0.0, -240.0), cal, angle_deg=45.0)
    assert info.value.limit == "joints.j4_deg"
    plan_pick_place(pick, (0.0, -240.0), cal, angle_deg=-45.0)  # the same move without the turn is fine


def test_on_top_of_another_card_is_refused_unless_stacking_is_asked():
    seven = TableCard("7h", (30.0, 0.0), 0.0)
    with pytest.raises(Refusal, match="that spot is on top of the 7 of hearts") as info:
        plan_pick_place(TableCard("Qs", (-100.0, 0.0), 0.0), (50.0, 20.0), CAL, others=[seven])
    assert info.value.limit == "stack"
    plan = plan_pick_place(TableCard("Qs", (-100.0, 0.0), 0.0), (50.0, 20.0), CAL, others=[seven], allow_stack=True)
    assert plan.stacked_on == ("7h",)
    flat = plan_pick_place(TableCard("Qs", (-100.0, 0.0), 0.0), (50.0, 20.0), CAL)
    one_card_higher = flat.waypoint("place").z_mm + DEFAULT_SETTINGS.card_thickness_mm
    assert plan.waypoint("place").z_mm == pytest.approx(one_card_higher)


def test_neighbours_a_pitch_apart_or_touching_within_the_margin_are_not_on_top():
    pitch_x = CAL.pitch_mm[0]
    seven = TableCard("7h", (0.0, 0.0), 0.0)
    plan_pick_place(TableCard("Qs", (-100.0, 40.0), 0.0), (pitch_x, 0.0), CAL, others=[seven])  # tidy row
    plan_pick_place(TableCard("Qs", (-100.0, 40.0), 0.0), (61.0, 0.0), CAL, others=[seven])  # 2 mm overlap
    with pytest.raises(Refusal, match="on top of"):
        plan_pick_place(TableCard("Qs", (-100.0, 40.0), 0.0), (55.0, 0.0), CAL, others=[seven])  # 8 mm
    # turned 90 deg the placed card is 88 mm wide: 61 mm away it now overlaps a lot
    with pytest.raises(Refusal, match="on top of"):
        plan_pick_place(TableCard("Qs", (-100.0, 40.0), 0.0), (61.0, 0.0), CAL, others=[seven], angle_deg=90.0)
    # the picked card itself is no obstacle: nudging it a little is fine
    me = TableCard("Qs", (-100.0, 40.0), 0.0)
    plan_pick_place(me, (-95.0, 40.0), CAL, others=[me, seven])


def test_start_pose_checks_the_first_move_too():
    pick = TableCard("7h", (-60.0, 20.0), 0.0)
    plan_pick_place(pick, (60.0, -30.0), CAL, start_pose=(200.0, 0.0, 50.0, 0.0))
    corner = TableCard("7h", (-140.0, -80.0), 0.0)  # arm (150, 140)
    plan_pick_place(corner, (60.0, -30.0), CAL)
    check_target(0.0, -300.0, 20.0)  # a legal start, far round to the right
    with pytest.raises(Refusal, match=r"the move to the 7 of hearts is outside the arm's reach: the joint j2 would "
                                      r"have to go to -?\d+ deg, the limit is 0 to 85 deg"):
        # the straight move across from there passes too close to the base for the rear arm
        plan_pick_place(corner, (60.0, -30.0), CAL, start_pose=(0.0, -300.0, 20.0, 0.0))


def test_the_plan_carries_the_task_area_into_the_limits():
    limits = limits_for(CAL)
    corners_arm = CAL.table_to_arm_mm(np.asarray(CAL.task_area_mm))
    assert np.allclose(np.asarray(limits.task_area_mm), corners_arm)
    assert limits_for(CAL, limits) is limits
    assert in_polygon(*arm_xy(CAL, (0.0, 0.0)), limits.task_area_mm)


def test_rows_give_each_waypoint_in_px_table_and_arm_with_a_real_calibration():
    camera = random_camera(2, max_tilt_deg=20.0)
    h_world_img = camera.homography_table_to_image()
    base = np.array([0.0, -260.0])
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    grid = np.array([[-120, -40], [0, -40], [120, -40], [-120, 80], [0, 80], [120, 80.0]])
    px = apply_homography(h_world_img, grid)
    samples = [Sample(tuple(p), (*((w - base) @ rot), -55.0)) for p, w in zip(px, grid)]
    cal = compute_calibration(samples, name="cam", camera="sim", frame_size_px=(1280, 720), table_z_mm=-55.0)
    pick_px = apply_homography(h_world_img, [[-60.0, 0.0]])[0]
    pick_mm = cal.px_to_table([pick_px])[0]
    plan = plan_pick_place(TableCard("As", tuple(pick_mm), 0.0), tuple(cal.px_to_table([[640, 360]])[0]), cal)
    rows = plan_to_rows(plan, cal)
    assert [r.label for r in rows] == list(LABELS)
    assert np.allclose(rows[1].px, pick_px, atol=1e-6)  # back to the pixel the card was seen at
    assert np.allclose(rows[4].px, (640, 360), atol=1e-6)
    assert rows[1].table_mm == pytest.approx(tuple(pick_mm))
    assert rows[1].arm_mm[2] == plan.waypoint("pick").z_mm
    assert "px (" in rows[0].text() and "table (" in rows[0].text() and "arm (" in rows[0].text()


def test_plan_json_round_trip_and_a_logged_plan_is_checked_again():
    plan = plan_pick_place(TableCard("7h", (-60.0, 20.0), 10.0), (60.0, -30.0), CAL, angle_deg=-20.0)
    assert Plan.from_json(plan.to_json()) == plan
    assert check_plan(Plan.from_json(plan.to_json()), limits_for(CAL)) == plan
    bad = plan.to_json()
    bad["waypoints"][4]["x_mm"] = 400.0  # a logged plan edited by hand: out of reach
    with pytest.raises(Refusal, match="outside the arm's reach"):
        check_plan(Plan.from_json(bad), limits_for(CAL))
    bad = plan.to_json()
    bad["waypoints"][1]["suction"] = "blow"
    with pytest.raises(Refusal, match="malformed"):
        check_plan(Plan.from_json(bad), limits_for(CAL))


def test_card_names():
    assert card_name("7h") == "7 of hearts" and card_name("Qs") == "queen of spades"
    assert card_name("10d") == "10 of diamonds" and card_name("unknown") == "unreadable card"


def test_non_numbers_are_refused():
    with pytest.raises(Refusal, match="not a number"):
        plan_pick_place(TableCard("7h", (0.0, 0.0), 0.0), (float("nan"), 0.0), CAL)


# ---- properties ----

def _inside(w, limits) -> bool:
    """The limits restated independently of the safety module (the IK comes from kinematics)."""
    radius = math.hypot(w.x_mm, w.y_mm)
    if not (limits.radius_mm[0] <= radius <= limits.radius_mm[1] and limits.z_mm[0] <= w.z_mm <= limits.z_mm[1]):
        return False
    if abs(math.degrees(math.atan2(w.y_mm, w.x_mm))) > limits.base_deg:
        return False
    try:
        return kin.joint_violation(kin.inverse(*w.xyzr()), limits.joints) is None
    except kin.NoSolution:
        return False


angle = st.floats(min_value=-89.9, max_value=90.0, allow_nan=False)


@st.composite
def scenes(draw):
    """A random calibration (arm pose of the table, area size, table height), a card and a spot,
    mostly inside the area (a few just outside)."""
    hx, hy = draw(st.floats(60.0, 220.0)), draw(st.floats(60.0, 220.0))
    cal = make_cal(theta_deg=draw(st.floats(-180.0, 180.0)),
                   origin_arm=(draw(st.floats(150.0, 280.0)), draw(st.floats(-120.0, 120.0))),
                   half=(hx, hy), table_z=draw(st.floats(-80.0, 0.0)))
    frac = st.floats(-1.1, 1.1)
    pick = TableCard("7h", (draw(frac) * hx, draw(frac) * hy), draw(angle))
    place = (draw(frac) * hx, draw(frac) * hy)
    asked = draw(st.none() | st.floats(-360.0, 360.0))
    return cal, pick, place, asked


@settings(max_examples=300, deadline=None)
@given(scenes())
def test_no_plan_leaves_the_limits_and_the_pick_is_the_card_centre(scene):
    cal, pick, place, asked = scene
    limits = limits_for(cal)
    try:
        plan = plan_pick_place(pick, place, cal, angle_deg=asked)
    except Refusal as e:
        assert e.limit and re.search(r"\d", e.reason)  # names what refused, with a number
        return
    for w in plan.waypoints:
        assert _inside(w, limits), w
        check_target(*w.xyzr(), limits=limits)
        if w.z_mm < limits.travel_z_mm:
            assert in_polygon(w.x_mm, w.y_mm, limits.task_area_mm)
    for a, b in zip(plan.waypoints, plan.waypoints[1:]):
        check_path(a.xyzr(), b.xyzr(), b.mode, limits)
        if math.dist((a.x_mm, a.y_mm), (b.x_mm, b.y_mm)) > limits.low_move_max_mm:
            assert min(a.z_mm, b.z_mm) >= limits.travel_z_mm  # across the table only at travel height
    for label, target in (("pick", pick.center_mm), ("place", place)):
        w = plan.waypoint(label)
        back = cal.arm_to_table_mm(np.array([[w.x_mm, w.y_mm]]))[0]
        assert np.allclose(back, target, atol=1e-6, rtol=0)
    turn = plan.waypoint("place").r_deg - plan.waypoint("pick").r_deg
    assert -90.0 <= turn <= 90.0
    if asked is not None:
        assert math.cos(math.radians(2 * (pick.angle_deg + turn - asked))) == pytest.approx(1.0)


@settings(max_examples=200, deadline=None)
@given(scenes())
def test_a_spot_out_of_reach_is_always_refused_naming_the_limit(scene):
    cal, pick, place, asked = scene
    limits = limits_for(cal)
    place_arm = arm_xy(cal, place)
    radius = math.hypot(*place_arm)
    if not in_polygon(*place, cal.task_area_mm) or not in_polygon(*pick.center_mm, cal.task_area_mm):
        return
    try:
        plan_pick_place(pick, place, cal, angle_deg=asked)
    except Refusal as e:
        if e.limit == "radius_mm[1]":
            assert f"the limit is {limits.radius_mm[1]:.0f} mm" in e.reason
            assert "outside the arm's reach" in e.reason
        if e.limit == "radius_mm[0]":
            assert f"the closest it can work is {limits.radius_mm[0]:.0f} mm" in e.reason
        if e.limit == "base_deg":
            assert f"the limit is {limits.base_deg:.0f} deg" in e.reason
        return
    assert radius <= limits.radius_mm[1] + 1e-9 and radius >= limits.radius_mm[0] - 1e-9


def test_a_detection_becomes_a_table_card_through_the_calibration():
    from cardbot.vision.detector import Detection

    centre, turn = np.array([30.0, -20.0]), 25.0
    t = math.radians(turn)
    axes = np.array([[math.cos(t), math.sin(t)], [-math.sin(t), math.cos(t)]])
    corners_mm = centre + np.array([[-31.5, 44.0], [31.5, 44.0], [31.5, -44.0], [-31.5, -44.0]]) @ axes
    corners_px = CAL.table_to_px(corners_mm)
    det = Detection("Qs", corners_px, tuple(CAL.table_to_px([centre])[0]), 0.0, 0.9, flags=("occluded",))
    card = table_card(det, CAL)
    assert card.card == "Qs" and card.flags == ("occluded",)
    assert card.center_mm == pytest.approx(tuple(centre)) and card.angle_deg == pytest.approx(turn)
    plan = plan_pick_place(card, (-50.0, 10.0), CAL, angle_deg=-10.0)
    moved = TableCard("Qs", (-48.0, 10.0), -10.0 + 181.0)
    assert placement_error(plan, moved) == pytest.approx((2.0, 1.0))
