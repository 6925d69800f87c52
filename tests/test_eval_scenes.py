"""`cardbot eval scenes FILE`: the scene-file reader's errors through the CLI, JSON metrics that
agree with one-at-a-time prediction, selections (no end), Blocks and card models."""

import json
import math

import pytest
import typer
from typer.testing import CliRunner

from cardbot.cli import eval_cmd
from cardbot.cli.common import new_app
from cardbot.data.cards_corpus import make_records
from cardbot.data.scenes import write_scenes
from cardbot.evaluate import TOLERANCE, metrics_json
from cardbot.model import card_identity as ci
from cardbot.paths import PROJECT_ROOT

BLOCKS_WEIGHTS = PROJECT_ROOT / "weights" / "blocks-lang-unet.pt"


def _app() -> typer.Typer:
    app = new_app("test")
    app.command("noop")(lambda: None)
    eval_cmd.register(app)
    return app


def _run(*args: str):
    return CliRunner().invoke(_app(), ["eval", *args])


@pytest.fixture(scope="module")
def card_model(tmp_path_factory):
    """A small card model trained for two epochs on generated scenes (fast, not good)."""
    from cardbot.training.cards_data import card_examples
    from cardbot.training.loop import TrainConfig, train

    d = tmp_path_factory.mktemp("cards")
    write_scenes(d / "train.jsonl", make_records(300, 0, "train"))
    write_scenes(d / "dev.jsonl", make_records(40, 1, "dev"))
    cfg = TrainConfig(epochs=2, batch_size=32, lr=5e-3, seed=0,
                      model=dict(channels=8, embed_dim=16, lstm_hidden=16, n_identities=26, end_offset=True))
    train(card_examples(d / "train.jsonl"), card_examples(d / "dev.jsonl"), d / "m.pt", cfg, progress=False,
          augmentable=[False] * 300, n_numbers=20, checkpoint_meta={"identity_encoding": ci.NAME})
    return d / "m.pt", d


def _by_hand(weights, records) -> dict:
    """TA computed line by line through predict(), the assistant's path."""
    from cardbot.evaluate import model_examples
    from cardbot.model.checkpoint import load_model
    from cardbot.model.predict import predict

    loaded = load_model(weights)
    examples, _ = model_examples(loaded, records)
    ok_start = ok_end = n_end = 0
    for e in examples:
        p = predict(loaded, e.instruction, e.objects)
        ok_start += all(abs(a - b) < TOLERANCE for a, b in zip(p.start_board, e.start_board))
        if e.end_board is not None:
            n_end += 1
            ok_end += all(abs(a - b) < TOLERANCE for a, b in zip(p.end_board, e.end_board))
    return {"n": len(examples), "start": ok_start / len(examples), "end": ok_end / n_end if n_end else None}


