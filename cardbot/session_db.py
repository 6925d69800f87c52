"""The session log's database layer: the schema as named, append-only migrations, applying them,
a read-only in-memory copy for databases that must not change, and sqlite errors as one line.
"""

from __future__ import annotations

import datetime as dt
import sqlite3
from pathlib import Path
from typing import Sequence

from .errors import CardbotError

# Append only. Each (name, SQL) runs once, in this order, inside one transaction.
MIGRATIONS: tuple[tuple[str, str], ...] = (
    ("0001_sessions_and_interactions", """
        CREATE TABLE sessions (
            id INTEGER PRIMARY KEY AUTOINCREMENT,
            started TEXT NOT NULL,
            kind TEXT NOT NULL CHECK (kind IN ('say', 'repl', 'replay')),
            cardbot_version TEXT NOT NULL,
            host TEXT NOT NULL
        );
        CREATE TABLE interactions (
            id INTEGER PRIMARY KEY AUTOINCREMENT,
            session_id INTEGER NOT NULL REFERENCES sessions(id),
            time TEXT NOT NULL,
            instruction TEXT NOT NULL,
            tokens TEXT NOT NULL,
            unknown_words TEXT NOT NULL,
            detections TEXT NOT NULL,
            frame_path TEXT,
            frame_sha256 TEXT,
            model_outputs TEXT,
            arrays_path TEXT,
            arrays_sha256 TEXT,
            pick TEXT,
            place TEXT,
            refusal TEXT,
            plan TEXT,
            result TEXT,
            verification_error_mm REAL,
            weights_path TEXT,
            weights_sha256 TEXT,
            calibration_name TEXT,
            calibration_sha256 TEXT,
            duration_ms REAL
        );
    """),
    ("0002_interactions_by_session", "CREATE INDEX interactions_by_session ON interactions(session_id, id);"),
)


class SessionLogError(CardbotError):
    """The session log cannot be opened, read or written (locked, read-only, corrupt)."""

    exit_code = 6


def migrate(conn: sqlite3.Connection, path: Path, migrations: Sequence[tuple[str, str]]) -> list[str]:
    """Apply the migrations not yet applied, each in its own transaction; the names applied."""
    conn.execute("BEGIN IMMEDIATE")
    try:
        conn.execute("CREATE TABLE IF NOT EXISTS migrations (seq INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, "
                     "applied TEXT NOT NULL)")
        applied = [r[0] for r in conn.execute("SELECT name FROM migrations ORDER BY seq")]
        conn.execute("COMMIT")
    except BaseException:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise
    names = [name for name, _ in migrations]
    if applied != names[:len(applied)]:
        unknown = [a for a in applied if a not in names]
        if unknown:
            raise SessionLogError(f"the session log {path} was written by a newer cardbot (migration {unknown[0]!r}); "
                                  "upgrade cardbot, point CARDBOT_HOME elsewhere or use --no-log")
        raise SessionLogError(f"the session log {path} has its migrations in an unexpected order ({applied}); "
                              "move it aside and start a new one")
    done = []
    for name, _ in migrations:
        if not name.replace("_", "").isalnum():
            raise SessionLogError(f"migration name {name!r} must be letters, digits and underscores")
    for seq, (name, sql) in enumerate(migrations[len(applied):], start=len(applied) + 1):
        now = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
        record = f"INSERT INTO migrations (seq, name, applied) VALUES ({seq}, '{name}', '{now}');"
        script = f"BEGIN IMMEDIATE;\n{sql}\n{record}\nCOMMIT;"  # one transaction: all of it or none
        try:
            conn.executescript(script)
        except BaseException:
            if conn.in_transaction:
                conn.execute("ROLLBACK")
            raise
        done.append(name)
    return done


def read_only_copy(path: Path, timeout_s: float, migrations) -> sqlite3.Connection:
    """The database copied into memory (never written back), migrated there if it is older."""
    if not path.is_file():
        raise SessionLogError(f"the session log {path} does not exist")
    mem = sqlite3.connect(":memory:", isolation_level=None)
    try:
        src = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=timeout_s)
        try:
            src.backup(mem)
        finally:
            src.close()
        migrate(mem, path, migrations)
    except sqlite3.Error as e:
        mem.close()
        raise sqlite_error(e, path) from None
    except SessionLogError:
        mem.close()
        raise
    return mem


def sqlite_error(e: sqlite3.Error, path: Path) -> SessionLogError:
    """A sqlite error as one line saying what to do."""
    text = str(e)
    if "locked" in text or "busy" in text:
        return SessionLogError(f"the session log {path} is locked by another cardbot; close it or use --no-log")
    if "readonly" in text or "read-only" in text or "unable to open" in text or "permission" in text.lower():
        return SessionLogError(f"the session log {path} is read-only or cannot be opened ({text}); fix the "
                               "permissions of the file and its folder, set CARDBOT_HOME elsewhere, or use --no-log")
    if "not a database" in text or "malformed" in text:
        return SessionLogError(f"the session log {path} is corrupt ({text}); move it aside and a new one starts")
    return SessionLogError(f"the session log {path} failed: {text}; use --no-log to carry on without it")
