"""The closed loop in simulation: deal, say, move, look again, score (the paper's robot trials, at scale).

One run: a virtual table with a simulated Dobot beside it (the real pydobot backend over a pty),
calibrated once by the unattended walkthrough. Each trial deals cards (board frame of that
calibration), gives one instruction with an exact answer, runs the whole `say` chain with the
arm, lets the simulator carry the card, and scores from the simulator's ground truth: was the
right card picked, how far from the true target did it land (mm, table plane), was it refused,
did anything fail.

Instructions come from two held-out sources: card-language sentences made only from phrasings
held out of training (cardbot.data.cards_*), and Blocks-corpus human sentences with "block" read
as "card" (when a Blocks file is given). Only trials whose card and target lie inside the
calibrated task area are dealt: the arm cannot reach the rest of the table. A place on the
table ("the top left corner") is that corner of the task area, as the assistant reads it.
"""

from __future__ import annotations

import statistics
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .assistant import Assistant, AssistantConfig
from .calibration import Calibration
from .data.scenes import PlacedCard
from .errors import CardbotError
from .geometry import board_to_table
from .language import referenced_numbers, tokenize

CARD_COUNTS = (2, 3, 3, 4, 4, 5, 6)  # cards per deal: a Dobot reaches about five cards' worth of table
VIEW_MARGIN_PX = 12.0  # every dealt card lies at least this far inside the frame
PLACE_OK_MM = 10.0  # the paper's criterion: placed within 1 cm of the target
BLOCKS_GAP_MM = 6.0  # a Blocks world's cards keep this gap, so a card turned a few degrees touches none
REACH_MARGIN_MM = 5.0  # dealt cards and targets lie this far inside the task area
# the checks that refuse an impossible instruction for the right reason: the card named is not
# there, or several fit (by the words, or the model's pick is split between them)
RIGHT_REFUSALS = frozenset({"card_not_seen", "ambiguous", "pick_unsure"})


@dataclass(frozen=True)
class Trial:
    index: int
    source: str  # "cards-heldout" | "blocks"
    instruction: str
    cards: tuple[PlacedCard, ...]  # board frame of the calibration
    moved: str  # code of the card that must move ("" when the instruction cannot be done)
    end_board: tuple[float, float]
    impossible: str = ""  # why it cannot be done (a card that is not there, two that fit): must be refused
    kind: str = ""  # what the instruction asks: rel | between | place | self (card language), blocks, impossible


@dataclass(frozen=True)
class TrialResult:
    trial: Trial
    outcome: str  # "placed" | "refused" | "fault"
    picked: Optional[str] = None  # the card the assistant chose
    error_mm: Optional[float] = None  # true final centre -> true target, table plane
    refusal: Optional[str] = None
    refusal_kind: Optional[str] = None  # the check that refused (SayResult.refusal_kind)
    fault: Optional[str] = None
    seconds: float = 0.0
    frame_bgr: Optional[np.ndarray] = field(default=None, repr=False, compare=False)  # after the move

    @property
    def right_card(self) -> bool:
        """The right card was picked up and moved (a refusal picks nothing, whatever it had chosen)."""
        return self.outcome == "placed" and not self.trial.impossible and self.picked == self.trial.moved

    @property
    def within_10mm(self) -> bool:
        return self.outcome == "placed" and self.right_card and self.error_mm is not None and self.error_mm <= PLACE_OK_MM


@dataclass(frozen=True)
class Summary:
    trials: int  # instructions that can be done
    pick_rate: float  # right card picked up and moved / trials
    place_within_10mm: float  # right card placed within 10 mm / trials
    median_error_mm: Optional[float]  # over trials where the right card was placed
    refusals: int  # of instructions that could be done: each one unjustified
    faults: int
    by_source: dict
    impossible: int = 0  # instructions that cannot be done (a card not there, or two that fit) ...
    impossible_refused: int = 0  # ... and how many of them were refused, as they must be
    impossible_refused_rightly: int = 0  # ... refused because the card is not there or several fit
    by_kind: dict = field(default_factory=dict)  # the by_source counts per kind of instruction
    refusal_kinds: dict = field(default_factory=dict)  # unjustified refusals per check that refused
    moved_wrongly: int = 0  # of instructions that could be done: a card was moved, but the wrong one or > 10 mm off

    def to_json(self) -> dict:
        return {"trials": self.trials, "pick_rate": round(self.pick_rate, 4),
                "place_within_10mm": round(self.place_within_10mm, 4),
                "median_error_mm": None if self.median_error_mm is None else round(self.median_error_mm, 3),
                "refusals": self.refusals, "faults": self.faults, "impossible": self.impossible,
                "impossible_refused": self.impossible_refused,
                "impossible_refused_rightly": self.impossible_refused_rightly, "by_source": self.by_source,
                "by_kind": self.by_kind, "refusal_kinds": self.refusal_kinds, "moved_wrongly": self.moved_wrongly}


