"""The arm: one interface (base.Arm), three backends (dobot, sim, dry-run) and safety checks.

Importing this package imports no serial code; pyserial and pydobot load inside the dobot
backend when it connects."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from .base import (Arm, ArmAlarm, ArmDisconnected, ArmError, ArmNotConnected, ArmTimeout, Pose, PortUnavailable,
                   Unreachable)
from .safety import DEFAULT_LIMITS, SafetyLimits, check_path, check_target

BACKENDS = ("dobot", "sim", "dry-run")

__all__ = ["Arm", "ArmAlarm", "ArmDisconnected", "ArmError", "ArmNotConnected", "ArmTimeout", "Pose",
           "PortUnavailable", "Unreachable", "SafetyLimits", "DEFAULT_LIMITS", "check_target", "check_path",
           "make_arm", "SimArm", "BACKENDS"]


def make_arm(backend: str, *, port: str = "", limits: SafetyLimits = DEFAULT_LIMITS,
             echo: Callable[[str], None] | None = None, lock_dir: Path | None = None, **options) -> Arm:
    """Build (not connect) an arm: 'dobot' on `port`, 'sim' (an in-process simulator driven by the
    same dobot code) or 'dry-run'."""
    if backend == "dry-run":
        from .dryrun import DryRunArm

        return DryRunArm(limits=limits, echo=echo)
    if backend == "dobot":
        from .dobot import DobotArm

        return DobotArm(port, limits=limits, lock_dir=lock_dir, **options)
    if backend == "sim":
        return SimArm(limits=limits, lock_dir=lock_dir, **options)
    raise ArmError(f"unknown arm backend {backend!r}; use one of {', '.join(BACKENDS)}")


def SimArm(*, time_scale: float = 1.0, simulator=None, **options) -> Arm:
    """The dobot backend connected to a DobotSimulator it starts and stops itself."""
    from ..sim.dobot_sim import DobotSimulator
    from .dobot import DobotArm

    class _SimArm(DobotArm):
        name = "sim"

        def __init__(self) -> None:
            super().__init__("", **options)
            self.simulator = simulator or DobotSimulator(time_scale=time_scale)

        def connect(self) -> None:
            if self.connected:
                return
            if not self.simulator.port:
                self.simulator.start()
            self.port = self.simulator.port
            super().connect()

        def disconnect(self) -> None:
            super().disconnect()
            self.simulator.stop()

    return _SimArm()
