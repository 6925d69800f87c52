"""The diagnostic synthetic dataset (paper Section V-A): fruit and vegetable scenes, one instruction
each, the label the start (the object to pick). In the spirit of CLEVR: every instruction is
read back from its words and its answer re-derived from the scene by `answers`, a rule written
apart from the scene builders; only an instruction with exactly one answer, the one its builder
meant, is kept (otherwise the scene is resampled).

Scenes: at most 24 objects of the 12 KINDS, sizes uniform in [1.0, 3.0] (the paper's unit),
centres in the board frame within [-0.9, 0.9], at least MIN_SEPARATION apart, so that no two
objects share a cell of the 1/6-unit grid Lang-UNet rasterises on. Rows are sets of at least
ROW_MIN objects whose y differ by less than ROW_TOL.

File format (JSON lines, read by `read_synthetic`, `cardbot eval synthetic FILE`):
    {"instruction": "...", "objects": [{"kind": "apple", "x": 0.1, "y": -0.2, "size": 1.73}, ...],
     "start": [x, y], "end": null, "template": "size", "answer": 3}

"Unique" means no (scene, instruction) pair occurs twice; the wording alone repeats now and then
(seed 0, 42,097 lines: 38,752 distinct sentences), as the scenes differ.
"""

from __future__ import annotations

import hashlib
import json
import math
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

from ..errors import BadInput
from .scenes import read_json_lines, write_json_lines
from .synthetic_templates import KINDS, MAX_ORDINAL, RELATIONS, TEMPLATES, Query, read_instruction, realise

BOARD_LIMIT = 0.9  # object centres lie in [-0.9, 0.9] (board units)
MIN_SEPARATION = 0.25  # > 1/6 * sqrt(2): two objects never share a grid cell
SIZE_RANGE = (1.0, 3.0)
MAX_OBJECTS = 24
SIZE_MARGIN = 0.15  # "the largest" must beat the runner-up by this much
ROW_TOL = 0.04  # y spread within a row (board units)
ROW_MIN = 3  # objects in a row
ROW_CLEARANCE = 0.15  # objects off a row keep this far (in y) from it
CONE_DEG = 35.0  # "left of": within 35 degrees of due left ...
BORDER_DEG = 55.0  # ... and no object of the kind between 35 and 55 degrees (a doubtful case)
PAPER_SPLIT = (29465, 4216, 8416)  # train / dev / test of the paper (42,097 instructions)
SPLITS = ("train", "dev", "test")


class SyntheticFileError(BadInput):
    """A synthetic scene file cannot be read; the message names the file, line and problem."""


@dataclass(frozen=True)
class SynthObject:
    kind: str  # one of KINDS
    x_board: float
    y_board: float
    size: float  # in [1.0, 3.0]

    @property
    def position_board(self) -> tuple[float, float]:
        return (self.x_board, self.y_board)


@dataclass(frozen=True)
class SynthRecord:
    instruction: str
    objects: tuple[SynthObject, ...]
    answer: int  # index of the object to pick
    template: str

    @property
    def start_board(self) -> tuple[float, float]:
        return self.objects[self.answer].position_board

    def to_json(self) -> dict:
        return {"instruction": self.instruction,
                "objects": [{"kind": o.kind, "x": o.x_board, "y": o.y_board, "size": o.size} for o in self.objects],
                "start": list(self.start_board), "end": None, "template": self.template, "answer": self.answer}


# ---- the rule that re-derives answers ---------------------------------------------------------

def find_rows(objects: Sequence[SynthObject]) -> list[list[int]]:
    """Rows, top first; each a list of object indices sorted left to right."""
    order = sorted(range(len(objects)), key=lambda i: -objects[i].y_board)
    rows, group = [], []
    for i in order:
        if group and objects[group[0]].y_board - objects[i].y_board >= ROW_TOL:
            rows.append(group)
            group = []
        group.append(i)
    rows.append(group)
    return [sorted(g, key=lambda i: objects[i].x_board) for g in rows if len(g) >= ROW_MIN]


