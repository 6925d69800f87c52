"""Run a checked plan on an arm, one waypoint at a time, and stop cleanly whatever happens.

An arm error (alarm, timeout, lost link, a move its backend refuses) ends the run: the arm is
stopped, the pump turned off, and an ExecutionResult says how far it got and why. Ctrl-C does
the same and then raises ExecutionInterrupted, so the caller unwinds as it would for Ctrl-C
but with a message saying what state the arm was left in.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Callable

from .arm.base import Arm, ArmError
from .planner import Plan, Waypoint


class ExecutionInterrupted(ArmError):
    """Ctrl-C during a plan; the arm was stopped (as far as it could be) before this was raised."""

    exit_code = 130


@dataclass(frozen=True)
class ExecutionResult:
    ok: bool
    steps_done: int  # waypoints completed (moved to, suction set, dwell done)
    steps_total: int
    error: str | None = None  # what went wrong, for the user
    error_type: str | None = None  # the arm error's class name ("ArmAlarm", "ArmTimeout", ...)
    failed_step: str | None = None  # label of the waypoint being worked on when it failed
    final_pose_mm: tuple[float, float, float, float] | None = None  # the last pose the arm reported

    def to_json(self) -> dict:
        return asdict(self)


def execute_plan(plan: Plan, arm: Arm, *, move_timeout_s: float | None = None,
                 sleep: Callable[[float], None] = time.sleep,
                 on_step: Callable[[int, Waypoint], None] | None = None) -> ExecutionResult:
    """Move through `plan` on a connected `arm`. `on_step(i, waypoint)` is called after each
    completed waypoint (progress printing). Returns the result; raises ExecutionInterrupted on
    Ctrl-C after stopping the arm."""
    total = len(plan.waypoints)
    done = 0
    pump = None  # unknown until the first suction command
    previous: Waypoint | None = None
    final = None
    current = plan.waypoints[0] if plan.waypoints else None
    try:
        for i, w in enumerate(plan.waypoints):
            current = w
            if previous is None or _moves(previous, w):
                pose = arm.move_to(w.x_mm, w.y_mm, w.z_mm, w.r_deg, mode=w.mode, timeout_s=move_timeout_s)
                final = (pose.x_mm, pose.y_mm, pose.z_mm, pose.r_deg)
            if w.suction == "on" and pump != "on":
                arm.suction_on()
            elif w.suction == "release":
                arm.release()
            elif w.suction == "off" and pump != "off":
                arm.suction_off()
            pump = w.suction
            if w.dwell_s > 0:
                sleep(w.dwell_s)
            done = i + 1
            previous = w
            if on_step is not None:
                on_step(i, w)
    except ArmError as e:
        problems = _stop(arm)
        return ExecutionResult(False, done, total, error=str(e) + _but(problems), error_type=type(e).__name__,
                               failed_step=current.label if current else None, final_pose_mm=final)
    except KeyboardInterrupt:
        problems = _stop(arm)
        label = current.label if current else "start"
        state = ("the arm was stopped and the pump turned off" if not problems
                 else "stopping the arm failed: " + "; ".join(problems) + "; switch the arm off")
        raise ExecutionInterrupted(f"interrupted (Ctrl-C) at step {done + 1} of {total} ({label}); {state}") from None
    return ExecutionResult(True, done, total, final_pose_mm=final)


def _moves(a: Waypoint, b: Waypoint) -> bool:
    return math.dist(a.xyzr(), b.xyzr()) > 1e-9  # the release waypoint does not move


def _stop(arm: Arm) -> list[str]:
    """Stop the arm and turn the pump off, each tried even if the other fails; what failed."""
    problems = []
    for what, call in (("stop the arm", arm.stop), ("turn the pump off", arm.suction_off)):
        try:
            call()
        except ArmError as e:
            problems.append(f"could not {what}: {e}")
    return problems


def _but(problems: list[str]) -> str:
    return f" (and: {'; '.join(problems)})" if problems else ""
