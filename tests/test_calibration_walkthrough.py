import numpy as np
import pytest

from cardbot.calibration import CalibrationError
from cardbot.calibration_card import find_card_centres
from cardbot.calibration_walkthrough import Walkthrough, WalkthroughOptions, default_points_arm, parse_jog
from cardbot.geometry import fit_homography
from cardbot.sim.scene import CardPlacement
from cardbot.sim.tabletop import render
from cardbot.sim.world import SimWorld


class Scripted:
    """A prompter whose answers come from a rule (question -> answer or None for the default)."""

    def __init__(self, rule=lambda q: None):
        self.rule, self.asked, self.said = rule, [], []

    def say(self, text):
        self.said.append(text)

    def ask(self, question, default=""):
        self.asked.append(question)
        answer = self.rule(question)
        return default if answer is None else answer

    def show(self, frame, marks):
        pass


def test_default_points_spread_and_never_collinear():
    for n in range(4, 13):
        pts = np.array(default_points_arm(n, (175, -100, 275, 100)))
        assert len(pts) == n and len({tuple(p) for p in pts}) == n
        fit_homography(pts, pts)  # raises when degenerate
    with pytest.raises(CalibrationError, match="at least 4"):
        default_points_arm(3, (175, -100, 275, 100))


def test_parse_jog():
    assert parse_jog("") is None and parse_jog("r") is None
    assert parse_jog("x+5 y-2.5") == (5.0, -2.5, 0.0)
    assert parse_jog("\x1b[A\x1b[A\x1b[D") == (2.0, 1.0, 0.0)
    assert parse_jog("z-1") == (0.0, 0.0, -1.0)
    with pytest.raises(CalibrationError, match="cannot read"):
        parse_jog("x+5 y2")
    with pytest.raises(CalibrationError, match="smaller steps"):
        parse_jog("x+100")


def _card_frames(world, centres_mm):
    empty = world.scene
    bg = render(empty, world.camera, seed=1).image_bgr
    return bg, [render(empty.with_cards([CardPlacement("Qs", c, 7.0)]), world.camera, seed=2 + i)
                for i, c in enumerate(centres_mm)]


def test_card_centre_finder_is_subpixel_and_counts_cards():
    world = SimWorld(5)
    bg, renders = _card_frames(world, [(-80.0, 30.0), (60.0, -40.0)])
    for r in renders:
        found = find_card_centres(r.image_bgr, bg, world.camera.undistort_px, world.camera.distort_px)
        assert len(found.cards) == 1
        assert np.hypot(*np.subtract(found.cards[0].center_px, r.cards[0].center_px)) < 0.3
    assert find_card_centres(bg, bg).cards == ()
    two = render(world.scene.with_cards([CardPlacement("Qs", (-80, 30)), CardPlacement("2h", (90, -30))]),
                 world.camera, seed=9)
    assert len(find_card_centres(two.image_bgr, bg).cards) == 2


def test_card_centre_finder_on_a_table_as_white_as_the_card():
    """Seed 7's cream table under a 29 deg camera: the card's margin barely differs from the table,
    so the "brighter" region is broken pieces (once a piece of the print passed for a card)."""
    from cardbot.sim.camera_model import random_camera

    world = SimWorld(7, camera=random_camera(7, max_tilt_deg=30.0))
    bg, renders = _card_frames(world, [(0.0, -50.0), (-100.0, -50.0), (100.0, 50.0)])
    for r in renders:
        found = find_card_centres(r.image_bgr, bg)
        assert len(found.cards) == 1, found.describe()
        assert np.hypot(*np.subtract(found.cards[0].center_px, r.cards[0].center_px)) < 0.5


def test_unattended_walkthrough_in_simulation():
    world = SimWorld(2)
    ui = Scripted()
    wt = Walkthrough(world.source, world.arm, ui, WalkthroughOptions(name="w"), helper=world)
    try:
        result = wt.calibrate()
    finally:
        world.arm.disconnect()
    cal = result.calibration
    assert len(result.records) == 6 and cal.excluded == () and result.redone == []
    assert cal.rms_mm < 1.0
    assert abs(cal.table_z_mm - (world.table_z_mm + 0.3)) < 0.5
    assert world.true_error_mm(cal.px_to_arm_mm)[0] < 1.5  # no lens correction here
    assert not world.simulator.pump_on


def test_bad_point_is_flagged_and_redone():
    """At point 3 the user jogs the cup 12 mm off the card before confirming: that point is
    flagged, redone (the default answer) and the result is good again."""
    world = SimWorld(4)
    state = {"jogged": False}

    def rule(q):
        if q.startswith("point 3/6") and not state["jogged"]:
            state["jogged"] = True
            return "y+12"
        return None

    ui = Scripted(rule)
    wt = Walkthrough(world.source, world.arm, ui, WalkthroughOptions(name="w", table_z_mm=-44.7), helper=world)
    try:
        result = wt.calibrate()
    finally:
        world.arm.disconnect()
    flagged = [q for q in ui.asked if "mm off" in q]
    assert len(flagged) == 1 and "3" in flagged[0].split("mm off")[0]
    assert 2 in result.redone and any(q.startswith("point 3 (redo)") for q in ui.asked)
    assert result.calibration.excluded == () and result.calibration.rms_mm < 1.0


def test_missing_card_asks_to_redo():
    world = SimWorld(6)

    class ForgetfulOnce:
        def __init__(self):
            self.calls = 0

        def place_card_under_cup(self, code="Qs"):
            self.calls += 1
            if self.calls != 2:  # the second time, the person forgets the card
                return world.place_card_under_cup(code)
            world.clear_table()

        def cup_touches_table(self, tolerance_mm=0.5):
            return world.cup_touches_table(tolerance_mm)

    ui = Scripted()
    wt = Walkthrough(world.source, world.arm, ui, WalkthroughOptions(name="w", points=4), helper=ForgetfulOnce())
    try:
        result = wt.calibrate()
    finally:
        world.arm.disconnect()
    assert any("no card found" in q for q in ui.asked)
    assert len(result.records) == 4 and result.calibration.rms_mm < 1.0


def test_two_cards_are_refused_after_three_tries():
    world = SimWorld(2)

    class Messy:  # puts the card under the cup, and a second card lies on the table too
        def place_card_under_cup(self, code="Qs"):
            world.place_card_under_cup(code)
            if "5c" not in world.scene.codes:
                world.source.scene = world.scene.with_cards(world.scene.cards + (CardPlacement("5c", (90.0, 40.0)),))

        def cup_touches_table(self, tolerance_mm=0.5):
            return world.cup_touches_table(tolerance_mm)

    ui = Scripted()
    wt = Walkthrough(world.source, world.arm, ui, WalkthroughOptions(name="w", points=4, table_z_mm=-44.7),
                     helper=Messy())
    try:
        with pytest.raises(CalibrationError, match=r"2 card\(s\) found: leave exactly one card .*3 tries"):
            wt.calibrate()
    finally:
        world.arm.disconnect()
    assert sum("leave exactly one card" in q for q in ui.asked) == 2


def test_skipping_below_four_points_refused():
    world = SimWorld(8)
    ui = Scripted(lambda q: "s" if q.startswith(("point 2/4", "point 3/4")) else None)
    wt = Walkthrough(world.source, world.arm, ui, WalkthroughOptions(name="w", points=4, table_z_mm=-44.7),
                     helper=world)
    try:
        with pytest.raises(CalibrationError, match="only 2 point"):
            wt.calibrate()
    finally:
        world.arm.disconnect()