def test_json_metrics_match_line_by_line_prediction(card_model):
    weights, d = card_model
    records = make_records(60, 5, "heldout")
    write_scenes(d / "h.jsonl", records)
    r = _run("scenes", str(d / "h.jsonl"), "--weights", str(weights), "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout.strip().splitlines()[-1])
    hand = _by_hand(weights, records)
    assert res["n"] == hand["n"] == 60
    assert res["start"]["ta"] == pytest.approx(hand["start"])
    assert res["end"]["ta"] == pytest.approx(hand["end"])
    assert set(res["start"]) == {"mse", "ta", "mean_blocks"}


def test_selections_only_give_a_null_end_and_refusals_are_skipped(card_model, tmp_path):
    weights, _ = card_model
    lines = [r for r in make_records(80, 2, "train") if r.end_board is None][:5]
    assert lines, "the generator makes selections"
    refusal = {"instruction": "pick up the 7", "cards": [{"card": "7h", "x": 0, "y": 0}, {"card": "7c", "x": 0.5, "y": 0}],
               "start": None, "end": None, "refuse": "ambiguous: 2 cards fit"}
    path = tmp_path / "sel.jsonl"
    write_scenes(path, lines)
    with path.open("a") as f:
        f.write(json.dumps(refusal) + "\n")
    r = _run("scenes", str(path), "--weights", str(weights), "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["n"] == len(lines) and res["end"] is None
    assert "skipped 1 refusal" in r.stderr
    t = _run("scenes", str(path), "--weights", str(weights))  # the table says "-" for the end
    assert t.exit_code == 0 and "end" in t.stdout


def test_against_pairs_two_card_models_line_by_line_and_selections_have_no_end(card_model, tmp_path):
    weights, d = card_model
    records = make_records(40, 7, "heldout")
    write_scenes(d / "h2.jsonl", records)
    r = _run("scenes", str(d / "h2.jsonl"), "--weights", str(weights), "--against", str(weights), "--json")
    assert r.exit_code == 0, r.output
    c = json.loads(r.stdout.strip().splitlines()[-1])["against"]
    hand = _by_hand(weights, records)
    assert c["groups"] == hand["n"]  # a generated line is its own move
    assert c["start"]["ta"] == c["start"]["ta_other"] == pytest.approx(hand["start"]) and c["start"]["diff"] == 0
    sel = [x for x in make_records(80, 2, "train") if x.end_board is None][:4]
    write_scenes(tmp_path / "sel.jsonl", sel)
    r = _run("scenes", str(tmp_path / "sel.jsonl"), "--weights", str(weights), "--against", str(weights), "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout.strip().splitlines()[-1])["against"]["end"] is None


def test_metrics_json_nulls_a_missing_end():
    nan = float("nan")
    m = {"n": 2, "start": {"mse": 0.0, "ta": 1.0, "mean_blocks": 0.0}, "end": {"mse": nan, "ta": nan, "mean_blocks": nan}}
    assert metrics_json(m)["end"] is None
    m["end"] = {"mse": 0.1, "ta": 0.5, "mean_blocks": 1.0}
    assert metrics_json(m)["end"] == m["end"]


@pytest.mark.parametrize("content, message", [
    ('{"instruction": "pick up the 7"', "bad.jsonl:1: not valid JSON"),
    ('{"instruction": "x", "cards": [{"card": "7h", "x": 0, "y": 0}], "start": [0.5, 0.5], "end": null}',
     "is not on a card"),
    ('{"instruction": "x", "cards": [{"card": "1z", "x": 0, "y": 0}], "start": [0, 0], "end": null}', "cards[0]"),
    ('{"instruction": "x", "cards": [], "start": [0, 0], "end": null}', "non-empty list"),
    ('{"cards": [{"card": "7h", "x": 0, "y": 0}], "start": [0, 0], "end": null}', "missing key 'instruction'"),
    ("", "the file is empty"),
])
def test_bad_scene_files_are_one_clear_line(tmp_path, content, message):
    path = tmp_path / "bad.jsonl"
    path.write_text(content + "\n")
    r = _run("scenes", str(path), "--weights", str(BLOCKS_WEIGHTS))
    assert r.exit_code == 2, r.output
    assert message in r.output and "error:" in r.output
    assert "Traceback" not in r.output


def test_missing_file_only_refusals_and_bad_weights(tmp_path):
    r = _run("scenes", str(tmp_path / "nope.jsonl"))
    assert r.exit_code == 2 and "no such scene file" in r.output
    path = tmp_path / "ref.jsonl"
    path.write_text(json.dumps({"instruction": "pick up the 7", "cards": [{"card": "7h", "x": 0, "y": 0}],
                                "start": None, "end": None, "refuse": "no card fits"}) + "\n")
    r = _run("scenes", str(path), "--weights", str(BLOCKS_WEIGHTS))
    assert r.exit_code == 2 and "every line is a refusal" in r.output
    good = tmp_path / "good.jsonl"
    write_scenes(good, make_records(3, 0, "train"))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"nope")
    r = _run("scenes", str(good), "--weights", str(bad))
    assert r.exit_code == 2 and "not a loadable weights file" in r.output and "Traceback" not in r.output


def test_blocks_model_reads_card_scenes_as_the_assistant_does(tmp_path):
    """The shipped Blocks model scores card scenes through adapt_instruction (card -> block,
    rank channels): plain "card N" moves are within its skill."""
    cards = [{"card": "3h", "x": -0.5, "y": 0.0}, {"card": "5s", "x": 0.0, "y": 1 / 6}, {"card": "9d", "x": 0.5, "y": -1 / 3},
             {"card": "Kc", "x": -1 / 3, "y": 0.5}]
    lines = [("move card 3 to the left of card 5", [-0.5, 0.0], [-1 / 6, 1 / 6]),
             ("put card 9 above card 5", [0.5, -1 / 3], [0.0, 1 / 3]),
             ("place the king below card 9", [-1 / 3, 0.5], [0.5, -0.5]),
             ("move card 5 to the right of card 9", [0.0, 1 / 6], [2 / 3, -1 / 3])]
    path = tmp_path / "b.jsonl"
    path.write_text("".join(json.dumps({"instruction": t, "cards": cards, "start": s, "end": e}) + "\n" for t, s, e in lines))
    r = _run("scenes", str(path), "--weights", str(BLOCKS_WEIGHTS), "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["n"] == 4 and res["start"]["ta"] == 1.0
    assert res["end"]["ta"] >= 0.75
    assert res == _json_of(r)


def _json_of(r) -> dict:
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_eval_blocks_with_a_card_model_reads_blocks_as_cards(card_model, tmp_path):
    from test_train import make_files

    from cardbot.data.blocks import load_blocks

    weights, _ = card_model
    _, dev_file = make_files(tmp_path, n_train=1, n_dev=1)
    r = _run("blocks", str(dev_file), "--weights", str(weights), "--json")
    assert r.exit_code == 0, r.output
    res = _json_of(r)
    assert res["n"] == len(load_blocks(dev_file))
    assert not math.isnan(res["end"]["ta"])


def test_default_weights_for_scenes_are_the_card_model_when_shipped(tmp_path, monkeypatch):
    import cardbot.paths as paths

    monkeypatch.setattr(paths, "weights_dir", lambda: tmp_path)
    assert eval_cmd.resolve_weights(None, "", eval_cmd.DEFAULT_CARDS_WEIGHTS).name == "blocks-lang-unet.pt"
    (tmp_path / "cardbot-lang-unet.pt").write_bytes(b"x")
    assert eval_cmd.resolve_weights(None, "", eval_cmd.DEFAULT_CARDS_WEIGHTS).name == "cardbot-lang-unet.pt"
    assert eval_cmd.resolve_weights(None, "").name == "blocks-lang-unet.pt"  # eval blocks keeps the Blocks model
    assert eval_cmd.resolve_weights(tmp_path / "w.pt", "") == tmp_path / "w.pt"


def test_ta_by_group_adds_up_to_the_line_by_line_ta(card_model):
    from cardbot.evaluate import model_examples, ta_by_group
    from cardbot.model.checkpoint import load_model

    weights, _ = card_model
    records = make_records(60, 5, "heldout")
    loaded = load_model(weights)
    examples, _ = model_examples(loaded, records)
    start_kind = [r.extra["intent"]["card"]["kind"] for r in records]
    by_start, by_end = ta_by_group(loaded.model, loaded.vocab, examples, start_kind, ["all"] * len(records))
    hand = _by_hand(weights, records)
    assert sum(n for n, _ in by_start.values()) == 60 and len(by_start) >= 3
    assert sum(r for _, r in by_start.values()) / 60 == pytest.approx(hand["start"])
    n_end, right_end = by_end["all"]
    assert n_end == sum(e.end_board is not None for e in examples) and right_end / n_end == pytest.approx(hand["end"])


def test_by_phrasing_gives_each_phrasing_the_ta_of_the_lines_made_with_it(card_model, tmp_path):
    from cardbot.data.cards_text import CATALOGUE

    weights, _ = card_model
    records = make_records(60, 5, "heldout")
    path = tmp_path / "h.jsonl"
    write_scenes(path, records)
    r = _run("scenes", str(path), "--weights", str(weights), "--json", "--by-phrasing")
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout.strip().splitlines()[-1])
    rows = res["by_phrasing"]
    assert set(rows) == {t for rec in records for t in rec.extra["template"]}
    frame = next(t for t in rows if t.startswith(("frame:", "select:")))  # every line has one frame
    assert sum(rows[t]["n"] for t in rows if t.startswith(("frame:", "select:", "lineup:"))) == 60
    common_heldout = max(rows, key=lambda t: rows[t]["n"] if CATALOGUE.get(t) else -1)
    for pid in (frame, common_heldout):
        lines = [rec for rec in records if pid in rec.extra["template"]]
        hand = _by_hand(weights, lines)
        assert rows[pid]["n"] == len(lines) and rows[pid]["start_ta"] == pytest.approx(hand["start"])
        assert rows[pid]["end_ta"] == (pytest.approx(hand["end"]) if hand["end"] is not None else None)
        assert rows[pid]["heldout"] is CATALOGUE.get(pid, False)
    ends = [row["end_ta"] if row["end_ta"] is not None else 2.0 for row in rows.values()]
    assert ends == sorted(ends)  # worst end first
    t = _run("scenes", str(path), "--weights", str(weights), "--by-phrasing")
    assert t.exit_code == 0 and "TA by phrasing" in t.stdout and frame.split(":")[0] in t.stdout


def test_by_phrasing_needs_lines_that_say_their_phrasings(tmp_path):
    path = tmp_path / "typed.jsonl"
    path.write_text(json.dumps({"instruction": "pick up the 7", "cards": [{"card": "7h", "x": 0, "y": 0}],
                                "start": [0, 0], "end": None}) + "\n")
    r = _run("scenes", str(path), "--by-phrasing")
    assert r.exit_code != 0
    assert "typed.jsonl:1" in r.output and "--by-phrasing needs lines from `cardbot data cards`" in r.output
    assert "Traceback" not in r.output
