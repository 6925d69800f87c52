"""The scene file format: round trip, the example file, and one clear error per kind of mistake."""

import json
from pathlib import Path

import pytest

from cardbot.data.scenes import PlacedCard, SceneFileError, SceneRecord, read_scenes, to_examples, write_scenes
from cardbot.errors import BadInput

SAMPLE = Path(__file__).resolve().parents[1] / "examples" / "scenes" / "cards-sample.jsonl"
GOOD = {"instruction": "move the 3 left of the queen", "cards": [{"card": "3h", "x": 0.1, "y": -0.2},
                                                               {"card": "Qs", "x": 0.5, "y": 0.5}],
        "start": [0.1, -0.2], "end": [0.3333, 0.5]}


def _write(tmp_path, *lines) -> Path:
    path = tmp_path / "scenes.jsonl"
    path.write_text("\n".join(line if isinstance(line, str) else json.dumps(line) for line in lines) + "\n")
    return path


def test_round_trip_keeps_cards_labels_and_extra_keys(tmp_path):
    records = [SceneRecord("pick up the 10 of hearts", (PlacedCard("10h", 0.25, -0.5), PlacedCard("As", -0.1, 0.0)),
                           (0.25, -0.5), None, extra={"template": ["select:pick up {c}"], "heldout": False}),
               SceneRecord("move the 7 to the middle", (PlacedCard("7c", 0.0, 0.5), PlacedCard("7d", 0.5, 0.5)),
                           None, None, refuse="ambiguous: 2 cards fit"),
               SceneRecord("slide the ace up one space", (PlacedCard("As", -0.1, 0.0),), (-0.1, 0.0), (-0.1, 1 / 6))]
    path = tmp_path / "out.jsonl"
    assert write_scenes(path, records) == 3
    back = read_scenes(path)
    assert back == records
    assert back[0].extra == {"template": ["select:pick up {c}"], "heldout": False}
    assert back[1].refuse.startswith("ambiguous")
    assert back[2].end_board == (-0.1, 1 / 6)


def test_codes_are_canonical_and_blank_lines_are_skipped(tmp_path):
    line = dict(GOOD, cards=[{"card": "th", "x": 0.1, "y": -0.2}, {"card": "qS", "x": 0.5, "y": 0.5}])
    records = read_scenes(_write(tmp_path, "", line, "   "))
    assert [c.code for c in records[0].cards] == ["10h", "Qs"]


def test_the_example_file_reads_and_is_held_out():
    records = read_scenes(SAMPLE)
    assert len(records) == 20
    assert all(r.extra["heldout"] for r in records)


def test_to_examples_gives_model_examples():
    records = read_scenes(SAMPLE)
    examples = to_examples(records, card_size_board=0.14, source="sample")
    assert len(examples) == 20
    e = examples[0]
    assert e.start_board == records[0].start_board and len(e.objects) == len(records[0].cards)
    assert len(e.objects[0].identity) == 52 and sum(e.objects[0].identity) == 1.0


@pytest.mark.parametrize("line, message", [
    ("{not json", "not valid JSON"),
    ("[1, 2]", "must be a JSON object"),
    ({k: v for k, v in GOOD.items() if k != "start"}, "missing key 'start'"),
    ({k: v for k, v in GOOD.items() if k != "cards"}, "missing key 'cards'"),
    (dict(GOOD, instruction="  "), "instruction must be a non-empty string"),
    (dict(GOOD, cards=[]), "cards must be a non-empty list"),
    (dict(GOOD, cards=[{"card": "1h", "x": 0.1, "y": -0.2}]), "bad card code '1h'"),
    (dict(GOOD, cards=[{"card": "3x", "x": 0.1, "y": -0.2}]), "bad card code '3x'"),
    (dict(GOOD, cards=[{"card": 3, "x": 0.1, "y": -0.2}]), "must be a string"),
    (dict(GOOD, cards=[{"card": "3h", "y": -0.2}]), "has no 'x' key"),
    (dict(GOOD, cards=[{"card": "3h", "x": 1.5, "y": -0.2}]), "outside the board"),
    (dict(GOOD, cards=[{"card": "3h", "x": "0.1", "y": -0.2}]), "must be a finite number"),
    (dict(GOOD, cards=[{"card": "3h", "x": 0.1, "y": -0.2}, {"card": "3H", "x": 0.5, "y": 0.5}]), "appears twice"),
    (dict(GOOD, start=[0.7, 0.7]), "is not on a card"),
    (dict(GOOD, start=None), "start is null"),
    (dict(GOOD, start=[0.1]), "must be a pair of numbers"),
    (dict(GOOD, end="left"), "end must be a pair of numbers"),
    (dict(GOOD, end=[0.2, 1.2]), "outside the board"),
    (dict(GOOD, end=[True, 0.1]), "must be a finite number"),
    (dict(GOOD, refuse="ambiguous"), "must have \"start\": null"),
    (dict(GOOD, start=None, end=None, refuse=""), "refuse must be a non-empty string"),
])
def test_each_mistake_names_file_line_and_problem(tmp_path, line, message):
    path = _write(tmp_path, GOOD, line)  # the bad line is line 2
    with pytest.raises(SceneFileError) as e:
        read_scenes(path)
    assert f"{path}:2:" in str(e.value)
    assert message in str(e.value)
    assert isinstance(e.value, BadInput)


def test_empty_and_missing_files(tmp_path):
    empty = tmp_path / "empty.jsonl"
    empty.write_text("\n\n")
    with pytest.raises(SceneFileError, match="empty"):
        read_scenes(empty)
    with pytest.raises(SceneFileError, match="no such scene file"):
        read_scenes(tmp_path / "nope.jsonl")
    binary = tmp_path / "bin.jsonl"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(SceneFileError, match="not UTF-8"):
        read_scenes(binary)


def test_the_hand_typed_examples_agree_with_the_rule_based_solver():
    """examples/scenes/hand-typed.jsonl was labelled by hand; the solver (which never saw those labels)
    gives the same start and end on every line it can answer."""
    from cardbot.data.cards_solver import solve

    records = read_scenes(SAMPLE.with_name("hand-typed.jsonl"))
    answered = 0
    for r in records:
        a = solve(r.instruction, r.cards)
        if a is None:
            continue
        answered += 1
        assert a.start == pytest.approx(r.start_board, abs=1e-3), r.instruction
        assert (a.end is None) == (r.end_board is None), r.instruction
        if a.end is not None:
            assert a.end == pytest.approx(r.end_board, abs=1e-3), r.instruction
    assert len(records) == 21 and answered >= 20
