"""Scene files: JSON lines, one instruction per line, read by `cardbot eval scenes FILE`.

    {"instruction": "...", "cards": [{"card": "3h", "x": 0.1, "y": -0.2}, ...],
     "start": [x, y], "end": [x, y] or null}

Positions are in the board frame ([-1, 1], x right, y up, one card pitch = 1/6 unit); `start`
must lie within 0.05 (x and y) of a card's centre. `end` is null for a selection ("pick up the 7"). A line may carry extra keys ("template", "heldout",
"intent", ...); they are kept in `SceneRecord.extra`. A line with "refuse": "<reason>" is an
instruction the assistant should refuse (ambiguous, or names a card not on the table); its
start and end must be null.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from ..cards import ALL_CODES, CardId, parse_code
from ..errors import BadInput

START_TOLERANCE_BOARD = 0.05  # start must lie this close (x and y) to a card's centre: the TA tolerance
REQUIRED_KEYS = ("instruction", "cards", "start", "end")


class SceneFileError(BadInput):
    """A scene file cannot be read: the message names the file, the line and the problem."""


@dataclass(frozen=True)
class PlacedCard:
    code: str  # canonical card code, e.g. "10h", "Qs"
    x_board: float  # centre, board units (right is +)
    y_board: float  # centre, board units (up is +)

    @property
    def card(self) -> CardId:
        return parse_code(self.code)

    @property
    def position_board(self) -> tuple[float, float]:
        return (self.x_board, self.y_board)


@dataclass(frozen=True)
class SceneRecord:
    instruction: str
    cards: tuple[PlacedCard, ...]
    start_board: tuple[float, float] | None  # None only for a refusal line
    end_board: tuple[float, float] | None  # None for a selection or a refusal
    refuse: str | None = None  # why the assistant should refuse, for refusal lines
    extra: dict = field(default_factory=dict, compare=False)  # any other keys of the line

    def to_json(self) -> dict:
        line = {"instruction": self.instruction,
                "cards": [{"card": c.code, "x": c.x_board, "y": c.y_board} for c in self.cards],
                "start": list(self.start_board) if self.start_board is not None else None,
                "end": list(self.end_board) if self.end_board is not None else None}
        if self.refuse is not None:
            line["refuse"] = self.refuse
        line.update(self.extra)
        return line


def _fail(path: Path, line_no: int, what: str) -> SceneFileError:
    return SceneFileError(f"{path}:{line_no}: {what}")


def _number(value, path: Path, line_no: int, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(path, line_no, f"{what} must be a finite number, got {value!r}")
    return float(value)


def _point(value, path: Path, line_no: int, what: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise _fail(path, line_no, f"{what} must be a pair of numbers [x, y] in board units, got {value!r}")
    x = _number(value[0], path, line_no, f"{what}[0]")
    y = _number(value[1], path, line_no, f"{what}[1]")
    if not (-1.0 <= x <= 1.0 and -1.0 <= y <= 1.0):
        raise _fail(path, line_no, f"{what} {[x, y]} is outside the board [-1, 1] x [-1, 1]")
    return (x, y)


def _card(entry, k: int, path: Path, line_no: int) -> PlacedCard:
    if not isinstance(entry, dict):
        raise _fail(path, line_no, f"cards[{k}] must be an object like {{\"card\": \"3h\", \"x\": 0.1, \"y\": -0.2}}")
    for key in ("card", "x", "y"):
        if key not in entry:
            raise _fail(path, line_no, f"cards[{k}] has no {key!r} key")
    if not isinstance(entry["card"], str):
        raise _fail(path, line_no, f"cards[{k}].card must be a string such as \"3h\", got {entry['card']!r}")
    try:
        code = parse_code(entry["card"]).code
    except ValueError as e:
        raise _fail(path, line_no, f"cards[{k}]: {e}") from None
    x, y = _point([entry["x"], entry["y"]], path, line_no, f"cards[{k}] position")
    return PlacedCard(code, x, y)


def parse_line(text: str, path: Path, line_no: int) -> SceneRecord:
    """One JSON line -> SceneRecord; SceneFileError naming the file and line otherwise."""
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise _fail(path, line_no, f"not valid JSON ({e.msg} at column {e.colno})") from None
    if not isinstance(obj, dict):
        raise _fail(path, line_no, "each line must be a JSON object with keys " + ", ".join(REQUIRED_KEYS))
    missing = [k for k in REQUIRED_KEYS if k not in obj]
    if missing:
        raise _fail(path, line_no, f"missing key {missing[0]!r} (every line needs " + ", ".join(REQUIRED_KEYS) + ")")
    instruction = obj["instruction"]
    if not isinstance(instruction, str) or not instruction.strip():
        raise _fail(path, line_no, "instruction must be a non-empty string")
    if not isinstance(obj["cards"], list) or not obj["cards"]:
        raise _fail(path, line_no, "cards must be a non-empty list of {\"card\", \"x\", \"y\"} objects")
    cards = tuple(_card(entry, k, path, line_no) for k, entry in enumerate(obj["cards"]))
    seen: set[str] = set()
    for c in cards:
        if c.code in seen:
            raise _fail(path, line_no, f"card {c.code} appears twice; a deck has one of each")
        seen.add(c.code)
    refuse = obj.get("refuse")
    extra = {k: v for k, v in obj.items() if k not in REQUIRED_KEYS and k != "refuse"}
    if refuse is not None:
        if not isinstance(refuse, str) or not refuse:
            raise _fail(path, line_no, "refuse must be a non-empty string saying why")
        if obj["start"] is not None or obj["end"] is not None:
            raise _fail(path, line_no, "a refusal line (with \"refuse\") must have \"start\": null and \"end\": null")
        return SceneRecord(instruction, cards, None, None, refuse, extra)
    if obj["start"] is None:
        raise _fail(path, line_no, "start is null; give the [x, y] of the card to pick (or add \"refuse\": reason)")
    start = _point(obj["start"], path, line_no, "start")
    if not any(abs(start[0] - c.x_board) < START_TOLERANCE_BOARD and abs(start[1] - c.y_board) < START_TOLERANCE_BOARD
               for c in cards):
        raise _fail(path, line_no, f"start {list(start)} is not on a card (no card centre within "
                    f"{START_TOLERANCE_BOARD} board units)")
    end = None if obj["end"] is None else _point(obj["end"], path, line_no, "end")
    return SceneRecord(instruction, cards, start, end, None, extra)


def read_scenes(path: Path | str) -> list[SceneRecord]:
    """Every record of a scene file, in order. Blank lines are skipped."""
    return read_json_lines(path, parse_line, SceneFileError,
                           "no such scene file; give a JSON-lines file, one instruction per line")


def read_json_lines(path: Path | str, parse, error, missing: str) -> list:
    """parse(text, path, line_no) of every non-blank line of a UTF-8 JSON-lines file; `error`
    (a CardbotError class) with `missing` when there is no file, and when it is not text or empty."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {missing}")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as e:
        raise error(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    records = [parse(text, path, no) for no, text in enumerate(lines, start=1) if text.strip()]
    if not records:
        raise error(f"{path}: the file is empty; it needs one JSON object per line")
    return records


def write_scenes(path: Path | str, records: Iterable[SceneRecord]) -> int:
    """Write records as JSON lines; returns the number written."""
    return write_json_lines(path, records)


def write_json_lines(path: Path | str, records: Iterable) -> int:
    """Each record's to_json() as one compact JSON line; the number written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with path.open("w", encoding="utf-8") as f:
        for r in records:
            f.write(json.dumps(r.to_json(), separators=(",", ":")) + "\n")
            n += 1
    return n


def one_hot_identity(code: str) -> tuple[float, ...]:
    """A card's identity channel vector over the 52 codes of cardbot.cards.ALL_CODES."""
    index = parse_code(code).index
    return tuple(1.0 if k == index else 0.0 for k in range(len(ALL_CODES)))


def is_scored(record: SceneRecord) -> bool:
    """Whether a line becomes an example (to_examples): refusal lines have no start to score."""
    return record.refuse is None and record.start_board is not None


def to_examples(records: Sequence[SceneRecord], card_size_board: float, identity=one_hot_identity,
                source: str = "") -> list:
    """Scene records -> cardbot.data.Example (refusal lines are skipped); `identity` maps a code
    to the model's identity channel vector, card_size_board is the card side in board units."""
    from . import Example
    from ..model.grid import SceneObject

    examples = []
    for k, r in enumerate(records):
        if not is_scored(r):
            continue
        objects = tuple(SceneObject(c.position_board, identity(c.code), card_size_board, c.code) for c in r.cards)
        examples.append(Example(r.instruction, objects, r.start_board, r.end_board, f"{source}:{k + 1}"))
    return examples