_DIRECTION_DEG = {"right": 0.0, "above": 90.0, "left": 180.0, "below": 270.0}


def angle_off(direction: str, dx: float, dy: float) -> float:
    """Degrees between (dx, dy) and the relation's direction, in [0, 180]."""
    a = math.degrees(math.atan2(dy, dx)) - _DIRECTION_DEG[direction]
    return abs((a + 180.0) % 360.0 - 180.0)


def answers(q: Query, objects: Sequence[SynthObject]) -> list[int]:
    """Every object the query could mean; an instruction is sound when this has one element."""
    of_kind = [i for i, o in enumerate(objects) if o.kind == q.kind]
    if q.template == "size":
        if not of_kind:
            return []
        sign = 1.0 if q.which == "largest" else -1.0
        best = max(sign * objects[i].size for i in of_kind)
        return [i for i in of_kind if sign * objects[i].size > best - SIZE_MARGIN]  # near-ties all count
    if q.template == "row_end":
        rows = [r for r in find_rows(objects) if all(objects[i].kind == q.kind for i in r)]
        return [r[0] if q.which == "leftmost" else r[-1] for r in rows]
    if q.template == "row_nth":
        rows = find_rows(objects)
        if not rows:
            return []
        row = rows[0] if q.which == "top" else rows[-1]
        matching = [i for i in row if objects[i].kind == q.kind]
        return [matching[q.ordinal - 1]] if len(matching) >= q.ordinal else []
    if q.template == "relation":
        clear, doubtful = [], []
        for a in (i for i, o in enumerate(objects) if o.kind == q.anchor):  # two anchors: both count
            for i in of_kind:
                off = angle_off(q.relation, objects[i].x_board - objects[a].x_board,
                                objects[i].y_board - objects[a].y_board)
                (clear if off < CONE_DEG else doubtful if off < BORDER_DEG else []).append(i)
        return clear + doubtful if clear else []  # a doubtful object is another possible answer
    raise ValueError(f"unknown template {q.template!r}")


# ---- scene builders: each returns (objects, query, the index it meant) -------------------------

class _Resample(Exception):
    """This draw cannot be completed; draw another scene."""


def _size(rng: random.Random) -> float:
    return round(rng.uniform(*SIZE_RANGE), 3)


def _free(objs: list[SynthObject], x: float, y: float) -> bool:
    return (abs(x) <= BOARD_LIMIT and abs(y) <= BOARD_LIMIT and
            all((o.x_board - x) ** 2 + (o.y_board - y) ** 2 >= MIN_SEPARATION ** 2 for o in objs))


def _put(objs: list[SynthObject], rng: random.Random, kind: str, accept: Callable[[float, float], bool] = lambda x, y: True,
         tries: int = 200, size: float | None = None) -> int:
    for _ in range(tries):
        x, y = round(rng.uniform(-BOARD_LIMIT, BOARD_LIMIT), 4), round(rng.uniform(-BOARD_LIMIT, BOARD_LIMIT), 4)
        if _free(objs, x, y) and accept(x, y):
            objs.append(SynthObject(kind, x, y, _size(rng) if size is None else size))
            return len(objs) - 1
    raise _Resample("no free place")


def _others(rng: random.Random, exclude: Iterable[str]) -> list[str]:
    pool = [k for k in KINDS if k not in set(exclude)]
    return rng.sample(pool, rng.randint(2, len(pool)))


def _distractors(objs, rng, kinds, n, accept=lambda x, y: True) -> None:
    for _ in range(n):
        if len(objs) >= MAX_OBJECTS:
            return
        try:
            _put(objs, rng, rng.choice(kinds), accept, tries=50)
        except _Resample:
            return  # the board is full enough


