"""The session log: named append-only migrations, every field round-tripped, frames written and
hashed, a locked or read-only database is a clear SessionLogError within the timeout (and
log_safely keeps going), export to a folder that opens read-only, import back."""

from __future__ import annotations

import hashlib
import os
import sqlite3
import tempfile
from pathlib import Path

import numpy as np
import pytest

from cardbot.execute import ExecutionResult
from cardbot.planner import TableCard, plan_pick_place
from cardbot.session import (DB_NAME, MIGRATIONS, InteractionRecord, SessionLog, SessionLogError,
                             default_log_path, file_sha256, log_safely, start_session_safely, to_jsonable)

from test_planner import make_cal

FUTURE = MIGRATIONS + (("0003_future_note_column", "ALTER TABLE sessions ADD COLUMN note TEXT;"),)


WATCHDOG_S = 30  # a hang fails the test after this long (see conftest.py)


def _frame(seed=0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (48, 64, 3), dtype=np.uint8)  # (H, W, 3)


def _full_record(seed=0) -> InteractionRecord:
    cal = make_cal()
    plan = plan_pick_place(TableCard("7h", (-60.0, 20.0), 10.0), (60.0, -30.0), cal)
    return InteractionRecord(
        instruction="put the 7 of hearts left of the queen", time="2025-03-01T10:00:00.123+00:00",
        tokens=("put", "the", "7", "of", "hearts", "left", "of", "the", "queen"), unknown_words=("queen",),
        detections=[{"card": "7h", "center_px": [10.5, 20.25], "flags": []}, {"card": "Qs", "flags": ["cut"]}],
        model_outputs={"start_board": np.array([0.1, -0.2]), "end_board": (0.3, 0.4), "attention": [[0.5, 0.5]],
                       "peak": np.float32(0.75)},
        pick={"card": "7h", "center_mm": [-60.0, 20.0]}, place={"target_mm": [60.0, -30.0], "angle_deg": None},
        refusal=None, plan=plan, result=ExecutionResult(True, 7, 7, final_pose_mm=(1.0, 2.0, 3.0, 4.0)),
        verification_error_mm=1.25, weights_path="weights/lang-unet.pt", weights_sha256="ab" * 32,
        calibration_name="virtual-tabletop", calibration_sha256="cd" * 32, duration_ms=812.5,
        frame_bgr=_frame(seed), model_arrays={"start_heat": np.arange(12, dtype=np.float32).reshape(3, 4)})


def test_migrations_are_applied_once_and_in_order(tmp_path):
    path = tmp_path / "s.db"
    with SessionLog.open(path) as log:
        assert log.applied_migrations() == [name for name, _ in MIGRATIONS]
    with SessionLog.open(path) as log:
        assert log.applied_migrations() == [name for name, _ in MIGRATIONS]
    rows = sqlite3.connect(path).execute("SELECT seq, name FROM migrations ORDER BY seq").fetchall()
    assert rows == [(i + 1, name) for i, (name, _) in enumerate(MIGRATIONS)]


def test_a_newer_app_applies_only_the_new_migrations_and_keeps_the_data(tmp_path):
    path = tmp_path / "s.db"
    with SessionLog.open(path, migrations=MIGRATIONS[:1]) as old:
        sid = old.start_session("say")
        old.log_interaction(sid, InteractionRecord(instruction="first"))
    before = dict(sqlite3.connect(path).execute("SELECT name, applied FROM migrations").fetchall())
    with SessionLog.open(path, migrations=FUTURE) as new:
        assert new.applied_migrations() == [name for name, _ in FUTURE]
        assert [i.record.instruction for i in new.interactions()] == ["first"]
    con = sqlite3.connect(path)
    after = dict(con.execute("SELECT name, applied FROM migrations").fetchall())
    assert after[MIGRATIONS[0][0]] == before[MIGRATIONS[0][0]]  # the old one was not run again
    assert "interactions_by_session" in {r[0] for r in con.execute("SELECT name FROM sqlite_master")}
    assert "note" in {r[1] for r in con.execute("PRAGMA table_info(sessions)")}


def test_an_older_app_refuses_a_newer_database(tmp_path):
    path = tmp_path / "s.db"
    SessionLog.open(path, migrations=FUTURE).close()
    with pytest.raises(SessionLogError, match="written by a newer cardbot .migration '0003_future_note_column'"):
        SessionLog.open(path)


