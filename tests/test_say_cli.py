"""`cardbot say` through the real CLI: dry run, the simulated arm on the virtual tabletop, and
every refusal and error (clear message, non-zero exit, nothing moved)."""

import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cardbot.assistant import default_weights_path, virtual_calibration
from cardbot.calibration import save_calibration
from cardbot.cli.app import app
from cardbot.sim.tabletop import default_camera

ROOT = Path(__file__).resolve().parent.parent


def _weights() -> Path | None:
    """The weights the scenarios below were chosen with (CARDBOT_TEST_WEIGHTS overrides): the
    model decides, so a scenario that plans with one model may be refused by another."""
    for candidate in (os.environ.get("CARDBOT_TEST_WEIGHTS", ""), str(default_weights_path())):
        if candidate and Path(candidate).is_file():
            return Path(candidate)
    return None


WEIGHTS = _weights()
needs_weights = pytest.mark.skipif(WEIGHTS is None, reason="no trained Lang-UNet weights in weights/")
SEEDS = (8, 1, 3, 4, 2, 5)
MOVES = ("a little to the right", "a little to the left", "up a bit", "down a bit", "to the center")
RELATIONS = ("to the left of", "to the right of", "above", "below")
_found: dict = {}


def _candidates(bot):
    ranks = [c.code[:-1] for c in bot.source.scene.cards]
    for r in ranks:
        yield from (f"move the {r} {how}" for how in MOVES)
        yield from (f"put the {r} {rel} the {o}" for o in ranks if o != r for rel in RELATIONS)


def planned_scenario() -> list[str]:
    """`say` arguments (camera, instruction) that the model turns into a valid plan in dry run.
    The model chooses pick and place (and the weights may still be training), so the scenario is
    searched for among plain instructions about the cards dealt, not assumed; the tests then check
    what the pipeline does with it."""
    if "args" not in _found:
        from cardbot.assistant import Assistant, AssistantConfig

        _found["args"] = None
        for seed in SEEDS:
            with Assistant(AssistantConfig(camera=f"sim:{seed}", weights=str(WEIGHTS))) as bot:
                text = next((t for t in _candidates(bot) if bot.say(t).refusal is None), None)
            if text is not None:
                _found["args"] = ["say", text, "--camera", f"sim:{seed}"]
                break
    if _found["args"] is None:
        pytest.skip(f"these weights refuse every plain instruction on deals {SEEDS}")
    return _found["args"]


@pytest.fixture()
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("CARDBOT_HOME", str(tmp_path / "home"))
    for var in ("CARDBOT_CAMERA", "CARDBOT_ARM", "CARDBOT_WEIGHTS", "CARDBOT_CALIBRATION", "CARDBOT_DEBUG"):
        monkeypatch.delenv(var, raising=False)
    return tmp_path / "home"


def run(*args):
    return CliRunner().invoke(app, list(args) + ([] if "--weights" in args or WEIGHTS is None
                                                  else ["--weights", str(WEIGHTS)]))


def interactions(home: Path) -> list[tuple]:
    db = home / "sessions.db"
    if not db.exists():
        return []
    with sqlite3.connect(db) as conn:
        return conn.execute("SELECT instruction, refusal, verification_error_mm FROM interactions").fetchall()


@needs_weights
def test_say_and_detect_see_the_same_virtual_table(home):
    """A new user runs `cardbot detect`, then names a card it listed: say must see that table."""
    said = json.loads(run("say", "move the 5 one space left", "--json").stdout.strip().splitlines()[-1])
    seen = json.loads(CliRunner().invoke(app, ["detect", "--json"]).stdout)
    assert sorted(d["card"] for d in said["detections"]) == sorted(d["card"] for d in seen)
    for a, b in zip(sorted(said["detections"], key=lambda d: d["card"]), sorted(seen, key=lambda d: d["card"])):
        assert np.hypot(*np.subtract(a["center_mm"], b["center_mm"])) < 1.0


@needs_weights
def test_dry_run_json_plans_and_moves_nothing(home, tmp_path):
    overlay = tmp_path / "o.png"
    args = planned_scenario()
    r = run(*args, "--json", "--overlay", str(overlay))
    assert r.exit_code == 0, r.output
    obj = json.loads(r.stdout.strip().splitlines()[-1])
    assert obj["instruction"] == args[1]
    assert obj["refusal"] is None
    assert obj["pick"]["card"][:-1] == args[1].split()[2]  # the card named ("move the 5 ...")
    assert [d["card"] for d in obj["detections"]].count(obj["pick"]["card"]) == 1
    assert all(set(d) >= {"card", "center_px", "corners_px", "angle_deg", "confidence", "flags"}
               for d in obj["detections"])
    assert len(obj["place"]["target_mm"]) == 2 and len(obj["place"]["target_board"]) == 2
    assert [w["label"] for w in obj["plan"]] == ["above pick", "pick", "lift", "above place", "place",
                                                 "release", "retreat"]
    assert obj["result"] == {"mode": "dry-run", "moved": False, "ok": True}
    assert "dry run" in r.output and "nothing moves" in r.output
    assert overlay.stat().st_size > 10_000
    assert interactions(home) == [(args[1], None, None)]