def build_size(rng: random.Random):
    kind = rng.choice(KINDS)
    which = rng.choice(("largest", "smallest"))
    objs: list[SynthObject] = []
    for _ in range(rng.randint(2, 5)):
        _put(objs, rng, kind)
    sizes = [o.size for o in objs]
    meant = sizes.index(max(sizes) if which == "largest" else min(sizes))
    if sorted(sizes)[-2 if which == "largest" else 1] == sizes[meant]:
        raise _Resample("tie")
    _distractors(objs, rng, _others(rng, [kind]), rng.randint(2, MAX_OBJECTS - len(objs)))
    return objs, Query("size", kind, which=which), meant


def build_relation(rng: random.Random):
    kind, anchor = rng.sample(KINDS, 2)
    relation = rng.choice(RELATIONS)
    objs: list[SynthObject] = []
    a = _put(objs, rng, anchor)
    ax, ay = objs[a].position_board
    theta = math.radians(_DIRECTION_DEG[relation] + rng.uniform(-30.0, 30.0))
    r = rng.uniform(MIN_SEPARATION, 1.0)
    x, y = round(ax + r * math.cos(theta), 4), round(ay + r * math.sin(theta), 4)
    if not _free(objs, x, y):
        raise _Resample("target off the board")
    objs.append(SynthObject(kind, x, y, _size(rng)))
    meant = len(objs) - 1
    elsewhere = lambda x, y: angle_off(relation, x - ax, y - ay) > 65.0  # noqa: E731
    for _ in range(rng.randint(1, 3)):  # more of the same kind, in other directions
        _put(objs, rng, kind, elsewhere)
    _distractors(objs, rng, _others(rng, [kind, anchor]), rng.randint(2, MAX_OBJECTS - len(objs)))
    return objs, Query("relation", kind, anchor=anchor, relation=relation), meant


def _row(objs, rng, kinds_for: Callable[[int], str], y: float, length: int) -> list[int]:
    spacing = rng.uniform(MIN_SEPARATION + 0.005, 0.34)
    span = (length - 1) * spacing
    if span > 2 * BOARD_LIMIT:
        raise _Resample("row too long")
    x0 = rng.uniform(-BOARD_LIMIT, BOARD_LIMIT - span)
    idx = []
    for k in range(length):
        x, yy = round(x0 + k * spacing, 4), round(y + rng.uniform(-0.01, 0.01), 4)
        if not _free(objs, x, yy):
            raise _Resample("row overlaps")
        objs.append(SynthObject(kinds_for(k), x, yy, _size(rng)))
        idx.append(len(objs) - 1)
    return idx


def _row_levels(rng: random.Random, n: int) -> list[float]:
    for _ in range(100):
        ys = sorted((round(rng.uniform(-0.85, 0.85), 3) for _ in range(n)), reverse=True)
        if all(a - b >= 0.3 for a, b in zip(ys, ys[1:])):
            return ys
    raise _Resample("rows do not fit")


def _off_rows(levels: list[float]) -> Callable[[float, float], bool]:
    return lambda x, y: all(abs(y - v) > ROW_CLEARANCE for v in levels)


def build_row_end(rng: random.Random):
    kind = rng.choice(KINDS)
    which = rng.choice(("leftmost", "rightmost"))
    levels = _row_levels(rng, rng.choice((1, 2)))
    objs: list[SynthObject] = []
    row = _row(objs, rng, lambda k: kind, levels[0], rng.randint(3, 6))
    if len(levels) > 1:  # a second, mixed row (at least one other kind, so not "a row of <kind>s")
        other = rng.choice([k for k in KINDS if k != kind])
        mix = _others(rng, []) + [kind]
        _row(objs, rng, lambda k: other if k == 0 else rng.choice(mix), levels[1], rng.randint(3, 6))
    for _ in range(rng.randint(1, 3)):  # the same kind off the row: "the leftmost <kind>" alone is not enough
        _put(objs, rng, kind, _off_rows(levels))
    _distractors(objs, rng, _others(rng, [kind]), rng.randint(0, 6), _off_rows(levels))
    return objs, Query("row_end", kind, which=which), row[0] if which == "leftmost" else row[-1]