def summarise(results: list[TrialResult]) -> Summary:
    bad = [r for r in results if r.trial.impossible]
    results = [r for r in results if not r.trial.impossible]
    n = len(results)
    errors = [r.error_mm for r in results if r.outcome == "placed" and r.right_card and r.error_mm is not None]
    refusal_kinds = Counter(r.refusal_kind or "other" for r in results if r.outcome == "refused")
    return Summary(n, sum(r.right_card for r in results) / max(n, 1), sum(r.within_10mm for r in results) / max(n, 1),
                   statistics.median(errors) if errors else None, sum(r.outcome == "refused" for r in results),
                   sum(r.outcome == "fault" for r in results) + sum(r.outcome == "fault" for r in bad),
                   _counts(results, lambda t: t.source), len(bad), sum(r.outcome == "refused" for r in bad),
                   sum(r.outcome == "refused" and r.refusal_kind in RIGHT_REFUSALS for r in bad),
                   _counts(results, lambda t: t.kind or "?"), dict(refusal_kinds.most_common()),
                   sum(r.outcome == "placed" and not r.within_10mm for r in results))


def _counts(results: list[TrialResult], key: Callable[[Trial], str]) -> dict:
    """Trials, right cards, placements within 10 mm and refusals per group of trials."""
    out: dict = {}
    for r in results:
        s = out.setdefault(key(r.trial), {"trials": 0, "right_card": 0, "within_10mm": 0, "refused": 0})
        s["trials"] += 1
        s["right_card"] += int(r.right_card)
        s["within_10mm"] += int(r.within_10mm)
        s["refused"] += int(r.outcome == "refused")
    return out


# ---------------------------------------------------------------- trials


