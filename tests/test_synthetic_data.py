"""The diagnostic synthetic dataset: templates, the answer rule, uniqueness, files, the CLI."""

from __future__ import annotations

import json
import random

import pytest
from typer.testing import CliRunner

from cardbot.cli.common import new_app
from cardbot.cli.data_synthetic_cmd import add_to
from cardbot.data.synthetic import (BUILDERS, MAX_OBJECTS, MIN_SEPARATION, SIZE_RANGE, SynthObject, SynthRecord,
                                    SyntheticFileError, answers, check_record, draw_record, find_rows, generate,
                                    read_synthetic, split_sizes, write_dataset, write_synthetic)
from cardbot.data.synthetic_templates import (KINDS, TEMPLATES, InstructionUnreadable, Query, read_instruction,
                                              realise)

WATCHDOG_S = 120


def o(kind, x, y, size=2.0):
    return SynthObject(kind, x, y, size)


# ---- templates and the reader --------------------------------------------------------------

@pytest.mark.parametrize("text, query", [
    ("pick the largest apple", Query("size", "apple", which="largest")),
    ("Grab the tiniest one of the tomatoes, please", Query("size", "tomato", which="smallest")),
    ("pick the leftmost banana from the row of bananas", Query("row_end", "banana", which="leftmost")),
    ("take the pear at the right end of the row of pears", Query("row_end", "pear", which="rightmost")),
    ("pick the 3rd onion from the top row", Query("row_nth", "onion", which="top", ordinal=3)),
    ("choose the second lemon in the lowest row", Query("row_nth", "lemon", which="bottom", ordinal=2)),
    ("pick the carrot to the left of the potato", Query("relation", "carrot", anchor="potato", relation="left")),
    ("lift the cucumber that is beneath the eggplant", Query("relation", "cucumber", anchor="eggplant", relation="below")),
    ("robot, get the orange above the pepper", Query("relation", "orange", anchor="pepper", relation="above")),
])
def test_reader_reads_each_template(text, query):
    assert read_instruction(text) == query


@pytest.mark.parametrize("text", ["pick the thing", "pick the apple", "pick the apple left of the pear and above the onion",
                                  "pick the leftmost apple from the row of pears"])
def test_reader_refuses_what_it_cannot_read(text):
    with pytest.raises(InstructionUnreadable):
        read_instruction(text)


def test_every_wording_reads_back_and_varies():
    rng = random.Random(1)
    queries = [Query("size", "apple", which="largest"), Query("row_end", "potato", which="rightmost"),
               Query("row_nth", "pepper", which="top", ordinal=4),
               Query("relation", "lemon", anchor="onion", relation="right")]
    for q in queries:
        texts = {realise(q, rng) for _ in range(200)}
        assert len(texts) >= 20  # paraphrases, not one fixed string
        assert all(read_instruction(t) == q for t in texts)