def test_every_field_round_trips_and_the_frame_is_written_and_hashed(tmp_path):
    record = _full_record()
    with SessionLog.open(tmp_path / "s.db") as log:
        sid = log.start_session("repl")
        iid = log.log_interaction(sid, record)
        (got,) = log.interactions(sid)
        assert (got.id, got.session_id) == (iid, sid)
        for name in ("instruction", "time", "tokens", "unknown_words", "refusal", "verification_error_mm",
                     "weights_path", "weights_sha256", "calibration_name", "calibration_sha256", "duration_ms"):
            assert getattr(got.record, name) == getattr(record, name), name
        for name in ("detections", "model_outputs", "pick", "place", "plan", "result"):
            assert getattr(got.record, name) == to_jsonable(getattr(record, name)), name
        assert got.record.plan["waypoints"][1]["label"] == "pick"
        assert got.record.model_outputs["start_board"] == [0.1, -0.2]
        assert got.frame_path == tmp_path / "frames" / f"{iid}.png"
        assert got.frame_sha256 == hashlib.sha256(got.frame_path.read_bytes()).hexdigest()
        assert np.array_equal(log.load_frame(got), record.frame_bgr)  # PNG is lossless
        assert np.array_equal(log.load_arrays(got)["start_heat"], record.model_arrays["start_heat"])
        (session,) = log.sessions()
        assert (session.id, session.kind, session.interactions) == (sid, "repl", 1)
        got.frame_path.write_bytes(got.frame_path.read_bytes()[:-1] + b"\x00")  # tamper with it
        with pytest.raises(SessionLogError, match="changed since it was logged"):
            log.load_frame(got)


def test_a_minimal_record_and_the_filters(tmp_path):
    with SessionLog.open(tmp_path / "s.db") as log:
        a, b = log.start_session("say"), log.start_session("replay")
        ids = [log.log_interaction(s, InteractionRecord(instruction=f"i{n}", refusal="no")) for n, s in
               enumerate((a, b, a))]
        assert [i.record.instruction for i in log.interactions(a)] == ["i0", "i2"]
        assert [i.id for i in log.interactions(ids=[ids[2], ids[1]])] == [ids[1], ids[2]]
        only = log.interactions(ids=[ids[0]])[0]
        assert only.frame_path is None and only.record.plan is None and only.record.tokens == ()
        with pytest.raises(SessionLogError, match="logged without its frame"):
            log.load_frame(only)
        with pytest.raises(SessionLogError, match="session 99 is not in the session log"):
            log.log_interaction(99, InteractionRecord(instruction="x"))
        with pytest.raises(SessionLogError, match="unknown session kind"):
            log.start_session("chat")


def test_a_frame_that_cannot_be_written_logs_nothing(tmp_path):
    with SessionLog.open(tmp_path / "s.db") as log:
        sid = log.start_session("say")
        (tmp_path / "frames").write_text("a file where the frames folder should be")
        with pytest.raises(SessionLogError, match="cannot write"):
            log.log_interaction(sid, InteractionRecord(instruction="x", frame_bgr=_frame()))
        assert log.interactions() == []
        with pytest.raises(SessionLogError, match="uint8 image"):
            log.log_interaction(sid, InteractionRecord(instruction="x", frame_bgr=np.zeros((4, 4), np.float32)))


def test_the_default_log_lives_in_the_data_directory(isolated_home):
    with SessionLog.open() as log:
        assert log.path == default_log_path() == isolated_home / DB_NAME
        sid = log.start_session("say")
        log.log_interaction(sid, InteractionRecord(instruction="x", frame_bgr=_frame()))
    assert (isolated_home / "frames" / "1.png").is_file()


def test_a_locked_database_is_a_clear_error_within_the_timeout(tmp_path):
    path = tmp_path / "s.db"
    log = SessionLog.open(path, timeout_s=0.2)
    sid = log.start_session("say")
    other = sqlite3.connect(path, isolation_level=None)
    other.execute("BEGIN EXCLUSIVE")  # another cardbot in the middle of a write
    message = f"the session log {path} is locked by another cardbot; close it or use --no-log"
    with pytest.raises(SessionLogError) as info:
        SessionLog.open(path, timeout_s=0.2)
    assert str(info.value) == message
    with pytest.raises(SessionLogError, match="locked by another cardbot"):
        log.log_interaction(sid, InteractionRecord(instruction="x", frame_bgr=_frame()))
    iid, warning = log_safely(log, sid, InteractionRecord(instruction="still answered"))
    assert iid is None and warning == f"this interaction was not logged: {message}"
    assert start_session_safely(log, "say")[0] is None
    assert not (tmp_path / "frames").exists() or not any((tmp_path / "frames").iterdir())  # no orphan frame
    other.execute("ROLLBACK")
    other.close()
    iid, warning = log_safely(log, sid, InteractionRecord(instruction="later"))
    assert warning is None and [i.record.instruction for i in log.interactions()] == ["later"]
    assert log_safely(None, None, InteractionRecord(instruction="--no-log")) == (None, None)
    log.close()


