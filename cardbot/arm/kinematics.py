"""Dobot Magician kinematics with the suction cup: tool point (mm) <-> joint angles (deg).

Model (arm frame: x forward, y left, z up, origin on the base axis at shoulder height):
  j1 base yaw = atan2(y, x); the wrist sits EFFECTOR_OFFSET_MM inside the tool radius.
  j2 rear arm, measured from vertical; j3 forearm, measured from horizontal (the Magician's
  parallelogram keeps the forearm angle absolute), so the wrist is at
      radius = L_REAR sin(j2) + L_FORE cos(j3),   height = L_REAR cos(j2) - L_FORE sin(j3).
  j4 the cup's servo; the reported r = j1 + j4.
The elbow-up solution is the one the Magician uses. Lengths and limits are the published
Magician figures; both the simulator and the safety checks use this one module, so
"reachable" means the same thing on both sides of the wire.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

L_REAR_MM = 135.0
L_FORE_MM = 147.0
EFFECTOR_OFFSET_MM = 59.7  # horizontal offset of the suction cup from the wrist axis


@dataclass(frozen=True)
class JointLimits:
    j1_deg: tuple[float, float] = (-90.0, 90.0)
    j2_deg: tuple[float, float] = (0.0, 85.0)
    j3_deg: tuple[float, float] = (-10.0, 90.0)
    j4_deg: tuple[float, float] = (-90.0, 90.0)


MAGICIAN_LIMITS = JointLimits()


class NoSolution(ValueError):
    """The point has no inverse-kinematics solution (too far or too close)."""


@dataclass(frozen=True)
class Joints:
    j1_deg: float
    j2_deg: float
    j3_deg: float
    j4_deg: float

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.j1_deg, self.j2_deg, self.j3_deg, self.j4_deg)


def inverse(x_mm: float, y_mm: float, z_mm: float, r_deg: float = 0.0) -> Joints:
    """Joint angles for a tool point; raises NoSolution when the wrist cannot get there."""
    if not all(math.isfinite(v) for v in (x_mm, y_mm, z_mm, r_deg)):
        raise NoSolution("coordinates must be finite numbers")
    j1 = math.degrees(math.atan2(y_mm, x_mm))
    wrist_r = math.hypot(x_mm, y_mm) - EFFECTOR_OFFSET_MM
    wrist_z = z_mm
    dist = math.hypot(wrist_r, wrist_z)
    if dist > L_REAR_MM + L_FORE_MM or dist < abs(L_FORE_MM - L_REAR_MM) or dist == 0.0:
        raise NoSolution(f"wrist distance {dist:.1f} mm is outside "
                         f"[{abs(L_FORE_MM - L_REAR_MM):.0f}, {L_REAR_MM + L_FORE_MM:.0f}] mm")
    cos_a = (L_REAR_MM**2 + dist**2 - L_FORE_MM**2) / (2 * L_REAR_MM * dist)
    alpha = math.acos(max(-1.0, min(1.0, cos_a)))  # angle between wrist line and rear arm
    elbow = math.atan2(wrist_z, wrist_r) + alpha  # rear arm angle above horizontal (elbow up)
    elbow_r, elbow_z = L_REAR_MM * math.cos(elbow), L_REAR_MM * math.sin(elbow)
    j2 = 90.0 - math.degrees(elbow)
    j3 = math.degrees(math.atan2(elbow_z - wrist_z, wrist_r - elbow_r))
    return Joints(j1, j2, j3, r_deg - j1)


def forward(j1_deg: float, j2_deg: float, j3_deg: float, j4_deg: float = 0.0) -> tuple[float, float, float, float]:
    """Tool point (x, y, z mm, r deg) for joint angles."""
    j1, j2, j3 = (math.radians(a) for a in (j1_deg, j2_deg, j3_deg))
    wrist_r = L_REAR_MM * math.sin(j2) + L_FORE_MM * math.cos(j3)
    wrist_z = L_REAR_MM * math.cos(j2) - L_FORE_MM * math.sin(j3)
    tool_r = wrist_r + EFFECTOR_OFFSET_MM
    return (tool_r * math.cos(j1), tool_r * math.sin(j1), wrist_z, j1_deg + j4_deg)


def joint_violation(joints: Joints, limits: JointLimits = MAGICIAN_LIMITS) -> tuple[str, float, tuple[float, float]] | None:
    """The first joint outside its range as (name, angle, range), or None when all are inside."""
    for name in ("j1_deg", "j2_deg", "j3_deg", "j4_deg"):
        value = getattr(joints, name)
        low, high = getattr(limits, name)
        if not low <= value <= high:
            return name, value, (low, high)
    return None