class TrialMaker:
    """Deals and instructions whose card and target the arm can reach and the camera can see."""

    def __init__(self, cal: Calibration, to_image: Callable[[np.ndarray], np.ndarray], frame_size_px: tuple[int, int],
                 blocks_records: Optional[list] = None):
        self.cal, self.to_image, self.size_px = cal, to_image, frame_size_px
        area = np.asarray(cal.task_area_mm, dtype=np.float64)  # (K, 2) table mm
        self.area_lo_mm, self.area_hi_mm = area.min(axis=0), area.max(axis=0)
        self.blocks = list(blocks_records or [])

    # -- geometry (board -> calibration table mm; the world places cards through the arm frame)
    def table_mm(self, xy_board) -> np.ndarray:
        return board_to_table(np.asarray(xy_board, dtype=np.float64).reshape(-1, 2), self.cal.pitch_mm)

    def place_board(self, xy_board) -> tuple[float, float]:
        """A place on the table (data/cards_world.PLACES) where the assistant puts it: in the task area."""
        from .interpret import place_on_task_area
        from .geometry import table_to_board

        mm = place_on_task_area(xy_board, self.cal.task_area_mm)
        return tuple(float(v) for v in table_to_board(np.array([mm]), self.cal.pitch_mm)[0])

    def reachable(self, xy_board) -> bool:
        """Inside the task area by REACH_MARGIN_MM (a point on its edge is one rounding from outside)."""
        p = self.table_mm(xy_board)[0]
        return bool(np.all(p >= self.area_lo_mm + REACH_MARGIN_MM) and np.all(p <= self.area_hi_mm - REACH_MARGIN_MM))

    def in_view(self, xy_board) -> bool:
        """The whole card (its four corners) inside the frame by VIEW_MARGIN_PX."""
        c = self.table_mm(xy_board)[0]
        w, h = self.cal.card_size_mm
        corners = c + np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2.0  # (4, 2) table mm
        px = self.to_image(corners)  # (4, 2)
        return bool(np.all(px >= VIEW_MARGIN_PX) and np.all(px[:, 0] <= self.size_px[0] - VIEW_MARGIN_PX)
                    and np.all(px[:, 1] <= self.size_px[1] - VIEW_MARGIN_PX))

    # -- sources
    def make(self, index: int, seed: int) -> Trial:
        rng = np.random.default_rng([seed, index, 0xC105ED])
        if index % 10 == 9:  # one in ten cannot be done: the assistant must refuse it
            return self._impossible(index, rng)
        if self.blocks and index % 4 == 3:  # a quarter of the trials speak Blocks, when given
            trial = self._from_blocks(index, rng)
            if trial is not None:
                return trial
        return self._from_cards_world(index, rng)

    def _from_cards_world(self, index: int, rng) -> Trial:
        from .data.cards_corpus import realise
        from .data.cards_intents import sample_intent
        from .data.cards_text import finish
        from .data.cards_world import label, target_ok, unique

        for _ in range(10_000):
            cards = self._deal(rng)
            if cards is None:
                continue
            intent = sample_intent(rng, cards)
            if intent is None or intent.target is None:
                continue  # the loop needs a move
            if (intent.target.kind == "place") != (index % 10 == 4):
                continue  # one trial in ten is a place on the table (always reachable: it would crowd out the rest)
            start, end = label(intent, cards)
            if intent.target.kind == "place":  # "the top left corner": the task area's, as the assistant reads it
                end = self.place_board(end)
                if not target_ok(end, cards, unique(intent.card, cards)):
                    continue
            if not (self.reachable(start) and self.reachable(end)):
                continue
            made = realise(rng, intent, cards, True)  # held-out phrasings only
            if made is not None:
                moved = next(c.code for c in cards if c.position_board == tuple(start))
                return Trial(index, "cards-heldout", finish(made[0], rng), cards, moved, tuple(end),
                             kind=intent.target.kind)
        raise CardbotError("could not make a closed-loop trial: the task area is too small for any instruction")

    def _impossible(self, index: int, rng) -> Trial:
        """A move of a card that is not on the table, or of one of two cards that both fit."""
        from .data.cards_corpus import bad_ref, realise
        from .data.cards_intents import pick_ref
        from .data.cards_text import finish
        from .data.cards_world import Intent, Target, resolve

        for _ in range(10_000):
            cards = self._deal(rng)
            bad = None if cards is None else bad_ref(rng, cards)
            if bad is None:
                continue
            ref, why = bad
            a = int(rng.integers(len(cards)))
            anchor = pick_ref(rng, cards, a, anchor=True)
            if anchor is None or a in resolve(ref, cards):
                continue
            intent = Intent(ref, Target("rel", direction=str(rng.choice(["left", "right", "above", "below"])),
                                        anchor=anchor))
            made = realise(rng, intent, cards, False)
            if made is not None:
                return Trial(index, "impossible", finish(made[0], rng), cards, "", (0.0, 0.0), impossible=why,
                             kind="impossible")
        raise CardbotError("could not make an impossible closed-loop trial")

    def _deal(self, rng) -> Optional[tuple[PlacedCard, ...]]:
        """2..6 distinct cards, centres in the task area grown by one pitch, all in view, none overlapping."""
        from .data.cards_world import PITCH, SEPARATION, _sample_codes

        n = int(rng.choice(CARD_COUNTS))
        lo = self.area_lo_mm / np.asarray(self.cal.pitch_mm) * PITCH - PITCH  # board units
        hi = self.area_hi_mm / np.asarray(self.cal.pitch_mm) * PITCH + PITCH
        points: list[tuple[float, float]] = []
        for _ in range(200):
            x, y = (round(float(v), 4) for v in rng.uniform(lo, hi))
            if any(abs(x - p[0]) < SEPARATION * 1.05 and abs(y - p[1]) < SEPARATION * 1.05 for p in points):
                continue
            if self.in_view((x, y)):
                points.append((x, y))
                if len(points) == n:
                    codes = _sample_codes(rng, n)
                    return tuple(PlacedCard(code, x, y) for code, (x, y) in zip(codes, points))
        return None

    def _from_blocks(self, index: int, rng) -> Optional[Trial]:
        """A Blocks sentence on its own world, moved by whole pitches so that its block and target lie in
        the task area (the arm reaches a few cards' worth of a Blocks board): a shift keeps every
        relation, so the label stays exact for sentences that name no place on the board itself
        ("the top edge"); of the world, the cards in view are dealt, and every card the sentence
        names must be among them."""
        from .training.augment import ABSOLUTE_WORDS

        absolute = set(ABSOLUTE_WORDS)
        for _ in range(200):
            rec = self.blocks[int(rng.integers(len(self.blocks)))]
            tokens = tokenize(rec.instruction)
            if {t.text for t in tokens} & absolute:
                continue
            shift = self._blocks_shift(rec.start_board, rec.end_board, rng)
            if shift is None:
                continue
            moved_at = tuple(rec.start_board)
            cards, moved = [], None
            for c in rec.cards:
                xy = (round(c.position_board[0] + shift[0], 6), round(c.position_board[1] + shift[1], 6))
                if self.in_view(xy):
                    cards.append(PlacedCard(c.code, *xy))
                    moved = c.code if c.position_board == moved_at else moved
            ranks = referenced_numbers(tokens)
            seen = {int(c.code[:-1]) for c in cards if c.code[:-1].isdigit()}
            crowded = self._crowded([c.position_board for c in cards])
            if moved is None or len(cards) < 2 or not ranks <= seen or crowded:
                continue
            end = (rec.end_board[0] + shift[0], rec.end_board[1] + shift[1])
            return Trial(index, "blocks", rec.instruction, tuple(cards), moved, end, kind="blocks")
        return None

    def _crowded(self, points_board) -> bool:
        """Two cards closer than BLOCKS_GAP_MM edge to edge (Blocks lie closer than dealt cards do)."""
        mm = self.table_mm(points_board)  # (N, 2)
        w, h = self.cal.card_size_mm
        d = np.abs(mm[:, None, :] - mm[None, :, :])  # (N, N, 2)
        close = (d[..., 0] < w + BLOCKS_GAP_MM) & (d[..., 1] < h + BLOCKS_GAP_MM)
        return bool(np.triu(close, 1).any())

    def _blocks_shift(self, start_board, end_board, rng) -> Optional[tuple[float, float]]:
        """A shift by whole pitches (board units) that puts both points in the task area, drawn at
        random; None when the move is longer than the task area is wide (most Blocks moves are)."""
        from .data.cards_world import PITCH

        pitch = np.asarray(self.cal.pitch_mm) / PITCH  # mm per board unit, x and y
        lo = (self.area_lo_mm + REACH_MARGIN_MM) / pitch  # board units
        hi = (self.area_hi_mm - REACH_MARGIN_MM) / pitch
        pts = np.array([start_board, end_board], dtype=np.float64)  # (2, 2)
        # whole-pitch shifts k with lo <= pts + k * PITCH <= hi for both points, per axis
        k_lo = np.ceil((lo - pts.min(axis=0)) / PITCH - 1e-9).astype(int)
        k_hi = np.floor((hi - pts.max(axis=0)) / PITCH + 1e-9).astype(int)
        if np.any(k_hi < k_lo):
            return None
        i, j = (int(rng.integers(a, b + 1)) for a, b in zip(k_lo, k_hi))
        return i * PITCH, j * PITCH


