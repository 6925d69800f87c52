"""The executor: a plan run on the dry-run backend and on the real dobot backend (pydobot) over
a pty to the protocol simulator; an alarm mid-plan and Ctrl-C mid-move stop the arm, turn the
pump off and nothing moves after."""

from __future__ import annotations

import math
import signal
import threading
import time

import pytest

from cardbot.arm import protocol as p
from cardbot.arm.dobot import DobotArm
from cardbot.arm.dryrun import DryRunArm
from cardbot.arm.safety import SafetyLimits
from cardbot.execute import ExecutionInterrupted, ExecutionResult, execute_plan
from cardbot.planner import TableCard, limits_for, plan_pick_place
from cardbot.sim.dobot_faults import Faults
from cardbot.sim.dobot_sim import DobotSimulator

from test_planner import make_cal

CAL = make_cal()
LIMITS = limits_for(CAL)
PLAN = plan_pick_place(TableCard("7h", (-60.0, 20.0), 10.0), (60.0, -30.0), CAL, angle_deg=40.0, limits=LIMITS)


WATCHDOG_S = 40  # a hang fails the test after this long (see conftest.py)


def _moves(commands):
    return [c for c in commands if c.startswith("move")]


def test_dry_run_records_every_step_and_moves_nothing_real():
    printed = []
    arm = DryRunArm(limits=LIMITS, echo=printed.append)
    arm.connect()
    slept = []
    steps = []
    result = execute_plan(PLAN, arm, sleep=slept.append, on_step=lambda i, w: steps.append(w.label))
    assert result == ExecutionResult(True, 7, 7, final_pose_mm=PLAN.waypoints[-1].xyzr())
    assert steps == [w.label for w in PLAN.waypoints]
    moves = _moves(arm.commands)
    assert len(moves) == 6  # release happens where the card was put down: no move
    wanted = [w for w in PLAN.waypoints if w.label != "release"]
    for text, w in zip(moves, wanted):
        assert text == f"move {w.mode} to x={w.x_mm:.1f} y={w.y_mm:.1f} z={w.z_mm:.1f} r={w.r_deg:.1f}"
    suction = [c for c in arm.commands if c.startswith("suction")]
    assert suction == ["suction off (pump off)", "suction on", "suction release (pump blowing)",
                       "suction off (pump off)"]
    assert slept == [PLAN.waypoint("pick").dwell_s, PLAN.waypoint("release").dwell_s]
    assert not arm.pump_on and all(line.startswith("[dry-run] ") for line in printed)


def test_a_move_the_backend_refuses_ends_the_run_with_the_pump_off():
    tight = SafetyLimits(task_area_mm=((150.0, 0.0), (300.0, 0.0), (300.0, 100.0), (150.0, 100.0)))
    arm = DryRunArm(limits=tight)  # built with a task area that excludes the place
    arm.connect()
    result = execute_plan(PLAN, arm, sleep=lambda s: None)
    assert not result.ok and result.steps_done == 4 and result.failed_step == "place"
    assert result.error_type == "Unreachable" and "task area" in result.error
    assert "stop (force-stop, clear queue)" in arm.commands[-3:] and arm.commands[-1] == "suction off (pump off)"
    assert not arm.pump_on and len(_moves(arm.commands)) == 4


def test_an_arm_that_is_not_connected_is_a_clear_result():
    result = execute_plan(PLAN, DryRunArm(), sleep=lambda s: None)
    assert not result.ok and result.steps_done == 0 and "not connected" in result.error
    assert "could not stop the arm" in result.error  # and it says the stop could not be sent either


class _CtrlCAtSuction(DryRunArm):
    """A dry-run arm where the user presses Ctrl-C while the cup grips (isolates the handler)."""

    def suction_on(self) -> None:
        super().suction_on()
        raise KeyboardInterrupt


