"""Replay: re-run logged instructions on their logged frames and say what changed.

    with SessionLog.open(path, read_only=True) as log:
        items = select(log, sessions=[12], interactions=[57])
        with Replayer(log, AssistantConfig(weights=...), tolerance_mm=5.0) as rp:
            for item in items:
                comparison, result = rp.replay(item)

Each logged instruction goes through the same Assistant chain as `say` (detect, read, model,
interpret, plan; dry run), with the logged frame as its camera and the calibration it was
logged with (found by content hash, else by name, else --calibration). What it decides now is
compared with what it decided then:

- a regression: a different card picked, the place moved by more than `tolerance_mm`, a plan
  that is now refused or a refusal that now plans, or a row that cannot be replayed (its frame
  changed since it was logged, its calibration is gone);
- a note only: a different refusal reason, different cards seen (the decision stayed the same).

REPL commands (`:undo`) and moves that Ctrl-C interrupted before a decision was logged are
skipped, each with the reason.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

from .camera import Frame, FrameSource
from .errors import BadInput, CameraUnavailable, CardbotError

DEFAULT_TOLERANCE_MM = 5.0
VIRTUAL_EXACT = "virtual-tabletop-exact"  # assistant.virtual_calibration's name (computed, no file)


class ReplayError(CardbotError):
    """A replay cannot start: the ids or the log given do not name anything to replay."""

    exit_code = 2


@dataclass(frozen=True)
class Outcome:
    """What the assistant decided for one instruction (logged or replayed)."""

    refusal: Optional[str]
    pick_card: Optional[str]
    place_mm: Optional[tuple[float, float]]  # table frame
    cards: tuple[str, ...]  # the cards seen, sorted

    @property
    def planned(self) -> bool:
        return self.refusal is None and self.pick_card is not None and self.place_mm is not None

    @classmethod
    def logged(cls, record) -> "Outcome":
        pick, place = record.pick or {}, record.place or {}
        target = place.get("target_mm")
        return cls(record.refusal, pick.get("card"), None if target is None else (float(target[0]), float(target[1])),
                   tuple(sorted(str(d.get("card")) for d in (record.detections or ()))))

    @classmethod
    def replayed(cls, result) -> "Outcome":
        return cls(result.refusal, result.pick.card if result.pick else None,
                   tuple(result.place.target_mm) if result.place else None,
                   tuple(sorted(d.card for d in result.detections)))

    def text(self) -> str:
        if self.refusal is not None:
            return "refused"
        if not self.planned:
            return "-"
        return f"{self.pick_card} ({self.place_mm[0]:.0f}, {self.place_mm[1]:.0f})"


@dataclass(frozen=True)
class Comparison:
    interaction_id: int
    session_id: int
    instruction: str
    status: str  # "same" | "changed" | "skipped" | "error"
    changes: tuple[str, ...]  # in words: what changed, or why it was skipped / failed
    before: Optional[Outcome] = None
    after: Optional[Outcome] = None
    place_shift_mm: Optional[float] = None  # how far the place moved (both planned)

    @property
    def regression(self) -> bool:
        return self.status in ("changed", "error")

    def to_json(self) -> dict:
        return {"interaction": self.interaction_id, "session": self.session_id, "instruction": self.instruction,
                "status": self.status, "changes": list(self.changes),
                "before": None if self.before is None else self.before.text(),
                "after": None if self.after is None else self.after.text(),
                "place_shift_mm": None if self.place_shift_mm is None else round(self.place_shift_mm, 2)}


def compare(before: Outcome, after: Outcome, tolerance_mm: float) -> tuple[tuple[str, ...], bool, Optional[float]]:
    """(what changed in words, whether that is a regression, the place shift in mm)."""
    changes: list[str] = []
    regression, shift = False, None
    if before.planned and after.planned:
        if after.pick_card != before.pick_card:
            changes.append(f"picks the {after.pick_card}, logged: the {before.pick_card}")
            regression = True
        shift = math.dist(before.place_mm, after.place_mm)
        if shift > tolerance_mm:
            changes.append(f"place moved {shift:.1f} mm (tolerance {tolerance_mm:g} mm)")
            regression = True
    elif before.refusal is not None and after.refusal is not None:
        if before.refusal != after.refusal:
            changes.append(f"note: refused for another reason: {after.refusal}")
    elif after.refusal is not None:
        changes.append(f"now refused: {after.refusal}")
        regression = True
    elif before.refusal is not None:
        changes.append(f"now plans {after.text()}, logged refusal: {before.refusal}")
        regression = True
    else:  # the logged row has no decision (the model was not reached): cannot be compared
        changes.append(f"the logged row holds no decision to compare with; now: {after.text()}")
        regression = True
    if before.cards != after.cards:
        now, then = ", ".join(after.cards) or "none", ", ".join(before.cards) or "none"
        changes.append(f"note: cards seen {now}, logged: {then}")
    return tuple(changes), regression, shift


class LoggedFrameSource(FrameSource):
    """A frame source that shows the logged frame of the interaction being replayed."""

    def __init__(self) -> None:
        self.spec = "session log"
        self.image = None  # (H, W, 3) uint8 BGR, or None when the row was logged without a frame
        self.interaction_id = 0
        self._count = 0

    def read(self, timeout_s: float = 5.0) -> Frame:
        if self.image is None:
            raise CameraUnavailable(f"interaction {self.interaction_id} was logged without a frame, and replaying it "
                                    "now needs one")
        frame = Frame(self.image, time.time(), f"log:{self.interaction_id}", self._count)
        self._count += 1
        return frame


def select(log, sessions: Sequence[int] = (), interactions: Sequence[int] = ()) -> list:
    """The logged interactions of the given sessions and ids, in id order, each once. ReplayError
    naming what is not in the log, or when the selection is empty."""
    known = {s.id: s for s in log.sessions()}
    missing = [s for s in sessions if s not in known]
    if missing:
        ids = ", ".join(str(s) for s in sorted(known)) or "none"
        raise ReplayError(f"session {missing[0]} is not in the session log {log.path} (sessions there: {ids}); "
                          "`cardbot replay` lists them")
    chosen = {}
    for s in sessions:
        for item in log.interactions(session_id=s):
            chosen[item.id] = item
    if interactions:
        found = {item.id: item for item in log.interactions(ids=list(interactions))}
        gone = [i for i in interactions if i not in found]
        if gone:
            raise ReplayError(f"interaction {gone[0]} is not in the session log {log.path}; `cardbot replay SESSION` "
                              "replays a whole session")
        chosen.update(found)
    if not chosen:
        raise ReplayError(f"nothing to replay: the chosen session(s) of {log.path} hold no interactions")
    return [chosen[i] for i in sorted(chosen)]


def parse_selection(words: Sequence[str], newest: Optional[int]) -> list[int]:
    """Session ids from the command line: numbers, ranges (3-5) and `last` (the newest session)."""
    ids: list[int] = []
    for word in words:
        w = word.strip().lower()
        if w == "last":
            if newest is None:
                raise ReplayError("`last`: the session log holds no sessions yet")
            ids.append(newest)
            continue
        lo, sep, hi = w.partition("-")
        try:
            first, last = (int(lo), int(hi)) if sep else (int(w), int(w))
        except ValueError:
            raise BadInput(f"{word!r} is not a session id: give numbers (12), ranges (3-5) or `last`; "
                           "one interaction is --interaction ID") from None
        if first <= 0 or last < first:
            raise BadInput(f"{word!r} is not a session id range: ids start at 1 and ranges go up (3-5)")
        ids.extend(range(first, last + 1))
    return list(dict.fromkeys(ids))


def calibration_for(record, frame_size_px: tuple[int, int], cache: dict):
    """The calibration an interaction was logged with: the virtual tabletop's exact one by name,
    else a file (shipped or in the data directory) with the logged content hash, else one with
    the logged name (then a note says it changed). (calibration, note or None)."""
    from .assistant import virtual_calibration
    from .calibration import INTRINSICS_SUFFIX, calibration_dir, load_calibration
    from .paths import shipped_calibration_dir
    from .session import file_sha256
    from .sim.tabletop import default_camera

    name, sha = record.calibration_name, record.calibration_sha256
    key = (name, sha, frame_size_px)
    if key in cache:
        return cache[key]
    if name == VIRTUAL_EXACT:
        cache[key] = (virtual_calibration(default_camera(*frame_size_px)), None)
        return cache[key]
    folders = [shipped_calibration_dir(), calibration_dir()]
    files = [p for f in folders if f.is_dir() for p in sorted(f.glob("*.json"))
             if not p.name.endswith(INTRINSICS_SUFFIX)]
    by_name = None
    for path in files:
        if sha and file_sha256(path) == sha:
            cache[key] = (load_calibration(path), None)
            return cache[key]
        if by_name is None and path.stem == name:
            by_name = path
    if by_name is not None:
        cache[key] = (load_calibration(by_name), f"the calibration {name!r} changed since it was logged; using "
                                                 f"{by_name} as it is now")
        return cache[key]
    raise ReplayError(f"the calibration {name!r} this was logged with is not in {folders[0]} or {folders[1]}; "
                      "pass --calibration FILE")


class Replayer:
    """One model for all the rows; the logged frame is its camera. Use as a context manager."""

    def __init__(self, log, config, *, tolerance_mm: float = DEFAULT_TOLERANCE_MM, calibration=None):
        from .assistant import Assistant

        if not (tolerance_mm >= 0 and math.isfinite(tolerance_mm)):
            raise BadInput(f"tolerance {tolerance_mm} mm: give a distance of 0 mm or more")
        self.log = log
        self.tolerance_mm = tolerance_mm
        self.calibration = calibration  # an override for every row (--calibration)
        self.source = LoggedFrameSource()
        self.bot = Assistant(config)
        self.notes: list[str] = []
        self.used: dict = {}  # interaction id -> the calibration it was replayed with
        self._cache: dict = {}

    def __enter__(self) -> "Replayer":
        from .assistant import virtual_calibration
        from .sim.tabletop import default_camera

        # any calibration to start with; each row sets its own before it is run
        start = self.calibration or virtual_calibration(default_camera())
        try:
            self.bot.open_offline(start, self.source)
        except BaseException:
            self.bot.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.bot.close()

    def replay(self, item) -> tuple[Comparison, Optional[object]]:
        """(the comparison, the new SayResult or None when skipped or failed)."""
        rec = item.record
        base = dict(interaction_id=item.id, session_id=item.session_id, instruction=rec.instruction)
        if rec.instruction.startswith(":"):
            return Comparison(status="skipped", changes=(f"{rec.instruction} is a REPL command, not an instruction",),
                              **base), None
        result_error = str((rec.result or {}).get("error_type", ""))
        if rec.pick is None and rec.refusal is None and result_error == "ExecutionInterrupted":
            return Comparison(status="skipped", changes=("its move was interrupted (Ctrl-C) before a decision was "
                                                         "logged",), **base), None
        before = Outcome.logged(rec)
        try:
            self.source.interaction_id = item.id
            self.source.image = self.log.load_frame(item) if item.frame_path is not None else None
            if self.source.image is not None:
                self.bot.calibration = self._calibration(rec, self.source.image)
            self.used[item.id] = self.bot.calibration
            result = self.bot.say(rec.instruction)
        except CardbotError as e:
            return Comparison(status="error", changes=(str(e),), before=before, **base), None
        after = Outcome.replayed(result)
        changes, regression, shift = compare(before, after, self.tolerance_mm)
        return Comparison(status="changed" if regression else "same", changes=changes, before=before, after=after,
                          place_shift_mm=shift, **base), result

    def _calibration(self, rec, image):
        if self.calibration is not None:
            return self.calibration
        size = (int(image.shape[1]), int(image.shape[0]))
        cal, note = calibration_for(rec, size, self._cache)
        if note and note not in self.notes:
            self.notes.append(note)
        return cal


def resolve_log_path(path: Optional[Path]) -> Path:
    """--log: a sessions.db file or a folder holding one (an exported session); default the data dir's."""
    from .session import DB_NAME, default_log_path

    if path is None:
        return default_log_path()
    path = Path(path).expanduser()
    return path / DB_NAME if path.is_dir() else path


__all__ = ["Comparison", "DEFAULT_TOLERANCE_MM", "LoggedFrameSource", "Outcome", "ReplayError", "Replayer",
           "calibration_for", "compare", "parse_selection", "resolve_log_path", "select"]