def test_generated_records_cover_templates_and_obey_scene_rules():
    splits, _ = generate(200, seed=3)
    records = [r for recs in splits.values() for r in recs]
    assert {r.template for r in records} == set(TEMPLATES)
    for r in records:
        assert 1 <= len(r.objects) <= MAX_OBJECTS
        assert len({x.kind for x in r.objects}) <= 12 and {x.kind for x in r.objects} <= set(KINDS)
        assert all(SIZE_RANGE[0] <= x.size <= SIZE_RANGE[1] for x in r.objects)
        pts = [x.position_board for x in r.objects]
        assert all((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 >= MIN_SEPARATION ** 2 - 1e-9
                   for i, a in enumerate(pts) for b in pts[i + 1:])
        assert check_record(r) == [r.answer]  # exactly one answer, the labelled one


# ---- the answer rule and the uniqueness check --------------------------------------------------

def test_rule_largest_and_near_tie():
    scene = [o("apple", 0, 0, 2.9), o("apple", 0.5, 0, 1.2), o("pear", -0.5, 0, 3.0)]
    assert answers(Query("size", "apple", which="largest"), scene) == [0]
    assert answers(Query("size", "apple", which="smallest"), scene) == [1]
    tie = scene + [o("apple", 0, 0.5, 2.85)]  # within the margin of the largest: two answers
    assert sorted(answers(Query("size", "apple", which="largest"), tie)) == [0, 3]


def test_rule_rows_and_ordinals():
    top = [o("apple", -0.6, 0.6), o("pear", -0.3, 0.61), o("apple", 0.0, 0.59), o("apple", 0.3, 0.6)]
    low = [o("pear", -0.5, -0.4), o("pear", -0.2, -0.41), o("pear", 0.1, -0.4)]
    scene = top + low + [o("pear", 0.7, 0.1)]
    assert find_rows(scene) == [[0, 1, 2, 3], [4, 5, 6]]
    assert answers(Query("row_nth", "apple", which="top", ordinal=2), scene) == [2]
    assert answers(Query("row_nth", "apple", which="top", ordinal=4), scene) == []  # only three apples there
    assert answers(Query("row_end", "pear", which="leftmost"), scene) == [4]  # the pear off the row does not count
    assert answers(Query("row_end", "pear", which="rightmost"), scene) == [6]
    assert answers(Query("row_end", "apple", which="leftmost"), scene) == []  # the top row is mixed


def test_rule_relation_cone_and_doubt():
    scene = [o("orange", 0, 0), o("apple", -0.5, 0.1), o("apple", 0.5, 0.0), o("apple", 0.0, -0.6)]
    assert answers(Query("relation", "apple", anchor="orange", relation="left"), scene) == [1]
    assert answers(Query("relation", "apple", anchor="orange", relation="below"), scene) == [3]
    doubtful = scene + [o("apple", -0.4, -0.4)]  # 45 degrees: left? below? both directions doubt it
    assert answers(Query("relation", "apple", anchor="orange", relation="left"), doubtful) == [1, 4]


def test_uniqueness_check_catches_a_duplicate_answer():
    # a sound record, then a second apple as large: the check must see two answers
    scene = (o("apple", 0, 0, 2.9), o("apple", 0.5, 0, 1.2), o("lemon", -0.5, 0, 2.0))
    good = SynthRecord("pick the largest apple", scene, 0, "size")
    assert check_record(good) == [0]
    dup = SynthRecord("pick the largest apple", scene + (o("apple", 0, 0.6, 2.9),), 0, "size")
    assert check_record(dup) == [0, 3]
    second_row = SynthRecord("pick the leftmost pear from the row of pears",
                             tuple(o("pear", -0.6 + 0.3 * k, y) for y in (0.5, -0.5) for k in range(3)), 0, "row_end")
    assert len(check_record(second_row)) == 2  # two rows of pears: which row?


def test_generator_resamples_unsound_scenes(monkeypatch):
    """A builder whose first scenes have two equally good answers: draw_record must skip them."""
    calls = {"n": 0}

    def builder(rng):
        calls["n"] += 1
        ambiguous = calls["n"] <= 3
        scene = [o("apple", 0, 0, 2.9), o("apple", 0.5, 0, 2.9 if ambiguous else 1.0), o("pear", -0.5, 0, 2.0)]
        return scene, Query("size", "apple", which="largest"), 0

    monkeypatch.setitem(BUILDERS, "size", builder)
    stats: dict = {}
    r = draw_record(random.Random(0), "size", stats)
    assert calls["n"] == 4 and stats == {"not unique": 3}
    assert r.objects[1].size == 1.0 and check_record(r) == [0]


# ---- determinism, splits and files -----------------------------------------------------------

def test_deterministic_per_seed():
    a, _ = generate(40, seed=7)
    b, _ = generate(40, seed=7)
    c, _ = generate(40, seed=8)
    assert [r.to_json() for r in a["train"]] == [r.to_json() for r in b["train"]]
    assert [r.to_json() for r in a["train"]] != [r.to_json() for r in c["train"]]


def test_split_sizes_follow_the_paper():
    assert split_sizes(42097) == (29465, 4216, 8416)
    assert split_sizes(100) == (70, 10, 20)
    with pytest.raises(Exception):
        split_sizes(2)


def test_file_round_trip(tmp_path):
    splits, _ = generate(30, seed=2)
    path = tmp_path / "x.jsonl"
    write_synthetic(path, splits["train"])
    back = read_synthetic(path)
    assert [r.to_json() for r in back] == [r.to_json() for r in splits["train"]]
    assert all(check_record(r) == [r.answer] for r in back)


@pytest.mark.parametrize("line, what", [
    ("{not json", "not valid JSON"),
    ('{"instruction": "pick", "objects": []}', "instruction, objects and start"),
    ('{"instruction": "pick the apple", "objects": [{"kind": "rock", "x": 0, "y": 0, "size": 2}], "start": [0, 0]}', "rock"),
    ('{"instruction": "pick the apple", "objects": [{"kind": "apple", "x": 0, "y": 0, "size": 9}], "start": [0, 0]}', "size"),
    ('{"instruction": "pick the apple", "objects": [{"kind": "apple", "x": 0, "y": 0, "size": 2}], "start": [0.5, 0]}',
     "not on an object"),
])
def test_bad_lines_name_file_and_line(tmp_path, line, what):
    path = tmp_path / "bad.jsonl"
    path.write_text(line + "\n")
    with pytest.raises(SyntheticFileError, match=what) as e:
        read_synthetic(path)
    assert f"{path}:1" in str(e.value)


def test_cli_writes_the_splits(tmp_path):
    app = new_app("data")
    add_to(app)
    app.command("other")(lambda: None)  # a group with two commands keeps "synthetic" as a subcommand
    r = CliRunner().invoke(app, ["synthetic", "--out", str(tmp_path / "d"), "--seed", "5", "--size", "100"])
    assert r.exit_code == 0, r.output
    counts = {s: len(read_synthetic(tmp_path / "d" / f"{s}.jsonl")) for s in ("train", "dev", "test")}
    assert counts == {"train": 70, "dev": 10, "test": 20}
    manifest = json.loads((tmp_path / "d" / "manifest.json").read_text())
    assert manifest["counts"] == counts and manifest["seed"] == 5
    again = write_dataset(tmp_path / "e", 100, 5)
    assert again["counts"] == counts
    assert (tmp_path / "d" / "test.jsonl").read_text() == (tmp_path / "e" / "test.jsonl").read_text()


def test_cli_refuses_a_file_as_out(tmp_path):
    app = new_app("data")
    add_to(app)
    app.command("other")(lambda: None)
    f = tmp_path / "f"
    f.write_text("x")
    r = CliRunner().invoke(app, ["synthetic", "--out", str(f), "--size", "10"])
    assert r.exit_code == 2 and "is a file" in r.output
