"""The calibration walkthrough as steps, driven through a small Prompter (the CLI does the I/O).

    wt = Walkthrough(source, arm, prompter, WalkthroughOptions(name="desk"), helper=None)
    result = wt.calibrate()          # check, points, table height, fit (+ redo of bad points)
    report = wt.check(calibration)   # re-measure a few points against a saved calibration

Every answer is a typed line: Enter accepts the default; jog offsets are "x+5 y-2" (mm, arm
frame: x away from the base, y to the arm's left) or the arrow keys' escape sequences (1 mm per
press: up/down = +x/-x, left/right = +y/-y). A `helper` stands in for the person's hands in
simulation (it puts the card under the cup and says how far the cup is above the table).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Optional, Protocol

import numpy as np

from .arm.base import Arm, Unreachable
from .calibration import DEFAULT_MAX_RMS_MM, Calibration, CalibrationError, Sample, compute_calibration
from .calibration_card import find_card_centres
from .camera import Frame, FrameSource
from .geometry import DegenerateGeometry
from .intrinsics import Intrinsics

ARROWS = {"\x1b[A": (1.0, 0.0), "\x1b[B": (-1.0, 0.0), "\x1b[D": (0.0, 1.0), "\x1b[C": (0.0, -1.0)}
MIN_POINTS = 4
MAX_TRIES = 3  # measurements of one point before the walkthrough gives up


class Prompter(Protocol):
    def say(self, text: str) -> None: ...

    def ask(self, question: str, default: str = "") -> str:
        """One line typed by the user (without the newline); the default when they just press Enter."""

    def show(self, frame: Frame, marks_px: list[tuple[float, float]]) -> None:
        """Show the live view (with the detected centres marked)."""


class Helper(Protocol):
    """The simulated person: what their hands and eyes do (cardbot.sim.world.SimWorld fits)."""

    def place_card_under_cup(self, code: str = "Qs") -> object: ...

    def cup_touches_table(self, tolerance_mm: float = 0.5) -> bool: ...


@dataclass(frozen=True)
class WalkthroughOptions:
    name: str = "calibration"
    points: int = 6  # how many card positions (>= 4)
    area_arm_mm: tuple[float, float, float, float] = (175.0, -100.0, 275.0, 100.0)  # x0, y0, x1, y1 of the points
    table_z_mm: Optional[float] = None  # known table height (arm z); None = measure it with the cup
    hover_mm: float = 15.0  # cup height above the table while the card is placed
    hover_z_mm: float = -20.0  # cup height (arm z) over the points while the table height is unknown
    park_mm: tuple[float, float, float] = (250.0, 0.0, 30.0)  # where the arm waits while the camera looks
    redo_mm: float = 3.0  # a point this far off the fit is flagged for redo
    max_rms_mm: float = DEFAULT_MAX_RMS_MM
    card_size_mm: tuple[float, float] = (63.0, 88.0)
    card_gap_mm: float = 10.0
    card_code: str = "Qs"  # the card the simulated user places
    start_z_mm: float = 0.0  # where the table-height search starts (arm z)


@dataclass(frozen=True)
class PointRecord:
    target_arm_mm: tuple[float, float]  # where the point was planned
    sample: Sample  # the cup's pose and the card centre
    frame: Frame


@dataclass
class WalkthroughResult:
    calibration: Calibration
    records: list[PointRecord]
    background: Frame
    redone: list[int] = field(default_factory=list)  # 0-based points that were measured again


@dataclass(frozen=True)
class CheckPoint:
    arm_mm: tuple[float, float]  # where the cup was over the card
    predicted_arm_mm: tuple[float, float]  # where the calibration puts the detected centre
    error_mm: float


@dataclass(frozen=True)
class CheckReport:
    points: tuple[CheckPoint, ...]
    rms_mm: float
    max_mm: float
    holds: bool
    limit_mm: float


class Skip(Exception):
    """The user chose to skip the current point."""


def default_points_arm(n: int, area: tuple[float, float, float, float]) -> list[tuple[float, float]]:
    """n points spread over the area (arm mm): a grid with as many columns as suits its shape, the
    last row centred when it is not full, so that no 3 of the first 4 lie on a line."""
    if n < MIN_POINTS:
        raise CalibrationError(f"--points {n}: need at least {MIN_POINTS} points for a homography")
    x0, y0, x1, y1 = area
    cols = min(max(2, int(round(math.sqrt(n * (y1 - y0) / max(x1 - x0, 1e-9))))), n // 2)  # two full rows
    rows = max(2, math.ceil(n / cols))
    pts = []
    for r in range(rows):
        in_row = min(cols, n - len(pts))
        x = x0 + (x1 - x0) * r / (rows - 1)
        for c in range(in_row):
            frac = (c + (cols - in_row) / 2) / (cols - 1)
            pts.append((x, y1 - (y1 - y0) * frac))  # left to right as seen from behind the arm
    return pts


def parse_jog(text: str) -> Optional[tuple[float, float, float]]:
    """A jog answer as (dx, dy, dz) mm, or None when the text is not a jog. Raises CalibrationError
    when it looks like a jog but is malformed."""
    t = text.strip()
    if not t:
        return None
    dx = dy = dz = 0.0
    rest = t
    for seq, (ax, ay) in ARROWS.items():
        k = rest.count(seq)
        dx, dy = dx + ax * k, dy + ay * k
        rest = rest.replace(seq, "")
    if rest == t and not re.match(r"^[xyz]\s*[+-]", t.lower()):
        return None
    for token in rest.lower().replace(",", " ").split():
        m = re.fullmatch(r"([xyz])([+-]\d+(?:\.\d*)?)", token)
        if not m:
            raise CalibrationError(f"cannot read the jog {token!r}; type offsets like 'x+5 y-2.5 z+1' (mm)")
        v = float(m.group(2))
        if abs(v) > 60:
            raise CalibrationError(f"jog {token!r} is more than 60 mm; move in smaller steps")
        if m.group(1) == "x":
            dx += v
        elif m.group(1) == "y":
            dy += v
        else:
            dz += v
    return dx, dy, dz


class Walkthrough:
    def __init__(self, source: FrameSource, arm: Arm, prompter: Prompter, options: WalkthroughOptions,
                 intrinsics: Optional[Intrinsics] = None, helper: Optional[Helper] = None):
        self.source, self.arm, self.ui, self.opt = source, arm, prompter, options
        self.intrinsics, self.helper = intrinsics, helper
        self.background: Optional[Frame] = None
        self.table_z_mm: Optional[float] = options.table_z_mm

    # ---- step 1: camera, arm, empty table ----
    def start(self) -> Frame:
        frame = self.source.read()
        self.ui.say(f"camera {self.source.spec}: {frame.size_px[0]}x{frame.size_px[1]} px"
                    + (", lens correction on" if self.intrinsics is not None else ", no lens correction"))
        if self.intrinsics is not None and tuple(self.intrinsics.frame_size_px) != frame.size_px:
            raise CalibrationError(f"the camera intrinsics are for {self.intrinsics.frame_size_px} frames, the camera "
                                   f"gives {frame.size_px}; run `cardbot calibrate camera` at this size")
        self.arm.connect()
        self.ui.say(f"arm {self.arm.name}: connected; homing")
        self.arm.home()
        self._park()
        self.ui.show(frame, [])
        self.ui.ask("Clear the task area (no cards on it, nothing moving), then press Enter", "")
        self.background = self.source.read()
        found = self._find(self.background, None)
        if found.cards:
            self.ui.say(f"note: the empty table looks card-like in {len(found.cards)} place(s); "
                        "that is fine as long as nothing there moves")
        return self.background

    def _park(self) -> None:
        x, y, z = self.opt.park_mm
        self.arm.move_to(x, y, z, mode="jump")

    def _hover_z(self) -> float:
        return self.table_z_mm + self.opt.hover_mm if self.table_z_mm is not None else self.opt.hover_z_mm

    # ---- step 2: one point ----
    def measure_point(self, label: str, target_arm_mm: tuple[float, float]) -> PointRecord:
        """Move over the point, let the user place (or jog onto) the card, park, find the card."""
        for attempt in range(1, MAX_TRIES + 1):
            self.arm.move_to(target_arm_mm[0], target_arm_mm[1], self._hover_z(), mode="jump")
            if self.helper is not None:
                self.helper.place_card_under_cup(self.opt.card_code)
            self._jog_loop(f"{label}: place one card centred under the cup, then press Enter "
                           "(or jog the cup onto a card's centre: arrows or 'x+5 y-2' mm; 's' skips)")
            pose = self.arm.pose()
            self._park()
            frame = self.source.read()
            found = self._find(frame, self.background.image_bgr if self.background else None)
            self.ui.show(frame, [c.center_px for c in found.cards])
            if len(found.cards) == 1 and found.others == 0:
                c = found.cards[0]
                self.ui.say(f"{label}: card centre at ({c.center_px[0]:.1f}, {c.center_px[1]:.1f}) px, "
                            f"cup at ({pose.x_mm:.1f}, {pose.y_mm:.1f}) mm")
                return PointRecord(target_arm_mm, Sample(c.center_px, (pose.x_mm, pose.y_mm, pose.z_mm)), frame)
            if not found.cards and not found.others:
                why = ("no card found: is the card on the table and in view? (on a very bright table, "
                       "lower the camera's exposure)")
            elif not found.cards:
                why = f"no whole card found, only {found.others} other change(s): keep hands and the arm out of view"
            else:
                why = f"{found.describe()} found: leave exactly one card on the table, fully in view"
            if attempt == MAX_TRIES:
                raise CalibrationError(f"{label}: {why} ({MAX_TRIES} tries); fix the scene and run the walkthrough again")
            answer = self.ui.ask(f"{label}: {why}. [r]edo this point or [s]kip it?", "r").strip().lower()
            if answer.startswith("s"):
                raise Skip()
        raise CalibrationError(f"{label}: no card measured")  # not reached: the loop returns or raises

    def _jog_loop(self, question: str) -> None:
        while True:
            answer = self.ui.ask(question, "")
            if answer.strip().lower() in ("s", "skip"):
                self._park()
                raise Skip()
            try:
                jog = parse_jog(answer)
            except CalibrationError as e:
                self.ui.say(str(e))
                continue
            if jog is None:
                if answer.strip():
                    self.ui.say(f"not understood: {answer.strip()!r}; press Enter when the card is centred")
                    continue
                return
            self._jog(*jog)

    def _jog(self, dx: float, dy: float, dz: float) -> None:
        here = self.arm.pose()
        x, y, z = here.x_mm + dx, here.y_mm + dy, here.z_mm + dz
        far = math.hypot(dx, dy) > 14.0  # long moves low over the table go up and over
        try:
            self.arm.move_to(x, y, z, mode="jump" if far else "movl")
        except Unreachable as e:
            self.ui.say(f"cannot jog there: {e}")
            return
        self.ui.say(f"cup at ({x:.1f}, {y:.1f}, {z:.1f}) mm")

    def _find(self, frame: Frame, background: Optional[np.ndarray]):
        intr = self.intrinsics
        return find_card_centres(frame.image_bgr, background, intr.undistort_px if intr else None,
                                 intr.distort_px if intr else None)

    # ---- step 3: table height ----
    def measure_table_height(self, over_arm_mm: tuple[float, float]) -> float:
        """Lower the cup over the card at over_arm_mm until the user says it touches."""
        self.arm.move_to(over_arm_mm[0], over_arm_mm[1], self.opt.start_z_mm, mode="jump")
        step = 5.0
        while True:
            z = self.arm.pose().z_mm
            default = self._sim_table_answer(z, step)
            answer = self.ui.ask(f"table height: the cup is at z = {z:.1f} mm. Enter = down {step:g} mm, "
                                 "a number = down that many mm (negative: up), 'f' = finer steps, "
                                 "'t' = it touches the card now", default).strip().lower()
            if answer == "t":
                self.table_z_mm = z
                self.ui.say(f"table height: z = {z:.1f} mm (arm frame)")
                self.arm.move_to(over_arm_mm[0], over_arm_mm[1], z + self.opt.hover_mm, mode="movl")
                return z
            if answer == "f":
                step = max(step / 5.0, 0.2)
                continue
            try:
                dz = -float(answer) if answer else -step
            except ValueError:
                self.ui.say(f"not understood: {answer!r}")
                continue
            self._jog(0.0, 0.0, dz)

    def _sim_table_answer(self, z: float, step: float) -> str:
        """What the simulated person answers (the default with --yes); "" for a real person."""
        if self.helper is None:
            return ""
        if self.helper.cup_touches_table(tolerance_mm=0.3):
            return "t"
        if step > 0.25 and self.helper.cup_touches_table(tolerance_mm=step + 0.3):
            return "f"  # the next step would go through the card: step more finely
        return ""

    # ---- step 4: fit, flag, redo ----
    def fit(self, records: list[PointRecord]) -> Calibration:
        if self.table_z_mm is None:
            raise CalibrationError("the table height is unknown; measure it or pass --table-z")
        return compute_calibration([r.sample for r in records], name=self.opt.name, camera=self.source.spec,
                                   frame_size_px=records[0].frame.size_px, table_z_mm=self.table_z_mm,
                                   card_size_mm=self.opt.card_size_mm, card_gap_mm=self.opt.card_gap_mm,
                                   intrinsics=self.intrinsics)

    def report(self, cal: Calibration) -> None:
        for i, r in enumerate(cal.residuals_mm):
            flag = "  <- left out" if i in cal.excluded else ("  <- off" if r > self.opt.redo_mm else "")
            self.ui.say(f"  point {i + 1}: residual {r:.2f} mm{flag}")
        self.ui.say(f"RMS {cal.rms_mm:.2f} mm over {len(cal.residuals_mm) - len(cal.excluded)} point(s)")

    def calibrate(self) -> WalkthroughResult:
        self.start()
        targets = default_points_arm(self.opt.points, self.opt.area_arm_mm)
        records: list[PointRecord] = []
        for i, target in enumerate(targets):
            try:
                records.append(self.measure_point(f"point {i + 1}/{len(targets)}", target))
            except Skip:
                self.ui.say(f"point {i + 1} skipped")
        if len(records) < MIN_POINTS:
            raise CalibrationError(f"only {len(records)} point(s) measured; need {MIN_POINTS}: run the walkthrough again")
        if self.table_z_mm is None:
            self.measure_table_height(tuple(records[-1].sample.arm_mm[:2]))
            self._park()
        redone: list[int] = []
        while True:
            try:
                cal = self.fit(records)
            except DegenerateGeometry as e:
                raise CalibrationError(f"the points cannot give a calibration ({e})") from None
            self.report(cal)
            bad = [i for i, r in enumerate(cal.residuals_mm) if i in cal.excluded or r > self.opt.redo_mm]
            if not bad:
                break
            worst = max(bad, key=lambda i: cal.residuals_mm[i])
            group = sorted(set(cal.suspects) | {worst}) if worst in cal.excluded else [worst]
            names = ", ".join(str(i + 1) for i in group)
            again = any(i in redone for i in group)
            default = "r" if not again else ("d" if len(records) > MIN_POINTS else "k")
            if len(group) > 1:
                question = (f"one of points {names} is about {cal.residuals_mm[worst]:.1f} mm off (the fit cannot tell "
                            f"which; point {worst + 1} is the likeliest): [r]edo them, [d]rop point {worst + 1}, "
                            "or [k]eep the result as it is?")
            else:
                question = (f"point {worst + 1} is {cal.residuals_mm[worst]:.1f} mm off the others' fit: "
                            "[r]edo it, [d]rop it, or [k]eep the result as it is?")
            answer = self.ui.ask(question, default).strip().lower()
            if answer.startswith("r"):
                for i in group:
                    redone.append(i)
                    try:
                        records[i] = self.measure_point(f"point {i + 1} (redo)", records[i].target_arm_mm)
                    except Skip:
                        self.ui.say(f"point {i + 1}: redo skipped; keeping the first measurement")
            elif answer.startswith("d") and len(records) > MIN_POINTS:
                records.pop(worst)
            else:
                break
        return WalkthroughResult(cal, records, self.background, redone)

    # ---- --check ----
    def check(self, cal: Calibration, n_points: int = 3, limit_mm: Optional[float] = None) -> CheckReport:
        """Re-measure points inside the calibration's task area; it holds when their RMS is within the limit."""
        limit = self.opt.max_rms_mm if limit_mm is None else limit_mm
        self.table_z_mm = cal.table_z_mm if self.table_z_mm is None else self.table_z_mm
        self.start()
        area = np.array(cal.task_area_mm)  # (4, 2) table mm
        centre = area.mean(axis=0)
        inner = centre + 0.5 * (area - centre)  # halfway to the corners: well inside
        table_pts = [centre, inner[0], inner[2], inner[1], inner[3]][:max(1, n_points)]
        points = []
        for k, p in enumerate(table_pts):
            target = cal.table_to_arm_mm([p])[0]
            try:
                rec = self.measure_point(f"check {k + 1}/{len(table_pts)}", (float(target[0]), float(target[1])))
            except Skip:
                continue
            pred = cal.px_to_arm_mm([rec.sample.center_px])[0]
            err = float(math.dist(pred, rec.sample.arm_mm[:2]))
            self.ui.say(f"  check {k + 1}: {err:.2f} mm")
            points.append(CheckPoint(tuple(rec.sample.arm_mm[:2]), (float(pred[0]), float(pred[1])), err))
        if not points:
            raise CalibrationError("no check point was measured; nothing to compare")
        errs = np.array([p.error_mm for p in points])
        rms, worst = float(np.sqrt(np.mean(errs ** 2))), float(errs.max())
        return CheckReport(tuple(points), rms, worst, bool(rms <= limit and worst <= 2 * limit), limit)
