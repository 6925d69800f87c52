"""The assistant: one instruction through the whole chain, one method per stage.

    with Assistant(AssistantConfig.from_settings(settings)) as bot:   # open(): camera, model, arm
        result = bot.say("move the 7 one space left of the 3", confirm=ask_user)

capture -> detect -> read (words) -> predict (Lang-UNet) -> interpret (pick, place) -> plan ->
execute (dry-run prints only) -> verify (capture again, find the card, error in mm). Every stage
returns a frozen value; a refusal at any stage ends the chain with a SayResult whose `refusal`
says why in plain words. No prompts here: the CLI passes `confirm(plan) -> bool`.

With the simulated arm and the virtual tabletop, both run in one SimWorld, so the card really
moves in the rendered frames and verify re-detects it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from . import interpret as ip
from .calibration import Calibration, CalibrationError, resolve_calibration
from .camera import Frame, parse_sim_seed
from .errors import BadInput, CardbotError
from .model.runtime import head_names
from .paths import weights_dir
from .planner import Plan, PlanRow, Refusal, card_name, limits_for, placement_error, plan_pick_place, plan_to_rows, \
    table_card


def default_weights_path() -> Path:
    """The shipped weights: the cards-trained model once it exists, else the Blocks model."""
    cards = weights_dir() / "cardbot-lang-unet.pt"
    return cards if cards.is_file() else weights_dir() / "blocks-lang-unet.pt"


@dataclass(frozen=True)
class AssistantConfig:
    camera: str = "sim"  # frame source spec
    arm: str = "dry-run"  # dobot | sim | dry-run
    port: str = ""  # serial port of a real Dobot
    weights: str = ""  # "" = default_weights_path()
    calibration: str = ""  # "" = resolve_calibration's choice
    frame_size_px: tuple[int, int] = (1280, 720)
    arm_from_default: bool = True  # the arm was not configured (dry-run by default: say so)
    min_pick_mass: float = ip.MIN_PICK_MASS
    min_place_confidence: float = ip.MIN_ANCHOR_END_CONFIDENCE  # an anchor end's probability, below it: refuse
    sim_time_scale: float = 50.0  # simulated arm speed-up
    align_place: bool = True  # snap the model's place to the cards' layout when it is close (interpret.align_place)
    card_size_mm: tuple[float, float] = (63.0, 88.0)
    min_confidence: float = 0.6  # the detector's: below it a card reads as unknown
    thorough_search: bool = False  # the detector's thorough search (Settings.thorough_for: with the finder network it finds no more)

    @classmethod
    def from_settings(cls, settings) -> "AssistantConfig":
        return cls(camera=settings.camera, arm=settings.arm, port=settings.port, weights=settings.weights,
                   calibration=settings.calibration,
                   frame_size_px=(settings.frame_width_px, settings.frame_height_px),
                   arm_from_default=settings.sources.get("arm", "default") == "default",
                   card_size_mm=(settings.card_width_mm, settings.card_height_mm),
                   min_confidence=settings.min_confidence, thorough_search=settings.thorough_for(True))

    @property
    def weights_path(self) -> Path:
        return Path(self.weights).expanduser() if self.weights else default_weights_path()


@dataclass(frozen=True)
class Reading:
    """The instruction as the model will see it."""
    text: str  # as typed (whitespace tidied)
    read_as: str  # after card words became model words ("card 7" -> "block 7") and typos were repaired
    tokens: tuple[str, ...]
    unknown: tuple[str, ...]  # words the model does not know (read as <unk>)
    repaired: tuple[tuple[str, str], ...] = ()  # (typed, read as): typos one edit from a known word


@dataclass(frozen=True)
class ModelOutput:
    start_board: tuple[float, float]
    end_board: tuple[float, float]
    attention: np.ndarray  # (heads, T)
    heat_start: np.ndarray  # (H, W), row 0 = top
    heat_end: np.ndarray  # (H, W)
    positions_board: np.ndarray  # (N, 2): the cards as the model saw them
    end_mass: float | None = None  # the anchor end's probability, when the model placed by its anchor end
    head_names: tuple[str, ...] = ()  # what each attention head is for (model.runtime.head_names)
    end_on_table: bool = False  # that anchor end is a place on the table ("the top left corner")


@dataclass(frozen=True)
class Pick:
    card: str
    center_px: tuple[float, float]
    center_mm: tuple[float, float]
    mass: float  # share of the start map on the card
    index: int  # into the detections

    def to_json(self) -> dict:
        return {"card": self.card, "center_px": [round(v, 2) for v in self.center_px],
                "center_mm": [round(v, 2) for v in self.center_mm], "mass": round(self.mass, 4)}


@dataclass(frozen=True)
class Place:
    target_board: tuple[float, float]
    target_mm: tuple[float, float]
    target_px: tuple[float, float]
    mass: float
    aligned_mm: float = 0.0  # how far the model's own point was from the layout spot used (0: not aligned)
    by_anchor: bool = False  # the model's anchor end (cards' positions plus a step), not its end map, placed it
    on_table: bool = False  # a place on the table ("the middle", "the top left corner"), put in the task area

    def to_json(self) -> dict:
        return {"target_board": [round(v, 4) for v in self.target_board],
                "target_mm": [round(v, 2) for v in self.target_mm],
                "target_px": [round(v, 2) for v in self.target_px], "mass": round(self.mass, 4),
                "aligned_mm": round(self.aligned_mm, 2), "by_anchor": self.by_anchor, "on_table": self.on_table}


@dataclass(frozen=True)
class Verification:
    found: bool  # the card was seen again after the move
    center_mm: Optional[tuple[float, float]]
    error_mm: Optional[float]  # distance from the intended place
    angle_error_deg: Optional[float]
    note: str


@dataclass(frozen=True)
class SayResult:
    instruction: str
    reading: Optional[Reading]
    detections: tuple  # Detection, centre_mm through the calibration
    pick: Optional[Pick]
    place: Optional[Place]
    refusal: Optional[str]
    plan: Optional[Plan]
    rows: tuple[PlanRow, ...]
    result: dict  # what was done: {"mode": "dry-run"|"sim"|"dobot", "moved": bool, ...}
    verification: Optional[Verification]
    warnings: tuple[str, ...]
    notes: tuple[str, ...]  # which calibration, weights, arm mode
    timings_ms: dict
    model: Optional[ModelOutput] = field(default=None, repr=False)
    frame: Optional[Frame] = field(default=None, repr=False)
    refusal_kind: Optional[str] = None  # the check that refused, in a word: "pick_unsure", "plan:task_area", ...

    @property
    def ok(self) -> bool:
        return self.refusal is None and self.result.get("ok", True)

    def to_json(self) -> dict:
        result = dict(self.result)
        if self.verification is not None:
            result["verification"] = dataclasses.asdict(self.verification)
        return {
            "instruction": self.instruction,
            "read_as": self.reading.read_as if self.reading else None,
            "tokens": list(self.reading.tokens) if self.reading else [],
            "unknown_words": list(self.reading.unknown) if self.reading else [],
            "repaired_words": [list(p) for p in self.reading.repaired] if self.reading else [],
            "detections": [d.to_json() for d in self.detections],
            "pick": self.pick.to_json() if self.pick else None,
            "place": self.place.to_json() if self.place else None,
            "refusal": self.refusal,
            "refusal_kind": self.refusal_kind,
            "plan": [dataclasses.asdict(w) for w in self.plan.waypoints] if self.plan else [],
            "result": result,
            "warnings": list(self.warnings),
            "timings_ms": {k: round(v, 2) for k, v in self.timings_ms.items()},
        }


class _Refused(Exception):
    """Internal: a stage refused; carries the reason to say()."""


class Assistant:
    """The pipeline. Construction does no I/O; `open()` (or `with`) opens camera, model and arm."""

    def __init__(self, config: AssistantConfig):
        self.config = config
        self.source = None
        self.world = None  # SimWorld when the sim arm works on the virtual tabletop
        self.calibration: Optional[Calibration] = None
        self.loaded = None
        self.encoding: Optional[ip.IdentityEncoding] = None
        self.arm = None
        self.notes: list[str] = []

    # ---- opening ----
    def open(self) -> "Assistant":
        """Load weights and calibration first (they fail fast, nothing moved), then camera and arm."""
        from .camera import open_source

        self._load_weights()
        self.notes.append(f"weights: {self.config.weights_path}")
        seed = parse_sim_seed(self.config.camera)
        w, h = self.config.frame_size_px
        if self.config.arm == "sim" and seed is not None:
            self.world = _sim_world(seed, w, h, self.config.sim_time_scale)
            self.source = self.world.source
        else:
            self.source = open_source(self.config.camera, w, h)
        self.calibration, note = _calibration(self.config, self.source, self.world)
        self.notes.append(note)
        if seed is not None:
            from .sim.tabletop import reachable_deal

            self.source.scene = reachable_deal(seed, self.calibration, self.source.camera)
            self.notes.append(f"table: the virtual tabletop's deal {seed}, inside the arm's task area "
                              f"(another deal: --camera sim:N)")
        self.arm = self._make_arm()
        return self

    def open_offline(self, calibration: Calibration, source) -> "Assistant":
        """Model and arm with a given calibration and frame source (no camera is opened): for
        re-running logged frames, as `cardbot replay` does. Weights fail fast, as in open()."""
        self._load_weights()
        self.notes.append(f"weights: {self.config.weights_path}")
        self.calibration, self.source = calibration, source
        self.notes.append(f"calibration: {calibration.summary()}")
        self.arm = self._make_arm()
        return self

    def _load_weights(self) -> None:
        """The model, on numpy when it can run there (no torch import: a faster start), else torch."""
        from .model.runtime import NumpyModel, load_inference

        self.loaded = load_inference(self.config.weights_path)
        if not isinstance(self.loaded.model, NumpyModel):
            import torch

            # one instruction on two threads: on an AMD EPYC host (session 15) the ensemble's forward took 47-51 ms
            # on one and 35-38 ms on two; more threads than two start up for too little work
            torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
        self.encoding = ip.identity_encoding(self.loaded.meta, self.loaded.model.config.n_identities)

    def _make_arm(self):
        from .arm import make_arm

        limits = limits_for(self.calibration)
        if self.config.arm == "dry-run":
            why = "no arm configured, so this is a dry run" if self.config.arm_from_default else "dry run"
            self.notes.append(f"arm: {why}: the plan is printed and nothing moves (--arm sim|dobot to move)")
            return None
        if self.world is not None:
            self.notes.append("arm: simulated Dobot on the virtual tabletop (cards really move in the frames)")
            return self.world.arm
        if self.config.arm == "sim":
            self.notes.append("arm: simulated Dobot (the camera cannot see it move)")
        return make_arm(self.config.arm, port=self.config.port, limits=limits, time_scale=self.config.sim_time_scale) \
            if self.config.arm == "sim" else make_arm(self.config.arm, port=self.config.port, limits=limits)

    def close(self) -> None:
        if self.arm is not None and self.arm.connected:
            self.arm.disconnect()
        if self.source is not None:
            self.source.close()

    def __enter__(self) -> "Assistant":
        try:
            return self.open()
        except BaseException:
            self.close()
            raise

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- stages ----
    def capture(self) -> Frame:
        return self.source.read()

    def detect(self, frame: Frame) -> tuple:
        """Detections with centre_mm measured through the calibration in use."""
        from .vision.detector import detect

        # The calibration lets the detector use the known card size; it also fills centre_mm.
        return tuple(detect(frame.image_bgr, self.calibration.px_to_table, min_confidence=self.config.min_confidence,
                            card_size_mm=self.config.card_size_mm, thorough=self.config.thorough_search))

    def read(self, instruction: str) -> Reading:
        from .language import tokenize
        from .language.spelling import repair

        text = ip.check_instruction(instruction)
        vocab = self.loaded.vocab
        read_as = ip.adapt_instruction(text, self.encoding, vocab)
        tokens, repaired = repair([t.text for t in tokenize(read_as)], vocab)
        for typed, meant in dict(repaired).items():  # the tokeniser lower-cases: match any case
            read_as = re.sub(rf"(?<![A-Za-z]){typed}(?![A-Za-z])", meant, read_as, flags=re.IGNORECASE)
        unknown = tuple(w for w in tokens if w not in vocab)
        return Reading(text, read_as, tuple(tokens), unknown, tuple(repaired))

    def predict(self, reading: Reading, detections: tuple) -> ModelOutput:
        from .model.grid import SceneObject
        from .model.runtime import predict

        cal = self.calibration
        centers_mm = np.array([d.center_mm for d in detections], dtype=np.float64).reshape(-1, 2)  # (N, 2)
        positions = ip.board_positions(centers_mm, cal.pitch_mm)  # (N, 2)
        size = ip.card_size_board(cal.card_size_mm, cal.pitch_mm)
        objects = [SceneObject((float(x), float(y)), self.encoding.vector(d.card), size, d.card)
                   for d, (x, y) in zip(detections, positions)]
        p = predict(self.loaded, reading.read_as, objects)
        c = self.loaded.model.config
        return ModelOutput(p.start_board, p.end_board, p.attention, p.heat_start, p.heat_end, positions, p.end_mass,
                           head_names(c.heads, c.second_anchor), p.end_on_table)

    def interpret(self, out: ModelOutput, detections: tuple) -> tuple[Pick, Place]:
        grid = self.loaded.model.config.grid()
        codes = [d.card for d in detections]
        choice = ip.choose_pick(out.heat_start, grid, out.positions_board, codes, self.encoding,
                                self.config.min_pick_mass)
        det = detections[choice.index]
        pick = Pick(det.card, tuple(det.center_px), tuple(det.center_mm), choice.mass, choice.index)
        spot = ip.place_point(out.end_board, out.heat_end, grid, self.calibration.pitch_mm, mass=out.end_mass,
                              min_confidence=self.config.min_place_confidence)
        target_mm, aligned = spot.target_mm, 0.0
        if out.end_on_table:  # the board's corner is far past the arm's reach: the corner of the task area
            target_mm = ip.place_on_task_area(spot.target_board, self.calibration.task_area_mm)
        elif self.config.align_place and out.end_mass is None:  # the end map's point is a cell plus an offset;
            # the anchor end's is a card's own position plus whole or half pitches already: squaring it up could
            # only move it onto another card's spot ("3 spaces left of the 4" is no spot align_place offers)
            centers = np.array([d.center_mm for d in detections], dtype=np.float64).reshape(-1, 2)
            target_mm, aligned = ip.align_place(spot.target_mm, centers, choice.index, self.calibration.pitch_mm)
        board = tuple(float(v) for v in ip.board_positions(np.array([target_mm]), self.calibration.pitch_mm)[0])
        px = self.calibration.table_to_px(np.array([target_mm]))[0]
        return pick, Place(board, target_mm, (float(px[0]), float(px[1])), spot.mass, aligned,
                           by_anchor=out.end_mass is not None, on_table=out.end_on_table)

    def plan(self, pick: Pick, place: Place, detections: tuple, instruction: str) -> Plan:
        cal = self.calibration
        cards = [table_card(d, cal) for d in detections]
        start_pose = None
        if self.arm is not None and self.arm.connected:
            p = self.arm.pose()
            start_pose = (p.x_mm, p.y_mm, p.z_mm, p.r_deg)
        others = [c for i, c in enumerate(cards) if i != pick.index]
        return plan_pick_place(cards[pick.index], place.target_mm, cal, others=others,
                               allow_stack=ip.wants_stack(instruction), start_pose=start_pose)

    def cross_check(self, text: str, detections: tuple, out: ModelOutput):
        """What cardbot.data.cards_solver (rules, no learning) makes of the instruction on these cards:
        its pick (a second opinion shown to the user, never a replacement for the model's choice), or
        that the words fit several cards ("ambiguous": then cardbot refuses rather than guess)."""
        from .cards import UNKNOWN
        from .data.cards_solver import analyse
        from .data.scenes import PlacedCard

        cards = [PlacedCard(d.card, float(x), float(y))
                 for d, (x, y) in zip(detections, out.positions_board) if d.card != UNKNOWN]
        return analyse(text, cards)

    def connect_arm(self) -> None:
        """Connect and check the arm is ready (no alarm); ArmError otherwise, nothing moved."""
        from .arm.base import ArmAlarm

        if self.arm is None:
            return
        if not self.arm.connected:
            self.arm.connect()
        alarms = self.arm.alarms()
        if alarms:
            raise ArmAlarm(f"the arm is in alarm (codes {', '.join(str(a) for a in sorted(alarms))}); nothing was "
                           "moved: check the arm, then clear the alarm (cardbot arm) and try again", alarms)

    def execute(self, plan: Plan):
        from .execute import execute_plan

        return execute_plan(plan, self.arm)

    def verify(self, plan: Plan) -> Verification:
        frame = self.capture()
        dets = self.detect(frame)
        same = [d for d in dets if d.card == plan.card]
        if not same:
            return Verification(False, None, None, None,
                                f"after the move I do not see the {card_name(plan.card)}")
        after = [table_card(d, self.calibration) for d in same]
        best = min(after, key=lambda c: math.dist(c.center_mm, plan.place_mm))
        dist, angle = placement_error(plan, best)
        return Verification(True, best.center_mm, dist, angle,
                            f"the {card_name(plan.card)} ended at ({best.center_mm[0]:.1f}, {best.center_mm[1]:.1f}) "
                            f"table mm, {dist:.1f} mm from the intended place")

    # ---- the chain ----
    def say(self, instruction: str, confirm: Callable[[Plan], bool] | None = None) -> SayResult:
        """Run the chain. BadInput for unusable text; a refusal is a SayResult, not an exception."""
        t: dict[str, float] = {}
        warnings: list[str] = []
        clock = time.perf_counter()
        reading = self.read(instruction)
        state: dict[str, Any] = dict(instruction=reading.text, reading=reading, detections=(), pick=None,
                                     place=None, plan=None, rows=(), verification=None, model=None, frame=None,
                                     refusal_kind=None)

        def lap(name: str) -> None:
            nonlocal clock
            now = time.perf_counter()
            t[name] = (now - clock) * 1000.0
            clock = now

        def finish(refusal: str | None, result: dict) -> SayResult:
            t["total"] = sum(v for k, v in t.items())
            return SayResult(refusal=refusal, result=result, warnings=tuple(warnings), notes=tuple(self.notes),
                             timings_ms=dict(t), **state)

        mode = self.config.arm
        if reading.unknown:
            known = [w for w in reading.tokens if w not in reading.unknown]
            if not known:
                state["refusal_kind"] = "unknown_words"
                return finish(f"I don't know any of these words: {', '.join(reading.unknown)}; "
                              "use words like move, left, above, and the card's rank", {"mode": mode, "moved": False})
            warnings.append(f"words the model does not know (read as blanks): {', '.join(dict.fromkeys(reading.unknown))}")
        if reading.read_as != reading.text:
            warnings.append(f"read as: {reading.read_as}")
        try:
            if mode != "dry-run":
                self.connect_arm()  # a missing or alarmed arm fails before anything else happens
            frame = self.capture()
            state["frame"] = frame
            lap("capture")
            dets = self.detect(frame)
            state["detections"] = dets
            lap("detect")
            if not dets:
                raise ip.InterpretRefusal("I don't see any cards on the table; put some in the camera's view",
                                          kind="no_cards")
            ip.check_one_move(reading.text)
            ip.check_named_cards(reading.text, [d.card for d in dets])
            out = self.predict(reading, dets)
            state["model"] = out
            lap("model")
            analysis = self.cross_check(reading.text, dets, out)
            # the model must not silently choose one of several; said before an unsure place: it is what to fix
            if analysis.reason == "ambiguous":
                seen = ", ".join(card_name(d.card) for d in dets if d.card != "unknown")
                raise ip.InterpretRefusal(f"more than one card fits what you said (the table has {seen}); say "
                                          "which one, by its suit, colour or place (e.g. the left one)",
                                          kind="ambiguous")
            pick, place = self.interpret(out, dets)
            state["pick"], state["place"] = pick, place
            lap("interpret")
            second = analysis.answer.card if analysis.answer is not None and analysis.answer.card else None
            if second is not None and second != pick.card:
                warnings.append(f"the rule-based reader would pick the {card_name(second)}, the model picked the "
                                f"{card_name(pick.card)}; the model's choice is used: check it")
            plan = self.plan(pick, place, dets, reading.text)
            state["plan"], state["rows"] = plan, tuple(plan_to_rows(plan, self.calibration))
            lap("plan")
        except (ip.InterpretRefusal, Refusal) as e:
            lap("refused")
            state["refusal_kind"] = e.kind if isinstance(e, ip.InterpretRefusal) else f"plan:{e.limit or 'other'}"
            return finish(str(e), {"mode": mode, "moved": False})
        if mode == "dry-run":
            return finish(None, {"mode": mode, "moved": False, "ok": True})
        if confirm is not None and not confirm(plan):
            return finish(None, {"mode": mode, "moved": False, "ok": False, "error": "cancelled: you said no"})
        res = self.execute(plan)
        lap("execute")
        result = {"mode": mode, "moved": res.steps_done > 0, **res.to_json()}
        if res.ok:
            state["verification"] = self.verify(plan)
            lap("verify")
        return finish(None, result)


def _sim_world(seed: int, width_px: int, height_px: int, time_scale: float):
    """The virtual tabletop with a simulated Dobot beside it (open() deals the cards)."""
    from .sim.tabletop import default_camera
    from .sim.world import SimWorld

    return SimWorld(seed, default_camera(width_px, height_px), time_scale=time_scale)


def _calibration(config: AssistantConfig, source, world) -> tuple[Calibration, str]:
    """The calibration to use; for the virtual tabletop without a shipped file, the exact one of
    its camera and the simulated arm's stand. CalibrationError when there is none."""
    from .camera import VirtualTableSource

    settings = type("S", (), {"calibration": config.calibration})()
    cal, note = resolve_calibration(settings, config.camera)
    if cal is None and isinstance(source, VirtualTableSource):
        cal = virtual_calibration(source.camera, world)
        note = "calibration: the virtual tabletop's exact camera and arm stand"
    if cal is None:
        raise CalibrationError(f"{note}; `say` needs table positions to plan a move")
    if tuple(cal.frame_size_px) != tuple(config.frame_size_px) and not isinstance(source, VirtualTableSource):
        note += f"; note: it was made for {cal.frame_size_px[0]}x{cal.frame_size_px[1]} frames"
    return cal, note


def virtual_calibration(camera, world=None) -> Calibration:
    """The exact calibration of a simulated camera and SimWorld's arm stand (a SimWorld with its
    defaults when none is given)."""
    from .geometry import Rigid2D
    from .intrinsics import Intrinsics
    from .sim import world as sim_world

    if world is None:
        world = sim_world.SimWorld.__new__(sim_world.SimWorld)  # geometry only: no simulator started
        world.base_offset_mm, world.base_yaw_deg, world.table_z_mm = 225.0, 0.0, -45.0
        world.task_area_mm = sim_world.DEFAULT_TASK_AREA_MM
    rotation = world._rotation()  # (2, 2)
    base = np.array([0.0, -world.base_offset_mm])
    h = np.linalg.inv(camera.homography_table_to_image())  # undistorted px -> table mm
    intr = None
    if camera.has_distortion:
        intr = Intrinsics(camera.intrinsics(), np.array([camera.k1, camera.k2, 0.0, 0.0, 0.0]),
                          (camera.width_px, camera.height_px), 0.0, 0, "sim")
    (x0, y0), (x1, y1) = world.task_area_mm
    return Calibration(name="virtual-tabletop-exact", created="", camera="sim",
                       frame_size_px=(camera.width_px, camera.height_px), image_to_table=h / h[2, 2],
                       table_to_arm=Rigid2D(rotation, -rotation @ base), table_z_mm=world.table_z_mm,
                       card_size_mm=(63.0, 88.0), card_gap_mm=10.0, residuals_mm=(), rms_mm=0.0,
                       task_area_mm=((x0, y0), (x1, y0), (x1, y1), (x0, y1)), intrinsics=intr)


__all__ = ["Assistant", "AssistantConfig", "SayResult", "Pick", "Place", "Verification", "default_weights_path",
           "virtual_calibration", "BadInput", "CardbotError"]
