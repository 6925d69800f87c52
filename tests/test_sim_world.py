import math

import numpy as np
import pytest

from cardbot.arm.safety import check_target
from cardbot.sim.camera_model import random_camera
from cardbot.sim.world import SimWorld, reachable_or_raise


def test_table_to_arm_is_a_proper_rigid_transform():
    w = SimWorld(0, base_offset_mm=225.0)
    a = w.true_table_to_arm([(0, 0), (0, 10), (10, 0)])
    assert np.allclose(a[0], (225.0, 0.0))  # the table centre is straight ahead of the base
    assert np.allclose(a[1] - a[0], (10.0, 0.0))  # table +y (image up) is away from the base
    assert np.allclose(a[2] - a[0], (0.0, -10.0))  # table +x (image right) is the arm's right
    pts = np.random.default_rng(0).uniform(-100, 100, (20, 2))
    assert np.allclose(w.true_arm_to_table(w.true_table_to_arm(pts)), pts)
    turned = SimWorld(0, base_yaw_deg=10.0)
    r = turned._rotation()
    assert np.isclose(np.linalg.det(r), 1.0) and np.allclose(r @ r.T, np.eye(2))


def test_task_area_is_reachable_and_seen_by_the_camera():
    w = reachable_or_raise(SimWorld(0))
    corners = w.task_area_corners_mm()
    px = w.camera.table_to_image(corners)
    assert np.all((px > 0) & (px < (1279, 719)))
    for x, y in w.true_table_to_arm(corners):
        check_target(float(x), float(y), w.table_z_mm)
    far = SimWorld(0, base_offset_mm=400.0)
    with pytest.raises(Exception, match="not reachable"):
        reachable_or_raise(far)


def test_simulated_user_places_the_card_under_the_cup_and_the_arm_carries_it():
    w = SimWorld(3, camera=random_camera(3, max_tilt_deg=20), placement_noise_mm=0.5)
    with w.arm as arm:
        a = w.true_table_to_arm([(40.0, 20.0)])[0]
        arm.move_to(a[0], a[1], w.table_z_mm + 15, mode="jump")
        card = w.place_card_under_cup("Qs")
        assert math.dist(card.center_mm, (40.0, 20.0)) < 2.5
        frame = w.source.read()
        assert [t.code for t in frame.truth.cards] == ["Qs"]
        # pick it: the cup on the card at table height, suction on -> the card leaves the table
        arm.move_to(a[0], a[1], w.table_z_mm + 0.3, mode="movl")
        arm.suction_on()
        assert w.held is not None and w.scene.cards == ()
        b = w.true_table_to_arm([(-60.0, -30.0)])[0]
        arm.move_to(b[0], b[1], w.table_z_mm + 0.3, r_deg=30.0, mode="jump")
        arm.release()
        placed = w.scene.placement("Qs")
        offset = np.subtract(card.center_mm, (40.0, 20.0))
        turned = np.array([[math.cos(math.radians(30)), -math.sin(math.radians(30))],
                           [math.sin(math.radians(30)), math.cos(math.radians(30))]]) @ offset
        assert np.allclose(placed.center_mm, np.add((-60.0, -30.0), turned), atol=0.05)
        assert math.isclose(placed.angle_deg, card.angle_deg + 30.0, abs_tol=0.05)
        assert w.source.read().truth.cards[0].code == "Qs"
        # suction in the air picks nothing
        arm.move_to(b[0], b[1], w.table_z_mm + 20, mode="movl")
        arm.suction_on()
        assert w.held is None and len(w.scene.cards) == 1
        arm.suction_off()


def test_table_touch_and_true_error():
    w = SimWorld(1)
    with w.arm as arm:
        a = w.true_table_to_arm([(0.0, 0.0)])[0]
        arm.move_to(a[0], a[1], w.table_z_mm + 5, mode="jump")
        assert not w.cup_touches_table()
        arm.move_to(a[0], a[1], w.table_z_mm + 0.5, mode="movl")
        assert w.cup_touches_table()
    # the exact mapping has no error; a shifted one is off by the shift
    exact = lambda px: w.true_table_to_arm(w.camera.image_to_table(px))  # noqa: E731
    assert w.true_error_mm(exact)[1] < 1e-6
    rms, worst = w.true_error_mm(lambda px: exact(px) + (1.0, 0.0))
    assert math.isclose(rms, 1.0, abs_tol=1e-6) and math.isclose(worst, 1.0, abs_tol=1e-6)