def test_ctrl_c_stops_turns_the_pump_off_and_raises_a_typed_error():
    arm = _CtrlCAtSuction(limits=LIMITS)
    arm.connect()
    with pytest.raises(ExecutionInterrupted, match=r"interrupted \(Ctrl-C\) at step 2 of 7 \(pick\); the arm was "
                                                   r"stopped and the pump turned off"):
        execute_plan(PLAN, arm, sleep=lambda s: None)
    assert "stop (force-stop, clear queue)" in arm.commands[-3:] and arm.commands[-1] == "suction off (pump off)"
    assert len(_moves(arm.commands)) == 2 and not arm.pump_on


@pytest.fixture
def sim():
    with DobotSimulator(time_scale=10) as s:
        yield s


def test_the_plan_runs_on_the_simulated_dobot_and_carries_the_card(sim):
    with DobotArm(sim.port, limits=LIMITS) as arm:
        result = execute_plan(PLAN, arm)
    assert result.ok and result.steps_done == 7, result
    assert sim.pose_mm[:3] == pytest.approx(PLAN.waypoints[-1].xyzr()[:3], abs=1e-3)
    assert len(sim.commands(p.Cmd.PTP_CMD)) == 6 and not sim.pump_on
    held = [e for e in sim.suction_events if e.holding]
    dropped = [e for e in sim.suction_events if e.pump_on and not e.holding]
    pick, place = PLAN.waypoint("pick"), PLAN.waypoint("place")
    assert len(held) == 1 and held[0].pose_mm == pytest.approx(pick.xyzr(), abs=1e-3)
    assert len(dropped) == 1 and dropped[0].pose_mm == pytest.approx(place.xyzr(), abs=1e-3)
    # the wrist turned the held card by the planned rotation
    assert dropped[0].pose_mm[3] - held[0].pose_mm[3] == pytest.approx(PLAN.rotation_deg, abs=1e-3)
    assert PLAN.rotation_deg == pytest.approx(30.0)


def _assert_still(sim):
    assert not sim.moving and sim.queue_length == 0
    before = sim.pose_mm
    time.sleep(0.05)
    assert sim.pose_mm == before


def test_an_alarm_mid_plan_stops_with_the_pump_off_and_no_further_motion(sim):
    def after(i, w):
        if w.label == "lift":  # the card is held: the move across stalls
            sim.faults = Faults(alarm_mid_move=p.Alarm.LOSE_STEP_AXIS1)

    with DobotArm(sim.port, limits=LIMITS) as arm:
        result = execute_plan(PLAN, arm, on_step=after)
        assert not result.ok and result.steps_done == 3 and result.failed_step == "above place"
        assert result.error_type == "ArmAlarm" and "lost steps" in result.error and "pump turned off" in result.error
        _assert_still(sim)
        assert not sim.pump_on
        assert len(sim.commands(p.Cmd.PTP_CMD)) == 4  # nothing was sent after the stalled move
        above = PLAN.waypoint("above place")
        assert math.dist(sim.pose_mm[:2], (above.x_mm, above.y_mm)) > 1.0  # it stopped on the way
        assert arm.alarms() == frozenset()  # cleared: the arm can be used again


def test_ctrl_c_during_a_move_on_the_simulated_dobot():
    main = threading.main_thread().ident

    def after(i, w):
        if w.label == "lift":
            threading.Timer(0.2, lambda: signal.pthread_kill(main, signal.SIGINT)).start()

    # time scale 2: slow enough that the move across is still running when Ctrl-C comes
    with DobotSimulator(time_scale=2) as sim, DobotArm(sim.port, limits=LIMITS) as arm:
        with pytest.raises(ExecutionInterrupted, match=r"step 4 of 7 \(above place\); the arm was stopped"):
            execute_plan(PLAN, arm, on_step=after)
        _assert_still(sim)
        assert not sim.pump_on and len(sim.commands(p.Cmd.PTP_CMD)) == 4
        above = PLAN.waypoint("above place")
        assert sim.pose_mm[2] >= PLAN.waypoint("lift").z_mm - 1.0  # stopped up high, on the way across
        assert math.dist(sim.pose_mm[:2], (above.x_mm, above.y_mm)) > 1.0