@needs_weights
def test_default_is_virtual_tabletop_dry_run_with_table(home):
    r = run("say", "move the 5 a little to the right")
    assert r.exit_code in (0, 2), r.output  # the model may refuse this deal; the defaults must work
    assert "cards seen" in r.output and "virtual tabletop" in r.output and "dry run" in r.output


@needs_weights
def test_sim_arm_moves_the_card_and_verifies(home):
    r = run(*planned_scenario(), "--arm", "sim", "--yes", "--json")
    assert r.exit_code == 0, r.output
    obj = json.loads(r.stdout.strip().splitlines()[-1])
    res = obj["result"]
    assert res["mode"] == "sim" and res["moved"] and res["ok"] and res["steps_done"] == 7
    v = res["verification"]
    assert v["found"], v
    # the card was seen again where it was meant to go (the detector and the cup are each off a little)
    assert v["error_mm"] < 8.0
    moved_mm = np.hypot(*np.subtract(v["center_mm"], obj["pick"]["center_mm"]))
    planned_mm = np.hypot(*np.subtract(obj["place"]["target_mm"], obj["pick"]["center_mm"]))
    assert planned_mm > 20 and moved_mm == pytest.approx(planned_mm, abs=10.0)  # it really moved there
    rows = interactions(home)
    assert len(rows) == 1 and rows[0][2] == pytest.approx(v["error_mm"])


@needs_weights
def test_sim_arm_without_yes_and_no_terminal_does_not_move(home):
    r = run(*planned_scenario(), "--arm", "sim")
    assert r.exit_code == 1, r.output
    assert "pass --yes" in r.output and "not done" in r.output


@pytest.mark.parametrize("text,match", [("", "empty"), ("   ", "empty"), ("move " * 80, "too long"),
                                        ("move\x07 the 5", "control")])
def test_bad_text_is_refused_before_anything_loads(home, text, match):
    r = run("say", text, "--weights", "/nonexistent.pt")  # weights are not even looked at
    assert r.exit_code == 2 and match in r.output and "Traceback" not in r.output
    assert interactions(home) == []


def test_non_utf8_bytes_through_a_real_process(home):
    env = dict(os.environ, CARDBOT_HOME=str(home), PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-m", "cardbot", "say", b"move the \xff\xfe 5"], capture_output=True,
                       env=env, timeout=60)
    assert p.returncode == 2, p.stderr
    assert b"not text" in p.stderr and b"Traceback" not in p.stderr


@needs_weights
def test_unknown_words_warned_and_all_unknown_refused(home):
    r = run("say", "xyzzy plugh frobnicate", "--camera", "sim:8")
    assert r.exit_code == 2 and "don't know any of these words: xyzzy, plugh, frobnicate" in r.output
    r = run("say", "move the 5 up pronto", "--camera", "sim:8")
    assert "does not know" in r.output and "pronto" in r.output


@needs_weights
def test_named_card_not_on_table(home):
    r = run("say", "move card 7 one space left", "--camera", "sim:8", "--json")
    assert r.exit_code == 2
    obj = json.loads(r.stdout.strip().splitlines()[-1])
    assert obj["refusal"].startswith("I don't see card 7: the table has ") and "7" not in obj["refusal"][34:]
    assert obj["pick"] is None and obj["plan"] == []
    assert obj["refusal_kind"] == "card_not_seen"


@needs_weights
def test_a_question_and_a_swap_are_refused_with_the_table_shown_and_logged(home):
    # the model gives a pick and a place for any sentence: these must not reach it
    r = run("say", "What cards do you see?", "--camera", "sim:8", "--json")
    assert r.exit_code == 2, r.output
    obj = json.loads(r.stdout.strip().splitlines()[-1])
    assert obj["refusal_kind"] == "question" and "reads as a question" in obj["refusal"]
    assert obj["detections"] and obj["pick"] is None and obj["plan"] == []
    r = run("say", "ok, swap the 5 and the king", "--camera", "sim:8", "--arm", "sim", "--yes")
    assert r.exit_code == 2 and "cannot swap two" in r.output and "Traceback" not in r.output
    assert [row[1] is not None for row in interactions(home)] == [True, True]  # both logged, as refusals
    r = run("say", "how about moving the 5 one space up", "--camera", "sim:8", "--json")  # a request, not a question
    assert json.loads(r.stdout.strip().splitlines()[-1])["refusal_kind"] != "question"