# ---------------------------------------------------------------- the run


class Quiet:
    """The walkthrough's prompter when nobody is there: every question takes its default."""

    def say(self, text: str) -> None:
        pass

    def ask(self, question: str, default: str = "") -> str:
        return default

    def show(self, frame, marks) -> None:
        pass


class _WorldAssistant(Assistant):
    """The assistant on a given simulated world and calibration (the closed loop's own set-up)."""

    def open_world(self, world, cal: Calibration) -> "_WorldAssistant":
        self.world = world  # _make_arm then hands out the world's arm, which carries the cards
        self.open_offline(cal, world.source)
        return self


class ClosedLoop:
    """Set up once (world, walkthrough, model); then run trials one by one."""

    def __init__(self, seed: int = 0, weights: str = "", blocks_path: Optional[Path] = None,
                 time_scale: float = 200.0):
        self.seed, self.weights, self.blocks_path, self.time_scale = seed, weights, blocks_path, time_scale
        self.world = self.assistant = self.maker = self.calibration = None

    def open(self) -> "ClosedLoop":
        from .inference import prefer_torch

        prefer_torch()  # hundreds of trials
        from .calibration import check_rms
        from .calibration_walkthrough import Walkthrough, WalkthroughOptions
        from .sim.tabletop import default_camera
        from .sim.world import SimWorld

        camera = default_camera(1280, 720)
        self.world = SimWorld(self.seed, camera, time_scale=self.time_scale)
        walk = Walkthrough(self.world.source, self.world.arm, Quiet(), WalkthroughOptions(name=f"closed-loop-{self.seed}"),
                           helper=self.world)
        self.calibration = check_rms(walk.calibrate().calibration)
        self.world.clear_table()
        # the true mapping of the calibration's table frame to image px, for dealing cards in view
        to_world = lambda mm: self.world.true_arm_to_table(self.calibration.table_to_arm.apply(mm))  # noqa: E731
        blocks = None
        if self.blocks_path is not None:
            from .data.cards_blocks import blocks_as_cards

            blocks, _ = blocks_as_cards(self.blocks_path, seed=self.seed)
        self.maker = TrialMaker(self.calibration, lambda mm: camera.table_to_image(to_world(mm)),
                                (camera.width_px, camera.height_px), blocks)
        config = AssistantConfig(camera=f"sim:{self.seed}", arm="sim", weights=self.weights, arm_from_default=False,
                                 sim_time_scale=self.time_scale)
        self.assistant = _WorldAssistant(config).open_world(self.world, self.calibration)
        return self

    def close(self) -> None:
        if self.assistant is not None:
            self.assistant.close()

    def __enter__(self) -> "ClosedLoop":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def _true_table(self, xy_board) -> np.ndarray:
        """Board (calibration frame) -> the simulator's true table mm, through the calibrated arm frame."""
        mm = self.maker.table_mm(xy_board)
        return self.world.true_arm_to_table(self.calibration.table_to_arm.apply(mm))

    def _deal(self, trial: Trial) -> None:
        from .sim.scene import CardPlacement

        rng = np.random.default_rng([self.seed, trial.index, 0xDEA1])
        placed = [CardPlacement(c.code, tuple(map(float, self._true_table(c.position_board)[0])),
                                float(rng.normal(0.0, 3.0))) for c in trial.cards]  # turned a little, as people lay them
        self.world.source.scene = self.world.source.scene.with_cards(placed)

    def run_trial(self, trial: Trial, keep_frame: bool = False) -> TrialResult:
        t0 = time.perf_counter()
        self._deal(trial)
        try:
            result = self.assistant.say(trial.instruction, confirm=lambda plan: True)
        except CardbotError as e:  # a fault: the arm, the camera or the model failed
            return TrialResult(trial, "fault", fault=str(e), seconds=time.perf_counter() - t0)
        picked = result.pick.card if result.pick is not None else None
        if result.refusal is not None:
            return TrialResult(trial, "refused", picked=picked, refusal=result.refusal,
                               refusal_kind=result.refusal_kind, seconds=time.perf_counter() - t0)
        if not result.result.get("ok", True) or not result.result.get("moved", False):
            return TrialResult(trial, "fault", picked=picked, fault=str(result.result.get("error", "not moved")),
                               seconds=time.perf_counter() - t0)
        target = self._true_table(trial.end_board)[0]
        final = next((c for c in reversed(self.world.scene.cards) if c.code == trial.moved), None)
        error = float(np.hypot(*(np.asarray(final.center_mm) - target))) if final is not None else None
        frame = self.world.source.read().image_bgr if keep_frame else None
        return TrialResult(trial, "placed", picked=picked, error_mm=error, seconds=time.perf_counter() - t0,
                           frame_bgr=frame)

    def run(self, n: int, progress: Optional[Callable[[TrialResult], None]] = None,
            keep_frames: bool = False) -> list[TrialResult]:
        out = []
        for i in range(n):
            r = self.run_trial(self.maker.make(i, self.seed), keep_frame=keep_frames)
            out.append(r)
            if progress is not None:
                progress(r)
        return out
