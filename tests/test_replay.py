"""`cardbot replay` through the real CLI: the recorded example passes with the default weights;
an injected regression (other weights, a tampered logged row, a changed frame) exits 1 and
names what changed; bad ids and a missing database are one clear line and a non-zero exit."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cardbot.assistant import default_weights_path
from cardbot.cli.app import app
from cardbot.session import file_sha256

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "session"
RECORD = "python examples/session/record.py"
WATCHDOG_S = 120


def cli(*args):
    return CliRunner().invoke(app, list(args))


def last_json(output: str) -> dict:
    return json.loads(output.strip().splitlines()[-1])


def example_weights_sha() -> set:
    with sqlite3.connect(f"{(EXAMPLE / 'sessions.db').as_uri()}?mode=ro", uri=True) as con:
        return {r[0] for r in con.execute("SELECT weights_sha256 FROM interactions WHERE weights_sha256 IS NOT NULL")}


@pytest.fixture()
def example_copy(tmp_path) -> Path:
    """A writable copy of the recorded example (the shipped one is never changed)."""
    if example_weights_sha() != {file_sha256(default_weights_path())}:
        pytest.fail(f"examples/session was recorded with other weights than the default "
                    f"{default_weights_path().name}; re-record it with `{RECORD}`")
    target = tmp_path / "session"
    shutil.copytree(EXAMPLE, target)
    return target


def test_example_replays_and_passes_through_a_real_process(tmp_path):
    assert example_weights_sha() == {file_sha256(default_weights_path())}, \
        f"the example was recorded with other weights; re-record it with `{RECORD}`"
    before = (EXAMPLE / "sessions.db").read_bytes()
    env = {k: v for k, v in os.environ.items() if not k.startswith("CARDBOT_")}
    env.update(CARDBOT_HOME=str(tmp_path / "home"), PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-m", "cardbot", "replay", "--log", str(EXAMPLE), "last", "--json"],
                       capture_output=True, text=True, env=env, timeout=100)
    assert p.returncode == 0, p.stdout + p.stderr
    rows = last_json(p.stdout)["interactions"]
    assert len(rows) >= 4 and all(r["status"] in ("same", "skipped") for r in rows), rows
    assert any(r["status"] == "same" and r["before"] != "refused" for r in rows)  # a real plan was compared
    assert [r["status"] for r in rows if r["instruction"] == ":undo"] in ([], ["skipped"])
    assert (EXAMPLE / "sessions.db").read_bytes() == before  # replay only reads the example
    # the replay itself was logged in the data directory as a 'replay' session
    with sqlite3.connect(tmp_path / "home" / "sessions.db") as con:
        kinds = [r[0] for r in con.execute("SELECT kind FROM sessions")]
        n = con.execute("SELECT COUNT(*) FROM interactions").fetchone()[0]
    assert kinds == ["replay"] and n == sum(r["status"] == "same" for r in rows)


def test_listing_sessions(example_copy):
    r = cli("replay", "--log", str(example_copy), "--json")
    assert r.exit_code == 0, r.output
    sessions = last_json(r.stdout)
    with sqlite3.connect(example_copy / "sessions.db") as con:
        count = con.execute("SELECT COUNT(*) FROM interactions").fetchone()[0]
    assert [(s["kind"], s["interactions"]) for s in sessions] == [("repl", count)]
    r = cli("replay", "--log", str(example_copy))
    assert r.exit_code == 0 and "repl" in r.stdout and "interactions" in r.stdout


def _planned_row(db: Path) -> tuple[int, dict, dict]:
    with sqlite3.connect(db) as con:
        for iid, pick, place in con.execute("SELECT id, pick, place FROM interactions WHERE refusal IS NULL "
                                            "AND pick IS NOT NULL AND instruction NOT LIKE ':%' ORDER BY id"):
            return iid, json.loads(pick), json.loads(place)
    pytest.fail(f"the example holds no planned instruction; re-record it with `{RECORD}`")


def test_a_tampered_place_and_pick_are_regressions(example_copy):
    db = example_copy / "sessions.db"
    iid, pick, place = _planned_row(db)
    x, y = place["target_mm"]
    place["target_mm"] = [x + 40.0, y]
    with sqlite3.connect(db) as con:
        con.execute("UPDATE interactions SET place = ? WHERE id = ?", (json.dumps(place), iid))
    r = cli("replay", "--log", str(example_copy), "last", "--json", "--no-log")
    assert r.exit_code == 1, r.output
    rows = {row["interaction"]: row for row in last_json(r.stdout)["interactions"]}
    assert rows[iid]["status"] == "changed" and rows[iid]["regression"]
    assert rows[iid]["place_shift_mm"] == pytest.approx(40.0, abs=0.1)
    assert any("place moved 40.0 mm" in c for c in rows[iid]["changes"])
    assert all(row["status"] in ("same", "skipped") for i, row in rows.items() if i != iid)
    assert f"regression: 1 of {len(rows)}" in r.output
    # a wider tolerance accepts the shift
    r = cli("replay", "--log", str(example_copy), "last", "--tolerance-mm", "50", "--no-log")
    assert r.exit_code == 0, r.output
    # another card logged as picked: the table names both
    pick["card"] = "Ks" if pick["card"] != "Ks" else "Qh"
    with sqlite3.connect(db) as con:
        con.execute("UPDATE interactions SET pick = ? WHERE id = ?", (json.dumps(pick), iid))
    r = cli("replay", "--log", str(example_copy), "-i", str(iid), "--tolerance-mm", "50", "--no-log")
    assert r.exit_code == 1 and f"logged: the {pick['card']}" in r.output.replace("\n", " ").replace("│", "")


def test_a_logged_plan_now_refused_and_a_changed_frame(example_copy):
    db = example_copy / "sessions.db"
    with sqlite3.connect(db) as con:
        refused = con.execute("SELECT id FROM interactions WHERE refusal IS NOT NULL AND frame_path IS NOT NULL "
                              "ORDER BY id").fetchone()
    if refused is None:
        pytest.fail(f"the example holds no refused instruction with a frame; re-record it with `{RECORD}`")
    with sqlite3.connect(db) as con:  # pretend it was planned back then
        con.execute("UPDATE interactions SET refusal = NULL, pick = ?, place = ? WHERE id = ?",
                    (json.dumps({"card": "7d"}), json.dumps({"target_mm": [0.0, 0.0]}), refused[0]))
    r = cli("replay", "--log", str(example_copy), "-i", str(refused[0]), "--json", "--no-log")
    assert r.exit_code == 1, r.output
    row = last_json(r.stdout)["interactions"][0]
    assert row["status"] == "changed" and row["changes"][0].startswith("now refused: ")
    # a frame changed since it was logged cannot be replayed faithfully: an error, exit 1
    iid, _, _ = _planned_row(db)
    frame = example_copy / "frames" / f"{iid}.png"
    frame.write_bytes(frame.read_bytes()[:-10])
    r = cli("replay", "--log", str(example_copy), "-i", str(iid), "--json", "--no-log")
    assert r.exit_code == 1
    row = last_json(r.stdout)["interactions"][0]
    assert row["status"] == "error" and "changed since it was logged" in row["changes"][0]


def test_other_weights_are_a_regression(example_copy, tmp_path):
    """Weights far from the default (seeded noise on every tensor) decide differently."""
    import torch

    from cardbot.model.checkpoint import read_checkpoint, save_checkpoint

    ckpt = read_checkpoint(default_weights_path())
    gen = torch.Generator().manual_seed(0)
    for v in ckpt["state_dict"].values():
        if v.is_floating_point() and v.numel() > 1:
            v.add_(torch.randn(v.shape, generator=gen) * (float(v.std()) + 1e-3) * 3.0)
    other = tmp_path / "other.pt"
    save_checkpoint(ckpt, other)
    iid, _, _ = _planned_row(example_copy / "sessions.db")
    r = cli("replay", "--log", str(example_copy), "last", "--weights", str(other), "--json", "--no-log")
    assert r.exit_code == 1, r.output
    assert "these weights differ from the ones logged" in r.output
    rows = {row["interaction"]: row for row in last_json(r.stdout)["interactions"]}
    assert rows[iid]["status"] == "changed" and rows[iid]["changes"]


def test_execute_dry_run_prints_the_checked_commands(example_copy):
    r = cli("replay", "--log", str(example_copy), "last", "--execute", "--json", "--no-log")
    assert r.exit_code == 0, r.output
    assert "[dry-run] move jump" in r.output and "[dry-run] suction on" in r.output
    done = [row["executed"] for row in last_json(r.stdout)["interactions"] if "executed" in row]
    assert done and all(e["ok"] and e["steps_done"] == e["steps_total"] == 7 and e["mode"] == "dry-run"
                        for e in done)


def test_execute_on_the_simulated_arm(example_copy):
    r = cli("replay", "--log", str(example_copy), "last", "--execute", "--arm", "sim", "--yes", "--json")
    assert r.exit_code == 0, r.output
    done = [row["executed"] for row in last_json(r.stdout)["interactions"] if "executed" in row]
    assert done and all(e["ok"] and e["steps_done"] == 7 and e["mode"] == "sim" for e in done)
    assert "[dry-run]" not in r.output


def test_execute_on_an_arm_needs_yes_without_a_terminal(example_copy):
    r = cli("replay", "--log", str(example_copy), "last", "--execute", "--arm", "sim", "--no-log")
    assert r.exit_code == 2 and "pass --yes" in r.output


def test_execute_on_a_port_with_no_arm_fails_clearly(example_copy):
    r = cli("replay", "--log", str(example_copy), "last", "--execute", "--arm", "dobot",
            "--port", "/dev/cardbot-no-such-port", "--yes", "--no-log")
    assert r.exit_code == 4, r.output
    assert "Traceback" not in r.output and "[dry-run]" not in r.output


@pytest.mark.parametrize("args,code,text", [
    (["7"], 2, "session 7 is not in the session log"),
    (["-i", "999"], 2, "interaction 999 is not in the session log"),
    (["abc"], 2, "'abc' is not a session id"),
    (["5-2"], 2, "ranges go up"),
    (["last", "--tolerance-mm", "-1"], 2, "tolerance"),
    (["last", "--execute", "--arm", "robot"], 2, "use dry-run, sim or dobot"),
])
def test_bad_selection_is_one_clear_line(example_copy, args, code, text):
    r = cli("replay", "--log", str(example_copy), *args, "--no-log")
    assert r.exit_code == code, r.output
    assert text in r.output and "Traceback" not in r.output


def test_missing_or_corrupt_database(tmp_path):
    r = cli("replay", "--log", str(tmp_path / "none.db"))
    assert r.exit_code == 6 and "there is no session log at" in r.output
    r = cli("replay")  # the data directory has no log yet
    assert r.exit_code == 6 and "run `cardbot say` or `cardbot repl` first" in r.output
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not sqlite" * 100)
    r = cli("replay", "--log", str(junk))
    assert r.exit_code == 6 and "corrupt" in r.output and "Traceback" not in r.output


def test_locked_replay_log_moves_nothing(example_copy, isolated_home):
    from cardbot.session import SessionLog

    SessionLog.open(isolated_home / "sessions.db").close()
    holder = sqlite3.connect(isolated_home / "sessions.db", isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        r = cli("replay", "--log", str(example_copy), "last", "--execute")
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    assert r.exit_code == 6 and "locked" in r.output and "[dry-run]" not in r.output


def test_compare_in_words():
    from cardbot.replay import Outcome, compare

    planned = Outcome(None, "7d", (10.0, 20.0), ("7d", "9h"))
    assert compare(planned, planned, 5.0) == ((), False, 0.0)
    changes, regression, shift = compare(planned, Outcome(None, "9h", (13.0, 24.0), ("7d", "9h")), 5.0)
    assert regression and shift == pytest.approx(5.0) and changes == ("picks the 9h, logged: the 7d",)
    changes, regression, _ = compare(planned, Outcome(None, "7d", (10.0, 20.0), ("7d",)), 5.0)
    assert not regression and changes == ("note: cards seen 7d, logged: 7d, 9h",)
    refused = Outcome("two cards match", None, None, ("7d", "9h"))
    assert compare(planned, refused, 5.0)[:2] == (("now refused: two cards match",), True)
    assert compare(refused, planned, 5.0)[1] is True
    other = Outcome("I don't see card 7", None, None, ("7d", "9h"))
    assert compare(refused, other, 5.0)[:2] == (("note: refused for another reason: I don't see card 7",), False)


def test_session_selection_words():
    from cardbot.replay import parse_selection

    assert parse_selection(["3", "5-7", "last", "3"], newest=9) == [3, 5, 6, 7, 9]
    with pytest.raises(Exception, match="holds no sessions"):
        parse_selection(["last"], newest=None)
