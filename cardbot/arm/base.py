"""The Arm interface every backend implements, the pose it reports, and its typed errors."""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Literal

from ..errors import CardbotError

MoveMode = Literal["jump", "movj", "movl"]


class ArmError(CardbotError):
    """Any expected failure of the arm; the message says what happened and what to do."""

    exit_code = 4


class ArmNotConnected(ArmError):
    pass


class PortUnavailable(ArmError):
    """The serial port does not exist, is busy (another program holds it) or is no Dobot."""


class Unreachable(ArmError):
    """A target or speed failed a safety check; nothing was sent to the arm."""

    def __init__(self, message: str, *, coordinate: str = "", value: float = float("nan"), limit: str = ""):
        super().__init__(message)
        self.coordinate = coordinate
        self.value = value
        self.limit = limit


class ArmAlarm(ArmError):
    """The arm raised alarms; it was force-stopped, its queue cleared and its pump turned off."""

    def __init__(self, message: str, codes: frozenset[int] = frozenset()):
        super().__init__(message)
        self.codes = codes


class ArmTimeout(ArmError):
    """No (valid) answer, or a motion did not finish, before its deadline."""


class ArmDisconnected(ArmError):
    """The link to the arm went away (cable pulled, arm switched off)."""


@dataclass(frozen=True)
class Pose:
    """The arm's pose in the arm frame: tool point in mm, rotation and joints in degrees."""

    x_mm: float
    y_mm: float
    z_mm: float
    r_deg: float
    j1_deg: float = 0.0
    j2_deg: float = 0.0
    j3_deg: float = 0.0
    j4_deg: float = 0.0

    def xyz_mm(self) -> tuple[float, float, float]:
        return (self.x_mm, self.y_mm, self.z_mm)

    def __str__(self) -> str:
        return (f"x={self.x_mm:.1f} y={self.y_mm:.1f} z={self.z_mm:.1f} mm r={self.r_deg:.1f} deg "
                f"(j1={self.j1_deg:.1f} j2={self.j2_deg:.1f} j3={self.j3_deg:.1f} j4={self.j4_deg:.1f})")


class Arm(abc.ABC):
    """A suction-cup arm. Construction does no I/O; `connect()` does. Use it as a context
    manager: leaving the block turns the pump off and disconnects, however the block ends."""

    name: str = "arm"

    @abc.abstractmethod
    def connect(self) -> None: ...

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Turn the pump off (best effort) and release the port. Safe to call twice."""

    @property
    @abc.abstractmethod
    def connected(self) -> bool: ...

    @abc.abstractmethod
    def home(self, timeout_s: float | None = None) -> Pose: ...

    @abc.abstractmethod
    def pose(self) -> Pose: ...

    @abc.abstractmethod
    def move_to(self, x_mm: float, y_mm: float, z_mm: float, r_deg: float | None = None, *,
                mode: MoveMode = "movj", timeout_s: float | None = None) -> Pose:
        """Check the move, send it and wait until it is done, an alarm or the deadline."""

    @abc.abstractmethod
    def suction_on(self) -> None: ...

    @abc.abstractmethod
    def release(self) -> None:
        """Let go of what the cup holds (the pump blows air through the valve; pump stays on)."""

    @abc.abstractmethod
    def suction_off(self) -> None:
        """Pump off (not the same as release: `suck(False)` in pydobot leaves it running)."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop at once: force-stop, clear the queue, pump off. The arm stays usable."""

    @abc.abstractmethod
    def alarms(self) -> frozenset[int]: ...

    @abc.abstractmethod
    def clear_alarms(self) -> None: ...

    def __enter__(self) -> "Arm":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()