@needs_weights
def test_two_cards_of_one_rank(home):
    # seed 19's deal has two tens: "the 10" does not say which (a Blocks model sees both as block 10;
    # a card model could pick either, so the rule-based reader's "ambiguous" makes cardbot refuse)
    for text in ("move the 10 to the center", "move card 10 to the left of the 5"):
        r = run("say", text, "--camera", "sim:19")
        assert r.exit_code == 2, r.output
        assert ("more than one card fits" in r.output or "two cards match" in r.output) and "say which" in r.output
    r = run("say", "move the 10 of hearts to the center", "--camera", "sim:19", "--json")
    assert json.loads(r.stdout.strip().splitlines()[-1])["refusal"] is None or "fits" not in r.output


@needs_weights
def test_no_cards_seen(home, tmp_path):
    import cv2

    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((720, 1280, 3), (40, 110, 40), np.uint8))
    cal = save_calibration(virtual_calibration(default_camera()), tmp_path)
    r = run("say", "move the 5 left", "--camera", str(blank), "--calibration", str(cal))
    assert r.exit_code == 2 and "don't see any cards" in r.output


@needs_weights
def test_no_calibration_and_corrupt_calibration(home, tmp_path):
    import cv2

    frame = tmp_path / "f.png"
    cv2.imwrite(str(frame), np.full((720, 1280, 3), 90, np.uint8))
    r = run("say", "move the 5 left", "--camera", str(frame))
    assert r.exit_code == 4 and "no calibration" in r.output
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    r = run("say", "move the 5 left", "--calibration", str(bad))
    assert r.exit_code == 4 and "corrupt" in r.output


def test_weights_missing_or_corrupt(home, tmp_path):
    r = run("say", "move the 5 left", "--weights", str(tmp_path / "none.pt"))
    assert r.exit_code == 2 and "not found" in r.output
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00garbage" * 100)
    r = run("say", "move the 5 left", "--weights", str(junk))
    assert r.exit_code == 2 and "not a loadable weights file" in r.output


@needs_weights
def test_arm_not_connected(home):
    r = run("say", "move the 5 up", "--camera", "sim:8", "--arm", "dobot", "--port", "/dev/cardbot-no-such-port", "--yes")
    assert r.exit_code == 4, r.output
    assert "Traceback" not in r.output and "cards seen" not in r.output  # failed before capture


@needs_weights
def test_locked_session_log_moves_nothing(home):
    home.mkdir(parents=True)
    from cardbot.session import SessionLog

    SessionLog.open(home / "sessions.db").close()
    holder = sqlite3.connect(home / "sessions.db", isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        r = run("say", "move the 5 up", "--camera", "sim:8", "--arm", "sim", "--yes")
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    assert r.exit_code == 6, r.output
    assert "--no-log" in r.output and "done:" not in r.output
    r = run("say", "move the 5 up", "--camera", "sim:8", "--no-log")
    assert r.exit_code in (0, 2) and "cards seen" in r.output and interactions(home) == []


def test_the_readme_first_command_prints_a_plan(home):
    """The README's main command, as a new user runs it (a real process, default deal, dry run)."""
    import re
    import shlex

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    block = re.search(r"<!-- main-command -->\s*```bash\n(.+?)\n```", readme, re.S).group(1)
    argv = shlex.split(block.split("&&")[-1].strip())
    assert argv[:2] == ["cardbot", "say"]
    p = subprocess.run([sys.executable, "-m", "cardbot", *argv[1:], "--no-log"], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)})
    assert p.returncode == 0, p.stdout[-1500:] + p.stderr[-1500:]
    assert "plan:" in p.stdout and "dry run" in p.stdout and "refused" not in p.stdout


@needs_weights
def test_the_readme_instruction_lands_one_pitch_above_the_ten(home):
    """The README's deal: the card model reads the place off the ten of spades with its anchor end,
    so the jack goes exactly one card pitch (88 mm card + 10 mm gap) above the ten, level with it."""
    r = run("say", "put the jack of clubs above the ten of spades", "--json")
    assert r.exit_code == 0, r.output
    obj = json.loads(r.stdout.strip().splitlines()[-1])
    ten = next(d for d in obj["detections"] if d["card"] == "10s")
    assert obj["pick"]["card"] == "Jc" and obj["place"]["by_anchor"] is True
    dx, dy = (t - c for t, c in zip(obj["place"]["target_mm"], ten["center_mm"]))
    assert abs(dx) < 2.0 and abs(dy - 98.0) < 2.0, (dx, dy)
