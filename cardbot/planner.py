"""Pick-and-place planning: a card on the table and a target spot -> checked arm waypoints.

Pure (no I/O). Input is in the table frame (mm, the view the user sees); the plan is in the
arm frame. Before any waypoint is made, the request is checked in words a user understands:
the card is whole in view (not "cut"), the spot is inside the calibrated task area and not on
top of another card (unless stacking was asked for). Every waypoint and every move between
two of them then passes the arm's own safety checks (cardbot.arm.safety); a failure is turned
into a `Refusal` that names the spot, the limit and its value.

The motion: jump to travel height above the card, straight down onto it, suction on and a
short dwell, straight up, across at travel height (the wrist turning the card on the way),
straight down, release, straight up, pump off. The Dobot's r is the cup's absolute rotation
in the arm frame (r = j1 + j4), and a held card turns with it; the calibration's table -> arm
map is a rotation, so a counter-clockwise turn of r is the same turn of the card on the table.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .arm import kinematics as kin
from .arm.base import Unreachable
from .arm.safety import DEFAULT_LIMITS, SafetyLimits, check_path, check_target, in_polygon
from .calibration import Calibration
from .cards import SUIT_NAMES, UNKNOWN, parse_code
from .errors import CardbotError

SUCTION_STATES = ("off", "on", "release")
LABELS = ("above pick", "pick", "lift", "above place", "place", "release", "retreat")
_PICK_LABELS = frozenset(LABELS[:3])
_RANK_WORDS = {"A": "ace", "J": "jack", "Q": "queen", "K": "king"}


class Refusal(CardbotError):
    """The instruction cannot be carried out safely; `reason` says why in plain words."""

    exit_code = 2

    def __init__(self, reason: str, *, limit: str = "", value: float = float("nan")):
        super().__init__(reason)
        self.reason = reason
        self.limit = limit  # which check refused: a SafetyLimits field, "task_area", "stack", "cut", ...
        self.value = value  # the offending number (mm, deg) where there is one


@dataclass(frozen=True)
class TableCard:
    """A card as the planner sees it (from a detection mapped to the table)."""

    card: str  # "7h", "Qs", ... or "unknown"
    center_mm: tuple[float, float]  # table frame
    angle_deg: float  # counter-clockwise from upright, table frame
    flags: tuple[str, ...] = ()  # detector flags: "cut", "occluded", "unreadable"


@dataclass(frozen=True)
class PlanSettings:
    travel_height_mm: float = 40.0  # travel this far above the table (at least the limits' travel_z)
    card_thickness_mm: float = 0.3  # the cup touches the card's top face at table_z + this
    press_mm: float = 1.0  # push this far into the card so the cup seals
    grip_dwell_s: float = 0.3  # wait after suction on, before lifting
    release_dwell_s: float = 0.3  # wait after release, before lifting
    stack_margin_mm: float = 3.0  # footprints may overlap this much (detection noise) before it counts as "on top"


DEFAULT_SETTINGS = PlanSettings()


@dataclass(frozen=True)
class Waypoint:
    x_mm: float
    y_mm: float
    z_mm: float
    r_deg: float  # the cup's rotation (Dobot r)
    suction: str  # what the cup does on arrival: "off" | "on" | "release"
    label: str  # one of LABELS
    mode: str = "movl"  # how the arm gets here: "jump" | "movj" | "movl"
    dwell_s: float = 0.0  # wait after the suction change
    frame: str = "arm"

    def xyzr(self) -> tuple[float, float, float, float]:
        return (self.x_mm, self.y_mm, self.z_mm, self.r_deg)


@dataclass(frozen=True)
class Plan:
    waypoints: tuple[Waypoint, ...]
    card: str  # the card picked
    pick_mm: tuple[float, float]  # card centre, table frame
    place_mm: tuple[float, float]  # where its centre goes, table frame
    pick_angle_deg: float  # the card's angle now, table frame
    place_angle_deg: float  # its angle after the move, table frame
    rotation_deg: float  # the wrist turn that takes one to the other, in [-90, 90]
    stacked_on: tuple[str, ...] = ()  # cards it is put on top of (allow_stack)
    calibration: str = ""  # the calibration's name

    def waypoint(self, label: str) -> Waypoint:
        return next(w for w in self.waypoints if w.label == label)

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["waypoints"] = [dataclasses.asdict(w) for w in self.waypoints]
        return d

    @classmethod
    def from_json(cls, d: dict) -> "Plan":
        return cls(waypoints=tuple(Waypoint(**w) for w in d["waypoints"]), card=d["card"],
                   pick_mm=tuple(d["pick_mm"]), place_mm=tuple(d["place_mm"]),
                   pick_angle_deg=float(d["pick_angle_deg"]), place_angle_deg=float(d["place_angle_deg"]),
                   rotation_deg=float(d["rotation_deg"]), stacked_on=tuple(d.get("stacked_on", ())),
                   calibration=str(d.get("calibration", "")))


@dataclass(frozen=True)
class PlanRow:
    """One waypoint in all three frames, for printing a dry run."""

    label: str
    px: tuple[float, float]  # raw image px
    table_mm: tuple[float, float]
    arm_mm: tuple[float, float, float]
    r_deg: float
    suction: str
    mode: str

    def text(self) -> str:
        return (f"{self.label:<11} px ({self.px[0]:7.1f}, {self.px[1]:7.1f})  "
                f"table ({self.table_mm[0]:7.1f}, {self.table_mm[1]:7.1f}) mm  "
                f"arm ({self.arm_mm[0]:6.1f}, {self.arm_mm[1]:6.1f}, {self.arm_mm[2]:6.1f}) mm  "
                f"r {self.r_deg:6.1f} deg  {self.mode:<4} suction {self.suction}")


def card_name(code: str) -> str:
    """"7h" -> "7 of hearts", "Qs" -> "queen of spades"; anything else -> "the unreadable card"."""
    if code == UNKNOWN:
        return "unreadable card"
    try:
        c = parse_code(code)
    except ValueError:
        return f"card {code!r}"
    return f"{_RANK_WORDS.get(c.rank, c.rank)} of {SUIT_NAMES[c.suit]}"


def table_card(detection, calibration: Calibration) -> TableCard:
    """A detection (cardbot.vision.detector.Detection: card, center_px, corners_px TL TR BR BL,
    flags) on the table. Centre and angle are measured through the calibration (the diagonals'
    crossing maps to the centre under a homography), whatever frame the detector reported."""
    center_mm = calibration.px_to_table(np.asarray([detection.center_px], dtype=np.float64))[0]  # (2,)
    tl, tr, br, bl = calibration.px_to_table(np.asarray(detection.corners_px, dtype=np.float64))  # (4, 2)
    up = (tl + tr) / 2 - (bl + br) / 2  # the card's own up direction on the table
    angle = _half_turn(math.degrees(math.atan2(-up[0], up[1])))  # 0 = upright, counter-clockwise positive
    return TableCard(str(detection.card), (float(center_mm[0]), float(center_mm[1])), angle,
                     tuple(detection.flags))


def placement_error(plan: Plan, after: TableCard) -> tuple[float, float]:
    """(distance mm, angle deg in [-90, 90]) of where the card ended from where it was meant to go."""
    distance = math.dist(after.center_mm, plan.place_mm)
    return distance, _half_turn(after.angle_deg - plan.place_angle_deg)


def limits_for(calibration: Calibration, limits: SafetyLimits = DEFAULT_LIMITS) -> SafetyLimits:
    """The limits with the calibration's task area (mapped to the arm frame) when they have none.
    Build the arm with these too, so the backend checks the same area as the planner."""
    if limits.task_area_mm is not None:
        return limits
    area_arm = calibration.table_to_arm_mm(np.asarray(calibration.task_area_mm, dtype=np.float64))  # (K, 2)
    return dataclasses.replace(limits, task_area_mm=tuple((float(x), float(y)) for x, y in area_arm))


def plan_pick_place(pick: TableCard, target_mm: tuple[float, float], calibration: Calibration, *,
                    angle_deg: float | None = None, others: Sequence[TableCard] = (), allow_stack: bool = False,
                    limits: SafetyLimits = DEFAULT_LIMITS, settings: PlanSettings = DEFAULT_SETTINGS,
                    start_pose: tuple[float, float, float, float] | None = None) -> Plan:
    """A checked plan moving `pick` so its centre lands on `target_mm` (table) at `angle_deg`
    (table; None keeps the card's angle). `others` are the other cards on the table. With
    `start_pose` (the arm's x, y, z mm, r deg now) the first move is checked from there too.
    Raises Refusal saying why when the move cannot be done safely."""
    name = card_name(pick.card)
    values = (*pick.center_mm, pick.angle_deg, *target_mm) + (() if angle_deg is None else (angle_deg,))
    if not all(math.isfinite(float(v)) for v in values):
        raise Refusal(f"the pick or place has a coordinate that is not a number ({values})", limit="finite")
    if "cut" in pick.flags:
        raise Refusal(f"the {name} runs off the edge of the camera's view, so I cannot see where it really is; "
                      "move it fully into view first", limit="cut")
    limits = limits_for(calibration, limits)
    pick_mm = (float(pick.center_mm[0]), float(pick.center_mm[1]))
    place_mm = (float(target_mm[0]), float(target_mm[1]))
    area = calibration.task_area_mm
    if not in_polygon(*pick_mm, area):
        raise Refusal(f"the {name} lies outside the task area: its centre ({pick_mm[0]:.0f}, {pick_mm[1]:.0f}) "
                      f"table mm is {_outside_by(pick_mm, area):.0f} mm beyond its edge", limit="task_area")
    if not in_polygon(*place_mm, area):
        raise Refusal(f"that spot is outside the task area: ({place_mm[0]:.0f}, {place_mm[1]:.0f}) table mm is "
                      f"{_outside_by(place_mm, area):.0f} mm beyond its edge", limit="task_area",
                      value=_outside_by(place_mm, area))

    rotation = 0.0 if angle_deg is None else _half_turn(float(angle_deg) - float(pick.angle_deg))
    final_angle = float(pick.angle_deg) + rotation
    under = _cards_under(place_mm, final_angle, calibration.card_size_mm, pick, others, settings.stack_margin_mm)
    if under and not allow_stack:
        raise Refusal(f"that spot is on top of the {card_name(under[0].card)}; pick a free spot, or ask to put "
                      "it on top", limit="stack")

    pick_arm, place_arm = calibration.table_to_arm_mm(np.array([pick_mm, place_mm]))  # (2, 2)
    travel_z = max(calibration.table_z_mm + settings.travel_height_mm, limits.travel_z_mm)
    grip_z = calibration.table_z_mm + settings.card_thickness_mm - settings.press_mm
    place_z = grip_z + settings.card_thickness_mm * len(under)  # on a stack, one card higher per card under it
    # The cup's rotation is free at the pick (the cup is round); choose it so the wrist (j4 = r - j1)
    # is as far from its limits at the pick as at the place.
    j1_pick = math.degrees(math.atan2(pick_arm[1], pick_arm[0]))
    j1_place = math.degrees(math.atan2(place_arm[1], place_arm[0]))
    r_pick = 0.5 * (j1_pick + j1_place - rotation)
    r_place = r_pick + rotation
    (px, py), (tx, ty) = (float(v) for v in pick_arm), (float(v) for v in place_arm)
    waypoints = (
        Waypoint(px, py, travel_z, r_pick, "off", "above pick", mode="jump"),
        Waypoint(px, py, grip_z, r_pick, "on", "pick", dwell_s=settings.grip_dwell_s),
        Waypoint(px, py, travel_z, r_pick, "on", "lift"),
        Waypoint(tx, ty, travel_z, r_place, "on", "above place", mode="movj"),
        Waypoint(tx, ty, place_z, r_place, "on", "place"),
        Waypoint(tx, ty, place_z, r_place, "release", "release", dwell_s=settings.release_dwell_s),
        Waypoint(tx, ty, travel_z, r_place, "off", "retreat"),
    )
    plan = Plan(waypoints=waypoints, card=pick.card, pick_mm=pick_mm, place_mm=place_mm,
                pick_angle_deg=float(pick.angle_deg), place_angle_deg=final_angle, rotation_deg=rotation,
                stacked_on=tuple(c.card for c in under), calibration=calibration.name)
    check_plan(plan, limits, start_pose=start_pose)
    return plan


def check_plan(plan: Plan, limits: SafetyLimits, start_pose: tuple[float, float, float, float] | None = None) -> Plan:
    """Every waypoint and every move between consecutive ones passes the safety checks, or Refusal."""
    previous = None
    for w in plan.waypoints:
        if w.suction not in SUCTION_STATES or w.mode not in ("jump", "movj", "movl") or w.frame != "arm":
            raise Refusal(f"the plan's waypoint {w.label!r} is malformed (suction {w.suction!r}, mode {w.mode!r}, "
                          f"frame {w.frame!r}); plan the move again", limit="plan")
        subject = _subject(plan, w.label)
        try:
            check_target(*w.xyzr(), limits=limits)
        except Unreachable as e:
            raise _reword(e, subject, w, limits) from None
        start = previous.xyzr() if previous is not None else start_pose
        if start is not None:
            top = max(limits.travel_z_mm, start[2], w.z_mm) if w.mode == "jump" else None
            try:
                check_path(start, w.xyzr(), w.mode, limits, jump_top_z_mm=top)
            except Unreachable as e:
                what = f"the move to {subject}" if previous is None else f"the move from {previous.label} to {w.label}"
                raise _reword(e, what, None, limits) from None
        previous = w
    return plan


def plan_to_rows(plan: Plan, calibration: Calibration) -> list[PlanRow]:
    """Each waypoint in image px, table mm and arm mm (for a dry run's printout)."""
    arm_xy = np.array([[w.x_mm, w.y_mm] for w in plan.waypoints], dtype=np.float64)  # (N, 2)
    table = calibration.arm_to_table_mm(arm_xy)  # (N, 2)
    px = calibration.table_to_px(table)  # (N, 2)
    return [PlanRow(w.label, (float(p[0]), float(p[1])), (float(t[0]), float(t[1])), (w.x_mm, w.y_mm, w.z_mm),
                    w.r_deg, w.suction, w.mode) for w, t, p in zip(plan.waypoints, table, px)]


# ---- helpers ----

def _half_turn(delta_deg: float) -> float:
    """A turn in [-90, 90] deg equivalent to delta for a card (a card turned by 180 deg looks the same)."""
    d = (delta_deg + 90.0) % 180.0 - 90.0
    return 90.0 if d == -90.0 and delta_deg > 0 else d


def _subject(plan: Plan, label: str) -> str:
    return f"the {card_name(plan.card)}" if label in _PICK_LABELS else "that spot"


def _outside_by(point: tuple[float, float], polygon) -> float:
    """Distance (mm) from a point to the nearest edge of a polygon."""
    p = np.asarray(point, dtype=np.float64)
    best = math.inf
    for a, b in zip(polygon, polygon[1:] + polygon[:1]):
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        t = float(np.clip((p - a) @ (b - a) / max(float((b - a) @ (b - a)), 1e-12), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(p - (a + t * (b - a)))))
    return best


def _rectangle(center_mm, angle_deg: float, size_mm, inset_mm: float) -> np.ndarray:
    """(4, 2) corners of a card footprint on the table, shrunk by inset_mm on every side."""
    half_w, half_h = max(size_mm[0] / 2 - inset_mm, 0.0), max(size_mm[1] / 2 - inset_mm, 0.0)
    t = math.radians(angle_deg)
    axes = np.array([[math.cos(t), math.sin(t)], [-math.sin(t), math.cos(t)]])  # rows: card x, card y
    local = np.array([[-half_w, half_h], [half_w, half_h], [half_w, -half_h], [-half_w, -half_h]])
    return np.asarray(center_mm, dtype=np.float64) + local @ axes


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Two convex polygons overlap with positive area (separating axis test)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for nx, ny in np.stack([-edges[:, 1], edges[:, 0]], axis=1):
            pa, pb = a @ (nx, ny), b @ (nx, ny)
            if pa.max() <= pb.min() + 1e-9 or pb.max() <= pa.min() + 1e-9:
                return False
    return True


def _cards_under(place_mm, angle_deg, size_mm, pick: TableCard, others: Sequence[TableCard],
                 margin_mm: float) -> list[TableCard]:
    """The other cards the placed card would cover by more than the margin."""
    placed = _rectangle(place_mm, angle_deg, size_mm, margin_mm)
    return [c for c in others if c != pick
            and _overlap(placed, _rectangle(c.center_mm, c.angle_deg, size_mm, margin_mm))]


def _reword(e: Unreachable, subject: str, w: Waypoint | None, limits: SafetyLimits) -> Refusal:
    """An arm safety refusal in words for the user, naming the limit and the value."""
    limit, value = e.limit, e.value
    where = f"({w.x_mm:.0f}, {w.y_mm:.0f}) mm" if w is not None else "a point on the way"
    if limit == "radius_mm[1]":
        text = (f"{subject} is outside the arm's reach: {where} is {value:.0f} mm from the base, "
                f"the limit is {limits.radius_mm[1]:.0f} mm")
    elif limit == "radius_mm[0]":
        text = (f"{subject} is too close to the arm's base: {where} is {value:.0f} mm from the base, "
                f"the closest it can work is {limits.radius_mm[0]:.0f} mm")
    elif limit == "base_deg":
        text = (f"{subject} is too far round to the side of the arm: {where} is at {value:.0f} deg from straight "
                f"ahead, the limit is {limits.base_deg:.0f} deg either way")
    elif limit in ("z_mm[0]", "z_mm[1]"):
        text = (f"{subject} needs the cup at height {value:.1f} mm, outside the arm's range "
                f"[{limits.z_mm[0]:.0f}, {limits.z_mm[1]:.0f}] mm (is the calibration's table height right?)")
    elif limit == "inverse kinematics":
        detail = str(e).split("cannot be reached: ", 1)[-1].split(" (limit", 1)[0]
        lo, hi = abs(kin.L_FORE_MM - kin.L_REAR_MM), kin.L_REAR_MM + kin.L_FORE_MM
        text = (f"{subject} is outside the arm's reach: it cannot bend that far ({detail}; "
                f"the limit is {lo:.0f} to {hi:.0f} mm)")
    elif limit.startswith("joints."):
        joint = limit.split(".", 1)[1]
        low, high = getattr(limits.joints, joint)
        part = "wrist (turning the card)" if joint == "j4_deg" else f"joint {joint[:2]}"
        text = (f"{subject} is outside the arm's reach: the {part} would have to go to {value:.0f} deg, "
                f"the limit is {low:.0f} to {high:.0f} deg")
    elif limit == "task_area_mm":
        text = f"{subject} is outside the calibrated task area ({where} in the arm frame)"
    elif limit == "travel_z_mm":
        text = (f"{subject} would drag across the table below the safe travel height "
                f"{limits.travel_z_mm:.0f} mm")
    else:
        text = f"{subject} cannot be reached safely: {e}"
    return Refusal(text, limit=limit, value=value)
