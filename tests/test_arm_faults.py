"""Every injected fault ends in a clear error or a successful retry within its deadline: never
a hang, never motion after an error, and the pump off when the arm is let go."""

from __future__ import annotations

import time

import pytest

from cardbot.arm import protocol as p
from cardbot.arm.base import ArmAlarm, ArmDisconnected, ArmError, ArmTimeout
from cardbot.arm.dobot import DobotArm
from cardbot.sim.dobot_faults import Faults
from cardbot.sim.dobot_sim import DobotSimulator

PTP = frozenset({int(p.Cmd.PTP_CMD)})
POSE = frozenset({int(p.Cmd.GET_POSE)})


WATCHDOG_S = 30  # a hang fails the test after this long (see conftest.py)


@pytest.fixture
def rig():
    sim = DobotSimulator(time_scale=10).start()
    arm = DobotArm(sim.port, reply_timeout_s=0.3, retries=2)
    arm.connect()
    yield sim, arm
    arm.disconnect()
    sim.stop()
    assert not sim.pump_on


def _assert_still(sim):
    """After an error: the arm is not moving, nothing is queued, and it stays where it is."""
    assert not sim.moving and sim.queue_length == 0
    before = sim.pose_mm
    time.sleep(0.05)
    assert sim.pose_mm == before


RECOVERABLE = {
    "latency below the reply timeout": Faults(latency_s=0.1),
    "replies split in 3-byte pieces": Faults(split_reply_bytes=3, split_gap_s=0.005),
    "one lost pose reply": Faults(drop_replies=1, only_ids=POSE),
    "one lost pose request": Faults(drop_requests=1, only_ids=POSE),
    "two corrupted replies": Faults(corrupt_replies=2),
    "noise before a reply": Faults(garbage_before_reply=b"\x00\xaa\x13\xaa\xaa\x01"),
    "lost reply to the move": Faults(drop_replies=1, only_ids=PTP),
    "lost move request": Faults(drop_requests=1, only_ids=PTP),
}


@pytest.mark.parametrize("fault", list(RECOVERABLE))
def test_recoverable_faults_are_retried(rig, fault):
    sim, arm = rig
    sim.faults = RECOVERABLE[fault]
    pose = arm.move_to(240.0, 40.0, 30.0)
    assert pose.xyz_mm() == pytest.approx((240.0, 40.0, 30.0), abs=1e-3)
    assert len(sim.commands(p.Cmd.PTP_CMD)) == 1  # a queued move is never sent twice
    assert not sim.moving and sim.queue_length == 0


def test_latency_beyond_the_timeout_is_a_clear_timeout(rig):
    sim, arm = rig
    sim.faults = Faults(latency_s=2.0)
    with pytest.raises(ArmTimeout, match="no valid reply to GET_POSE"):
        arm.pose()
    sim.faults = Faults()
    time.sleep(0.1)
    assert arm.pose().x_mm == 200.0  # late replies are discarded, the link is usable


def test_every_reply_corrupted_is_a_clear_timeout(rig):
    sim, arm = rig
    sim.faults = Faults(corrupt_replies=100)
    with pytest.raises(ArmTimeout, match="bad frame"):
        arm.suction_on()
    sim.faults = Faults()
    arm.suction_off()


def test_move_reply_and_probe_lost_stops_without_moving(rig):
    sim, arm = rig
    sim.faults = Faults(drop_replies=2, only_ids=frozenset({int(p.Cmd.PTP_CMD), int(p.Cmd.WAIT_CMD)}))
    arm.suction_on()
    with pytest.raises(ArmTimeout):
        arm.move_to(240.0, 40.0, 30.0)
    _assert_still(sim)
    assert not sim.pump_on


def test_alarm_mid_move_stops_clears_and_pump_off(rig):
    sim, arm = rig
    arm.suction_on()
    sim.faults = Faults(alarm_mid_move=p.Alarm.LOSE_STEP_AXIS1)
    with pytest.raises(ArmAlarm, match="lost steps") as info:
        arm.move_to(260.0, -60.0, 30.0)
    assert info.value.codes == {p.Alarm.LOSE_STEP_AXIS1}
    _assert_still(sim)
    assert not sim.pump_on and sim.pose_mm[:3] != pytest.approx((260.0, -60.0, 30.0), abs=1.0)
    assert arm.move_to(220.0, 0.0, 40.0).x_mm == pytest.approx(220.0)


def test_queued_moves_after_an_alarm_never_run(rig):
    from pydobot.enums import PTPMode

    sim, arm = rig
    sim.faults = Faults(alarm_mid_move=p.Alarm.LOSE_STEP_AXIS1)
    first = p.unpack_index(bytes(arm._pd._set_ptp_cmd(250, 50, 30, 0, mode=PTPMode.MOVJ_XYZ, wait=False).params))
    second = p.unpack_index(bytes(arm._pd._set_ptp_cmd(250, -50, 30, 0, mode=PTPMode.MOVJ_XYZ, wait=False).params))
    assert sim.queue_length >= 1  # the second move waits behind the first
    with pytest.raises(ArmAlarm):
        arm._wait(first, time.monotonic() + 5.0, "the first move")
    _assert_still(sim)
    assert sim.current_index < first < second and sim.pose_mm[1] > 0  # never went to y = -50


def test_disconnect_mid_move_is_a_clear_error_not_a_hang(rig):
    sim, arm = rig
    arm.suction_on()
    sim.faults = Faults(disconnect_mid_move=True)
    with pytest.raises(ArmDisconnected, match="lost the arm"):
        arm.move_to(260.0, 60.0, 30.0)
    assert sim.disconnected and not sim.moving and not sim.pump_on  # power went with the link
    arm.disconnect()
    assert arm.exit_problems and "pump" in arm.exit_problems[0]
    with pytest.raises(ArmError, match="not connected"):
        arm.pose()


def test_deadline_from_distance_and_speed_ends_a_stuck_move():
    with DobotSimulator(time_scale=0.05) as sim:  # an arm 20x slower than its settings promise
        arm = DobotArm(sim.port, speed_mm_s=200, accel_mm_s2=400)
        arm.connect()
        arm.suction_on()
        with pytest.raises(ArmTimeout, match="deadline"):
            arm.move_to(205.0, 0.0, 45.0, timeout_s=0.3)
        _assert_still(sim)
        assert not sim.pump_on
        arm.disconnect()
