"""Pure safety checks run before anything is sent to an arm. Each check returns the checked
value or raises Unreachable naming the coordinate and the limit it broke."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from . import kinematics as kin
from .base import Unreachable


@dataclass(frozen=True)
class SafetyLimits:
    radius_mm: tuple[float, float] = (85.0, 320.0)  # tool distance from the base axis
    z_mm: tuple[float, float] = (-90.0, 150.0)  # tool height in the arm frame
    base_deg: float = 90.0  # |atan2(y, x)| at most this
    joints: kin.JointLimits = field(default_factory=kin.JointLimits)
    # calibrated task area in the arm frame: a convex polygon of (x_mm, y_mm) vertices, or None
    # (no calibration). Below travel_z_mm the tool must stay inside it.
    task_area_mm: tuple[tuple[float, float], ...] | None = None
    travel_z_mm: float = 20.0  # safe travel height: moves across the table happen at or above it
    low_move_max_mm: float = 15.0  # longest horizontal straight move allowed below travel_z_mm
    max_speed_mm_s: float = 300.0
    max_accel_mm_s2: float = 400.0
    path_step_mm: float = 5.0  # sampling step when checking a path


DEFAULT_LIMITS = SafetyLimits()


@dataclass(frozen=True)
class CheckedTarget:
    x_mm: float
    y_mm: float
    z_mm: float
    r_deg: float
    joints: kin.Joints


def _refuse(coordinate: str, value: float, limit: str, why: str) -> Unreachable:
    return Unreachable(f"refused: {why} (limit {limit}); nothing was sent to the arm",
                       coordinate=coordinate, value=value, limit=limit)


def check_target(x_mm: float, y_mm: float, z_mm: float, r_deg: float = 0.0,
                 limits: SafetyLimits = DEFAULT_LIMITS) -> CheckedTarget:
    for name, value in (("x", x_mm), ("y", y_mm), ("z", z_mm), ("r", r_deg)):
        if not math.isfinite(value):
            raise _refuse(name, value, "finite", f"{name} = {value} is not a finite number")
    z_low, z_high = limits.z_mm
    if z_mm < z_low:
        raise _refuse("z", z_mm, "z_mm[0]", f"z = {z_mm:.1f} mm is below the lowest allowed {z_low:.1f} mm")
    if z_mm > z_high:
        raise _refuse("z", z_mm, "z_mm[1]", f"z = {z_mm:.1f} mm is above the highest allowed {z_high:.1f} mm")
    radius = math.hypot(x_mm, y_mm)
    r_low, r_high = limits.radius_mm
    if radius < r_low:
        raise _refuse("radius", radius, "radius_mm[0]",
                      f"({x_mm:.1f}, {y_mm:.1f}) is {radius:.1f} mm from the base axis, closer than {r_low:.1f} mm")
    if radius > r_high:
        raise _refuse("radius", radius, "radius_mm[1]",
                      f"({x_mm:.1f}, {y_mm:.1f}) is {radius:.1f} mm from the base axis, farther than {r_high:.1f} mm")
    base = math.degrees(math.atan2(y_mm, x_mm))
    if abs(base) > limits.base_deg:
        raise _refuse("base angle", base, "base_deg",
                      f"({x_mm:.1f}, {y_mm:.1f}) is at base angle {base:.1f} deg, beyond +-{limits.base_deg:.0f} deg")
    try:
        joints = kin.inverse(x_mm, y_mm, z_mm, r_deg)
    except kin.NoSolution as e:
        raise _refuse("xyz", radius, "inverse kinematics",
                      f"({x_mm:.1f}, {y_mm:.1f}, {z_mm:.1f}) cannot be reached: {e}") from None
    broken = kin.joint_violation(joints, limits.joints)
    if broken:
        name, angle, (low, high) = broken
        raise _refuse(name[:2], angle, f"joints.{name}",
                      f"({x_mm:.1f}, {y_mm:.1f}, {z_mm:.1f}, r={r_deg:.1f}) needs {name[:2]} = {angle:.1f} deg, "
                      f"outside [{low:.0f}, {high:.0f}] deg")
    if limits.task_area_mm is not None and z_mm < limits.travel_z_mm and not in_polygon(x_mm, y_mm, limits.task_area_mm):
        raise _refuse("xy", radius, "task_area_mm",
                      f"({x_mm:.1f}, {y_mm:.1f}) at z = {z_mm:.1f} mm is outside the calibrated task area "
                      f"(below the travel height {limits.travel_z_mm:.1f} mm the tool must stay inside it)")
    return CheckedTarget(float(x_mm), float(y_mm), float(z_mm), float(r_deg), joints)


def in_polygon(x: float, y: float, vertices: tuple[tuple[float, float], ...]) -> bool:
    """Point in a convex polygon (either winding), boundary included."""
    sign = 0.0
    n = len(vertices)
    if n < 3:
        return False
    for i in range(n):
        (x0, y0), (x1, y1) = vertices[i], vertices[(i + 1) % n]
        cross = (x1 - x0) * (y - y0) - (y1 - y0) * (x - x0)
        if abs(cross) < 1e-9:
            continue
        if sign == 0.0:
            sign = math.copysign(1.0, cross)
        elif cross * sign < 0:
            return False
    return True


def _sample_line(a: tuple[float, ...], b: tuple[float, ...], step_mm: float):
    dist = math.dist(a[:3], b[:3])
    steps = max(1, math.ceil(dist / step_mm))
    for i in range(steps + 1):
        t = i / steps
        yield tuple(p + (q - p) * t for p, q in zip(a, b))


def check_path(start: tuple[float, float, float, float], end: tuple[float, float, float, float],
               mode: str = "movj", limits: SafetyLimits = DEFAULT_LIMITS,
               jump_top_z_mm: float | None = None) -> CheckedTarget:
    """Check a whole move, not just its end: the end point, every sampled point on the way
    (straight line for movl, joint interpolation for movj, up-across-down for jump) and the
    travel-height rule. `start` is where the arm is now (x, y, z mm, r deg)."""
    target = check_target(*end, limits=limits)
    horizontal = math.dist(start[:2], end[:2])
    if mode == "jump":
        top = max(start[2], end[2], limits.travel_z_mm) if jump_top_z_mm is None else jump_top_z_mm
        if top < limits.travel_z_mm:
            raise _refuse("z", top, "travel_z_mm",
                          f"jump height z = {top:.1f} mm is below the safe travel height {limits.travel_z_mm:.1f} mm")
        up, over = (*start[:2], top, start[3]), (*end[:2], top, end[3])
        legs = [(start, up), (up, over), (over, end)]
    else:
        if horizontal > limits.low_move_max_mm and min(start[2], end[2]) < limits.travel_z_mm:
            raise _refuse("z", min(start[2], end[2]), "travel_z_mm",
                          f"a {horizontal:.0f} mm move across the table at z = {min(start[2], end[2]):.1f} mm "
                          f"is below the safe travel height {limits.travel_z_mm:.1f} mm; "
                          f"move up first or use the jump mode")
        legs = [(start, end)]
    points = []
    for a, b in legs:
        if mode == "movj" and a is start and b is end:
            points.extend(_joint_samples(a, b, limits.path_step_mm))
        else:
            points.extend(_sample_line(a, b, limits.path_step_mm))
    _check_points(points, limits)
    return target


def _check_points(points, limits: SafetyLimits) -> None:
    """Every sampled point must pass, except a leading run that fails: the arm may start
    outside the limits (moved by hand, after homing) and is allowed to move back in."""
    inside = False
    for point in points:
        try:
            check_target(*point, limits=limits)
            inside = True
        except Unreachable:
            if inside:
                raise


def _joint_samples(a, b, step_mm: float):
    try:
        ja = kin.inverse(*a).as_tuple()
    except kin.NoSolution:
        return list(_sample_line(a, b, step_mm))  # start unknown to the model: check the chord
    jb = kin.inverse(*b).as_tuple()
    steps = max(1, math.ceil(math.dist(a[:3], b[:3]) / step_mm))
    return [kin.forward(*(p + (q - p) * i / steps for p, q in zip(ja, jb))) for i in range(steps + 1)]


def check_speed(speed_mm_s: float, accel_mm_s2: float, limits: SafetyLimits = DEFAULT_LIMITS) -> tuple[float, float]:
    if not (math.isfinite(speed_mm_s) and 0 < speed_mm_s <= limits.max_speed_mm_s):
        raise _refuse("speed", speed_mm_s, "max_speed_mm_s",
                      f"speed {speed_mm_s} mm/s must be in (0, {limits.max_speed_mm_s:.0f}] mm/s")
    if not (math.isfinite(accel_mm_s2) and 0 < accel_mm_s2 <= limits.max_accel_mm_s2):
        raise _refuse("acceleration", accel_mm_s2, "max_accel_mm_s2",
                      f"acceleration {accel_mm_s2} mm/s^2 must be in (0, {limits.max_accel_mm_s2:.0f}] mm/s^2")
    return float(speed_mm_s), float(accel_mm_s2)


def motion_time_s(distance_mm: float, speed_mm_s: float, accel_mm_s2: float) -> float:
    """Time of a trapezoidal (or triangular) velocity profile over a distance."""
    if distance_mm <= 0:
        return 0.0
    ramp = speed_mm_s**2 / accel_mm_s2  # distance to speed up and slow down
    if distance_mm <= ramp:
        return 2.0 * math.sqrt(distance_mm / accel_mm_s2)
    return distance_mm / speed_mm_s + speed_mm_s / accel_mm_s2
