"""The `dry-run` backend: checks and records every command, prints it, moves nothing."""

from __future__ import annotations

from typing import Callable

from . import safety
from .base import Arm, ArmError, ArmNotConnected, MoveMode, Pose
from .safety import DEFAULT_LIMITS, SafetyLimits


class DryRunArm(Arm):
    name = "dry-run"

    def __init__(self, *, limits: SafetyLimits = DEFAULT_LIMITS,
                 home_mm: tuple[float, float, float, float] = (200.0, 0.0, 50.0, 0.0),
                 echo: Callable[[str], None] | None = None):
        self.limits = limits
        self.home_mm = home_mm
        self.echo = echo
        self.commands: list[str] = []  # every command, in order, as printed
        self.pump_on = False
        self.holding = False
        self._pose = home_mm
        self._connected = False

    def _record(self, text: str) -> None:
        self.commands.append(text)
        if self.echo is not None:
            self.echo(f"[dry-run] {text}")

    def _need(self) -> None:
        if not self._connected:
            raise ArmNotConnected("the dry-run arm is not connected; call connect() first")

    @property
    def connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        self._connected = True
        self._record("connect")

    def disconnect(self) -> None:
        if self._connected:
            self.suction_off()
            self._record("disconnect")
            self._connected = False

    def _pose_obj(self) -> Pose:
        return Pose(*self._pose)

    def home(self, timeout_s: float | None = None) -> Pose:
        self._need()
        self._record(f"home -> {self.home_mm}")
        self._pose = self.home_mm
        return self._pose_obj()

    def pose(self) -> Pose:
        self._need()
        return self._pose_obj()

    def move_to(self, x_mm: float, y_mm: float, z_mm: float, r_deg: float | None = None, *,
                mode: MoveMode = "movj", timeout_s: float | None = None) -> Pose:
        self._need()
        if mode not in ("jump", "movj", "movl"):
            raise ArmError(f"unknown move mode {mode!r}; use jump, movj or movl")
        r_deg = self._pose[3] if r_deg is None else r_deg
        top = max(self.limits.travel_z_mm, self._pose[2], z_mm) if mode == "jump" else None
        safety.check_path(self._pose, (x_mm, y_mm, z_mm, r_deg), mode, self.limits, jump_top_z_mm=top)
        self._record(f"move {mode} to x={x_mm:.1f} y={y_mm:.1f} z={z_mm:.1f} r={r_deg:.1f}")
        self._pose = (float(x_mm), float(y_mm), float(z_mm), float(r_deg))
        return self._pose_obj()

    def _suction(self, pump: bool, hold: bool, text: str) -> None:
        self._need()
        self.pump_on, self.holding = pump, hold
        self._record(text)

    def suction_on(self) -> None:
        self._suction(True, True, "suction on")

    def release(self) -> None:
        self._suction(True, False, "suction release (pump blowing)")

    def suction_off(self) -> None:
        self._suction(False, False, "suction off (pump off)")

    def stop(self) -> None:
        self._need()
        self._record("stop (force-stop, clear queue)")
        self.suction_off()

    def alarms(self) -> frozenset[int]:
        self._need()
        return frozenset()

    def clear_alarms(self) -> None:
        self._need()
        self._record("clear alarms")