def _as_another_user(folder: Path) -> str:
    """Try to log into folder's database from a forked child that has no write access where the
    test takes it away: as root (who may write anywhere) the child drops to `nobody`. What it
    saw: "LOGGED" or "ERROR <message>"."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        text = "CRASHED"
        try:
            os.close(read)
            if os.geteuid() == 0:
                os.setgid(65534)
                os.setuid(65534)
            try:
                log = SessionLog.open(folder / DB_NAME, timeout_s=0.2)
                sid = log.start_session("say")
                log.log_interaction(sid, InteractionRecord(instruction="x"))
                text = "LOGGED"
            except SessionLogError as e:
                text = f"ERROR {e}"
        except BaseException as e:
            text = f"CRASHED {type(e).__name__}: {e}"
        finally:
            os.write(write, text.encode())
            os._exit(0)
    os.close(write)
    chunks = []
    while chunk := os.read(read, 65536):
        chunks.append(chunk)
    os.close(read)
    os.waitpid(pid, 0)
    return b"".join(chunks).decode()


@pytest.fixture
def shared_tmp():
    """A folder another user can reach (pytest's tmp_path is private to root)."""
    with tempfile.TemporaryDirectory(prefix="cardbot-session-") as d:
        os.chmod(d, 0o755)
        yield Path(d)


def test_a_read_only_database_file_is_a_clear_error(shared_tmp):
    folder = shared_tmp / "home"
    folder.mkdir()
    SessionLog.open(folder / DB_NAME).close()
    os.chmod(folder, 0o777)  # the folder is writable, the file is not
    os.chmod(folder / DB_NAME, 0o444)
    seen = _as_another_user(folder)
    assert seen.startswith(f"ERROR the session log {folder / DB_NAME} is read-only") and "--no-log" in seen, seen


def test_a_read_only_data_directory_is_a_clear_error(shared_tmp):
    empty = shared_tmp / "empty"
    empty.mkdir(mode=0o555)
    seen = _as_another_user(empty)  # no database yet, and it cannot be created
    assert seen.startswith(f"ERROR the session log {empty / DB_NAME} is read-only"), seen
    full = shared_tmp / "full"
    full.mkdir()
    SessionLog.open(full / DB_NAME).close()
    os.chmod(full / DB_NAME, 0o666)  # the file could be written, but the folder (journal) cannot
    os.chmod(full, 0o555)
    seen = _as_another_user(full)
    assert seen.startswith(f"ERROR the session log {full / DB_NAME} is read-only") and "--no-log" in seen, seen
    os.chmod(full, 0o777)
    assert _as_another_user(full) == "LOGGED"  # the same child logs once it may: the test can fail both ways


def test_export_then_open_read_only_then_import(tmp_path):
    with SessionLog.open(tmp_path / "main" / DB_NAME) as log:
        other = log.start_session("say")
        log.log_interaction(other, InteractionRecord(instruction="not exported", frame_bgr=_frame(9)))
        sid = log.start_session("repl")
        ids = [log.log_interaction(sid, _full_record(seed)) for seed in (1, 2)]
        log.log_interaction(sid, InteractionRecord(instruction="refused", refusal="that spot is outside the task area"))
        folder = tmp_path / "examples" / "session"
        db = log.export_session(sid, folder)
        with pytest.raises(SessionLogError, match="already exists"):
            log.export_session(sid, folder)
        originals = log.interactions(sid)
    assert db == folder / DB_NAME
    assert sorted(p.name for p in (folder / "frames").iterdir()) == sorted(
        [f"{i}.png" for i in ids] + [f"{i}.npz" for i in ids])
    digest = file_sha256(db)
    with SessionLog.open(db, read_only=True) as shipped:
        assert [s.id for s in shipped.sessions()] == [sid]
        copies = shipped.interactions()
        assert [c.record for c in copies] == [o.record for o in originals]
        assert [c.id for c in copies] == [o.id for o in originals]
        assert np.array_equal(shipped.load_frame(copies[0]), _frame(1))
        with pytest.raises(SessionLogError, match="opened read-only"):
            shipped.start_session("replay")
    assert file_sha256(db) == digest  # reading it changed nothing
    with SessionLog.open(tmp_path / "fresh" / DB_NAME) as fresh:
        fresh.start_session("say")
        new_sid = fresh.import_session(folder)
        imported = fresh.interactions(new_sid)
        assert [i.record for i in imported] == [o.record for o in originals]
        assert np.array_equal(fresh.load_frame(imported[1]), _frame(2))
        assert imported[0].frame_path.parent == tmp_path / "fresh" / "frames"


def test_an_older_shipped_session_opens_read_only_migrated_in_memory(tmp_path):
    path = tmp_path / DB_NAME
    with SessionLog.open(path, migrations=MIGRATIONS[:1]) as old:
        old.log_interaction(old.start_session("say"), InteractionRecord(instruction="old"))
    digest = file_sha256(path)
    with SessionLog.open(path, read_only=True) as log:
        assert log.applied_migrations() == [name for name, _ in MIGRATIONS]
        assert [i.record.instruction for i in log.interactions()] == ["old"]
    assert file_sha256(path) == digest
    with pytest.raises(SessionLogError, match="does not exist"):
        SessionLog.open(tmp_path / "missing.db", read_only=True)


def test_a_corrupt_file_is_a_clear_error(tmp_path):
    path = tmp_path / DB_NAME
    path.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(SessionLogError, match="is corrupt"):
        SessionLog.open(path)


def test_values_that_are_not_json_are_refused(tmp_path):
    with SessionLog.open(tmp_path / "s.db") as log:
        sid = log.start_session("say")
        with pytest.raises(SessionLogError, match="cannot log a value of type object as JSON"):
            log.log_interaction(sid, InteractionRecord(instruction="x", pick=object()))