def build_row_nth(rng: random.Random):
    levels = _row_levels(rng, rng.choice((2, 2, 3)))
    palette = rng.sample(KINDS, rng.randint(2, 5))
    objs: list[SynthObject] = []
    rows = [_row(objs, rng, lambda k: rng.choice(palette), y, rng.randint(3, 7)) for y in levels]
    which = rng.choice(("top", "bottom"))
    row = rows[0] if which == "top" else rows[-1]
    kind = rng.choice([objs[i].kind for i in row])
    matching = [i for i in row if objs[i].kind == kind]
    ordinal = rng.randint(1, min(len(matching), MAX_ORDINAL))
    between = lambda x, y: levels[-1] < y < levels[0] and _off_rows(levels)(x, y)  # noqa: E731
    _distractors(objs, rng, palette, rng.randint(0, 4), between)
    return objs, Query("row_nth", kind, which=which, ordinal=ordinal), matching[ordinal - 1]


BUILDERS = {"size": build_size, "row_end": build_row_end, "row_nth": build_row_nth, "relation": build_relation}


def draw_record(rng: random.Random, template: str, stats: dict | None = None, max_tries: int = 1000) -> SynthRecord:
    """One sound instruction of the template: resampled until the reader and the rule agree."""
    for _ in range(max_tries):
        try:
            objs, query, meant = BUILDERS[template](rng)
        except _Resample:
            _count(stats, "scene")
            continue
        text = realise(query, rng)
        if read_instruction(text) != query:
            raise AssertionError(f"the wording {text!r} reads as another query than {query}")  # a template bug
        if answers(query, objs) != [meant]:
            _count(stats, "not unique")
            continue
        return SynthRecord(text, tuple(objs), meant, template)
    raise RuntimeError(f"template {template} found no sound scene in {max_tries} draws")


def _count(stats: dict | None, why: str) -> None:
    if stats is not None:
        stats[why] = stats.get(why, 0) + 1


def split_sizes(total: int) -> tuple[int, int, int]:
    """train / dev / test in the paper's proportions (29465 / 4216 / 8416 for 42,097)."""
    if total < 3:
        raise BadInput(f"--size must be at least 3 (one instruction per split), got {total}")
    whole = sum(PAPER_SPLIT)
    dev = max(1, round(total * PAPER_SPLIT[1] / whole))
    test = max(1, round(total * PAPER_SPLIT[2] / whole))
    return total - dev - test, dev, test


def record_key(r: SynthRecord) -> str:
    return hashlib.sha1(json.dumps(r.to_json(), sort_keys=True).encode()).hexdigest()


def generate(total: int = sum(PAPER_SPLIT), seed: int = 0) -> tuple[dict[str, list[SynthRecord]], dict]:
    """{split: records} and stats; the same seed and total give the same records."""
    rng = random.Random(seed)
    stats: dict = {"resampled": {}}
    seen: set[str] = set()
    records: list[SynthRecord] = []
    while len(records) < total:
        r = draw_record(rng, TEMPLATES[len(records) % len(TEMPLATES)], stats["resampled"])
        key = record_key(r)
        if key in seen:  # the same scene and sentence twice: keep instructions unique
            _count(stats["resampled"], "duplicate")
            continue
        seen.add(key)
        records.append(r)
    rng.shuffle(records)
    n_train, n_dev, _ = split_sizes(total)
    splits = {"train": records[:n_train], "dev": records[n_train:n_train + n_dev], "test": records[n_train + n_dev:]}
    return splits, stats


def write_dataset(out_dir: Path, total: int = sum(PAPER_SPLIT), seed: int = 0) -> dict:
    """Write train/dev/test.jsonl and manifest.json; returns the manifest."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise BadInput(f"--out {out_dir} is a file; give a folder")
    t0, c0 = time.perf_counter(), time.process_time()
    splits, stats = generate(total, seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, recs in splits.items():
        write_synthetic(out_dir / f"{name}.jsonl", recs)
    manifest = {"seed": seed, "total": total, "counts": {k: len(v) for k, v in splits.items()},
                "templates": {t: sum(r.template == t for recs in splits.values() for r in recs) for t in TEMPLATES},
                "resampled": stats["resampled"], "seconds": time.perf_counter() - t0,
                "cpu_seconds": time.process_time() - c0,
                "rules": {"min_separation": MIN_SEPARATION, "size_range": list(SIZE_RANGE), "size_margin": SIZE_MARGIN,
                          "row_tol": ROW_TOL, "row_min": ROW_MIN, "cone_deg": CONE_DEG, "border_deg": BORDER_DEG}}
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return manifest


# ---- files ------------------------------------------------------------------------------------

def write_synthetic(path: Path | str, records: Iterable[SynthRecord]) -> int:
    return write_json_lines(path, records)


def _object(entry, k: int, fail) -> SynthObject:
    if not isinstance(entry, dict) or any(key not in entry for key in ("kind", "x", "y", "size")):
        raise fail(f"objects[{k}] must be an object with kind, x, y and size")
    if entry["kind"] not in KINDS:
        raise fail(f"objects[{k}].kind {entry['kind']!r} is not one of {', '.join(KINDS)}")
    vals = []
    for key in ("x", "y", "size"):
        v = entry[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise fail(f"objects[{k}].{key} must be a finite number, got {v!r}")
        vals.append(float(v))
    if abs(vals[0]) > 1.0 or abs(vals[1]) > 1.0:
        raise fail(f"objects[{k}] at ({vals[0]}, {vals[1]}) is outside the board [-1, 1] x [-1, 1]")
    if not SIZE_RANGE[0] <= vals[2] <= SIZE_RANGE[1]:
        raise fail(f"objects[{k}].size {vals[2]} is outside [{SIZE_RANGE[0]}, {SIZE_RANGE[1]}]")
    return SynthObject(entry["kind"], *vals)


def parse_synthetic_line(text: str, path: Path, line_no: int) -> SynthRecord:
    def fail(what: str) -> SyntheticFileError:
        return SyntheticFileError(f"{path}:{line_no}: {what}")

    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise fail(f"not valid JSON ({e.msg} at column {e.colno})") from None
    if not isinstance(obj, dict) or any(k not in obj for k in ("instruction", "objects", "start")):
        raise fail("each line must be a JSON object with instruction, objects and start "
                   "(write one with `cardbot data synthetic`)")
    if not isinstance(obj["instruction"], str) or not obj["instruction"].strip():
        raise fail("instruction must be a non-empty string")
    if not isinstance(obj["objects"], list) or not obj["objects"] or len(obj["objects"]) > MAX_OBJECTS:
        raise fail(f"objects must be a list of 1 to {MAX_OBJECTS} objects")
    objects = tuple(_object(e, k, fail) for k, e in enumerate(obj["objects"]))
    start = obj["start"]
    if not isinstance(start, list) or len(start) != 2 or not all(isinstance(v, (int, float)) for v in start):
        raise fail(f"start must be [x, y] in board units, got {start!r}")
    near = [i for i, o in enumerate(objects) if abs(o.x_board - start[0]) < 0.05 and abs(o.y_board - start[1]) < 0.05]
    if not near:
        raise fail(f"start {start} is not on an object (none within 0.05 board units)")
    answer = obj.get("answer", near[0])
    if not isinstance(answer, int) or not 0 <= answer < len(objects) or answer not in near:
        raise fail(f"answer {answer!r} is not the index of the object at start {start}")
    return SynthRecord(obj["instruction"], objects, answer, str(obj.get("template", "")))


def read_synthetic(path: Path | str) -> list[SynthRecord]:
    return read_json_lines(path, parse_synthetic_line, SyntheticFileError,
                           "no such file; write one with `cardbot data synthetic --out DIR`")


def check_record(r: SynthRecord) -> list[int]:
    """The answers the rule finds for a record read back from its words (sound: [r.answer])."""
    return answers(read_instruction(r.instruction), r.objects)
