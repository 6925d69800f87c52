"""The session log: every interaction of `say`, the REPL and `replay` as a row in SQLite.

    log = SessionLog.open()                       # <data dir>/sessions.db, migrated
    sid = log.start_session("say")
    iid, warning = log_safely(log, sid, InteractionRecord(instruction="...", frame_bgr=frame))

The database sits in the data directory (CARDBOT_HOME moves it); each interaction's frame is a
PNG beside it in frames/<id>.png (its sha256 in the row), model arrays in frames/<id>.npz.
The schema is a list of named migrations (session_db.py), applied once each, in order, recorded
in the `migrations` table: append new ones, never edit one that shipped. A locked or read-only
database raises SessionLogError within the busy timeout; `log_safely` turns that into a
warning so a failed log never loses the instruction's result. `export_session` writes a small
self-contained folder (a sessions.db with one session, and its frames) that
`SessionLog.open(folder / "sessions.db", read_only=True)` reads without changing it.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import hashlib
import json
import platform
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from . import __version__
from .paths import data_dir
from .session_db import MIGRATIONS, SessionLogError, migrate, read_only_copy, sqlite_error

DB_NAME = "sessions.db"
FRAMES_DIR = "frames"
KINDS = ("say", "repl", "replay")
DEFAULT_TIMEOUT_S = 2.0

@dataclass(frozen=True)
class InteractionRecord:
    """One interaction, as the assistant hands it in. JSON fields take dicts, lists, numbers,
    dataclasses (or anything with to_json()) and numpy values; they come back as JSON."""

    instruction: str
    time: str = field(default_factory=lambda: dt.datetime.now(dt.timezone.utc).isoformat(timespec="milliseconds"))
    tokens: tuple[str, ...] = ()
    unknown_words: tuple[str, ...] = ()
    detections: Any = ()  # list of Detection.to_json() objects
    model_outputs: Any = None  # start/end board points, attention, heat-map summaries
    pick: Any = None
    place: Any = None
    refusal: str | None = None
    plan: Any = None  # Plan.to_json()
    result: Any = None  # ExecutionResult.to_json()
    verification_error_mm: float | None = None
    weights_path: str | None = None
    weights_sha256: str | None = None
    calibration_name: str | None = None
    calibration_sha256: str | None = None
    duration_ms: float | None = None
    frame_bgr: np.ndarray | None = field(default=None, repr=False, compare=False)  # (H, W, 3) uint8, saved as PNG
    model_arrays: dict[str, np.ndarray] | None = field(default=None, repr=False, compare=False)  # saved as .npz


_JSON_FIELDS = ("detections", "model_outputs", "pick", "place", "plan", "result")
_PLAIN_FIELDS = ("time", "instruction", "refusal", "verification_error_mm", "weights_path", "weights_sha256",
                 "calibration_name", "calibration_sha256", "duration_ms")


@dataclass(frozen=True)
class LoggedInteraction:
    id: int
    session_id: int
    record: InteractionRecord  # frame_bgr and model_arrays are None: see frame_path / load_frame
    frame_path: Path | None  # absolute
    frame_sha256: str | None
    arrays_path: Path | None
    arrays_sha256: str | None


@dataclass(frozen=True)
class SessionInfo:
    id: int
    started: str
    kind: str
    cardbot_version: str
    host: str
    interactions: int


def default_log_path() -> Path:
    return data_dir() / DB_NAME


def to_jsonable(value: Any) -> Any:
    """Plain JSON data from dataclasses, objects with to_json(), numpy values, paths and tuples."""
    if hasattr(value, "to_json") and callable(value.to_json):
        return to_jsonable(value.to_json())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    raise SessionLogError(f"cannot log a value of type {type(value).__name__} as JSON; pass plain data or a dataclass")


class SessionLog:
    """An open session database. Construct with `SessionLog.open`."""

    def __init__(self, conn: sqlite3.Connection, path: Path, read_only: bool):
        self._conn = conn
        self.path = path
        self.read_only = read_only

    # ---- opening ----
    @classmethod
    def open(cls, path: Path | str | None = None, *, read_only: bool = False, timeout_s: float = DEFAULT_TIMEOUT_S,
             migrations: Sequence[tuple[str, str]] = MIGRATIONS) -> "SessionLog":
        """Open (creating and migrating) the log. read_only: read the file as it is, never write
        to it (an older file is migrated in memory), for shipped example sessions."""
        path = Path(path) if path is not None else default_log_path()
        if read_only:
            return cls(read_only_copy(path, timeout_s, migrations), path, True)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise SessionLogError(f"cannot create the folder of the session log {path}: {e.strerror}; set "
                                  "CARDBOT_HOME to a writable folder or use --no-log") from None
        try:
            conn = sqlite3.connect(path, timeout=timeout_s, isolation_level=None)
        except sqlite3.Error as e:
            raise sqlite_error(e, path) from None
        try:
            conn.execute("PRAGMA foreign_keys = ON")
            migrate(conn, path, migrations)
        except sqlite3.Error as e:
            conn.close()
            raise sqlite_error(e, path) from None
        except SessionLogError:
            conn.close()
            raise
        return cls(conn, path, False)

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> "SessionLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def folder(self) -> Path:
        return self.path.parent

    def applied_migrations(self) -> list[str]:
        return [r[0] for r in self._query("SELECT name FROM migrations ORDER BY seq")]

    # ---- writing ----
    def start_session(self, kind: str) -> int:
        if kind not in KINDS:
            raise SessionLogError(f"unknown session kind {kind!r}; use one of {', '.join(KINDS)}")
        self._writable()
        started = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
        with self._transaction():
            cur = self._conn.execute("INSERT INTO sessions (started, kind, cardbot_version, host) VALUES (?, ?, ?, ?)",
                                     (started, kind, __version__, platform.node()))
        return int(cur.lastrowid)

    def log_interaction(self, session_id: int, record: InteractionRecord) -> int:
        """Write one interaction (and its frame and arrays); its id. All or nothing."""
        self._writable()
        row = _record_row(record)
        written: list[Path] = []
        try:
            with self._transaction():
                if not self._query("SELECT 1 FROM sessions WHERE id = ?", (session_id,)):
                    raise SessionLogError(f"session {session_id} is not in the session log {self.path}")
                cols = ", ".join(row)
                cur = self._conn.execute(f"INSERT INTO interactions (session_id, {cols}) VALUES "
                                         f"(?, {', '.join('?' * len(row))})", (session_id, *row.values()))
                iid = int(cur.lastrowid)
                files = {}
                if record.frame_bgr is not None:
                    files["frame"] = self._write_file(f"{iid}.png", _png_bytes(record.frame_bgr), written)
                if record.model_arrays:
                    files["arrays"] = self._write_file(f"{iid}.npz", _npz_bytes(record.model_arrays), written)
                for key, (rel, sha) in files.items():
                    self._conn.execute(f"UPDATE interactions SET {key}_path = ?, {key}_sha256 = ? WHERE id = ?",
                                       (rel, sha, iid))
        except BaseException:
            for p in written:  # the row was rolled back: do not leave its files behind
                p.unlink(missing_ok=True)
            raise
        return iid

    def _write_file(self, name: str, data: bytes, written: list[Path]) -> tuple[str, str]:
        rel = f"{FRAMES_DIR}/{name}"
        target = self.folder / rel
        try:
            target.parent.mkdir(exist_ok=True)
            target.write_bytes(data)
        except OSError as e:
            raise SessionLogError(f"cannot write {target} for the session log: {e.strerror}; free some space, fix "
                                  "the folder's permissions or use --no-log") from None
        written.append(target)
        return rel, hashlib.sha256(data).hexdigest()

    # ---- reading ----
    def sessions(self) -> list[SessionInfo]:
        rows = self._query("SELECT s.id, s.started, s.kind, s.cardbot_version, s.host, COUNT(i.id) FROM sessions s "
                           "LEFT JOIN interactions i ON i.session_id = s.id GROUP BY s.id ORDER BY s.id")
        return [SessionInfo(*r) for r in rows]

    def interactions(self, session_id: int | None = None, ids: Sequence[int] | None = None) -> list[LoggedInteraction]:
        sql, args = "SELECT * FROM interactions WHERE 1 = 1", []
        if session_id is not None:
            sql, args = sql + " AND session_id = ?", [session_id]
        if ids is not None:
            ids = [int(i) for i in ids]
            sql += f" AND id IN ({', '.join('?' * len(ids))})"
            args += ids
        cur = self._execute(sql + " ORDER BY id", args)
        names = [d[0] for d in cur.description]
        return [self._logged(dict(zip(names, r))) for r in cur.fetchall()]

    def load_frame(self, item: LoggedInteraction) -> np.ndarray:
        """The interaction's frame (H, W, 3) uint8 BGR, checked against its sha256."""
        import cv2

        data = self._checked_bytes(item.frame_path, item.frame_sha256, item.id, "frame")
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)  # (H, W, 3)
        if image is None:
            raise SessionLogError(f"the frame {item.frame_path} of interaction {item.id} is not a readable PNG")
        return image

    def load_arrays(self, item: LoggedInteraction) -> dict[str, np.ndarray]:
        import io

        data = self._checked_bytes(item.arrays_path, item.arrays_sha256, item.id, "model arrays")
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}

    def _checked_bytes(self, path: Path | None, sha: str | None, iid: int, what: str) -> bytes:
        if path is None:
            raise SessionLogError(f"interaction {iid} was logged without its {what}")
        try:
            data = path.read_bytes()
        except OSError as e:
            raise SessionLogError(f"the {what} of interaction {iid} ({path}) cannot be read: {e.strerror}") from None
        if hashlib.sha256(data).hexdigest() != sha:
            raise SessionLogError(f"the {what} {path} of interaction {iid} changed since it was logged "
                                  "(sha256 differs); it cannot be replayed faithfully")
        return data

    def _logged(self, r: dict) -> LoggedInteraction:
        rec = InteractionRecord(
            tokens=tuple(json.loads(r["tokens"])), unknown_words=tuple(json.loads(r["unknown_words"])),
            **{k: (None if r[k] is None else json.loads(r[k])) for k in _JSON_FIELDS},
            **{k: r[k] for k in _PLAIN_FIELDS})
        return LoggedInteraction(
            id=r["id"], session_id=r["session_id"], record=rec,
            frame_path=self.folder / r["frame_path"] if r["frame_path"] else None, frame_sha256=r["frame_sha256"],
            arrays_path=self.folder / r["arrays_path"] if r["arrays_path"] else None,
            arrays_sha256=r["arrays_sha256"])

    # ---- export / import ----
    def export_session(self, session_id: int, folder: Path | str) -> Path:
        """A self-contained copy of one session: folder/sessions.db (same ids) and folder/frames/."""
        folder = Path(folder)
        target = folder / DB_NAME
        if target.exists():
            raise SessionLogError(f"{target} already exists; export into an empty folder")
        info = [s for s in self.sessions() if s.id == session_id]
        if not info:
            raise SessionLogError(f"session {session_id} is not in the session log {self.path}")
        items = self.interactions(session_id)
        with SessionLog.open(target) as out:
            with out._transaction():
                out._conn.execute("INSERT INTO sessions (id, started, kind, cardbot_version, host) "
                                  "VALUES (?, ?, ?, ?, ?)", dataclasses.astuple(info[0])[:5])
                for it in items:
                    out._copy_interaction(self, it, session_id, keep_id=True)
        return target

    def import_session(self, source: Path | str) -> int:
        """Copy the sessions of an exported folder (or any session db) into this log as new
        sessions; the id of the last one made."""
        source = Path(source)
        db = source / DB_NAME if source.is_dir() else source
        self._writable()
        new_id = None
        with SessionLog.open(db, read_only=True) as src:
            for s in src.sessions():
                with self._transaction():
                    cur = self._conn.execute("INSERT INTO sessions (started, kind, cardbot_version, host) "
                                             "VALUES (?, ?, ?, ?)", (s.started, s.kind, s.cardbot_version, s.host))
                    new_id = int(cur.lastrowid)
                    for it in src.interactions(s.id):
                        self._copy_interaction(src, it, new_id, keep_id=False)
        if new_id is None:
            raise SessionLogError(f"{db} holds no sessions to import")
        return new_id

    def _copy_interaction(self, src: "SessionLog", it: LoggedInteraction, session_id: int, keep_id: bool) -> int:
        """Inside a transaction: insert `it` (from src) and copy its files, checked by hash."""
        row = _record_row(it.record)
        cols = (["id"] if keep_id else []) + ["session_id", *row]
        vals = ([it.id] if keep_id else []) + [session_id, *row.values()]
        cur = self._conn.execute(f"INSERT INTO interactions ({', '.join(cols)}) VALUES ({', '.join('?' * len(vals))})",
                                 vals)
        iid = int(cur.lastrowid)
        for key, path, sha, ext in (("frame", it.frame_path, it.frame_sha256, "png"),
                                    ("arrays", it.arrays_path, it.arrays_sha256, "npz")):
            if path is None:
                continue
            data = src._checked_bytes(path, sha, it.id, key)
            rel, new_sha = self._write_file(f"{iid}.{ext}", data, [])
            self._conn.execute(f"UPDATE interactions SET {key}_path = ?, {key}_sha256 = ? WHERE id = ?",
                               (rel, new_sha, iid))
        return iid

    # ---- plumbing ----
    def _writable(self) -> None:
        if self.read_only:
            raise SessionLogError(f"the session log {self.path} was opened read-only; nothing can be logged to it")

    def _execute(self, sql: str, args: Sequence = ()) -> sqlite3.Cursor:
        try:
            return self._conn.execute(sql, args)
        except sqlite3.Error as e:
            raise sqlite_error(e, self.path) from None

    def _query(self, sql: str, args: Sequence = ()) -> list[tuple]:
        return self._execute(sql, args).fetchall()

    def _transaction(self):
        return _Transaction(self)


class _Transaction:
    """BEGIN IMMEDIATE ... COMMIT, ROLLBACK on any error; sqlite errors become SessionLogError."""

    def __init__(self, log: SessionLog):
        self.log = log

    def __enter__(self):
        self.log._execute("BEGIN IMMEDIATE")  # take the write lock now: a locked db fails here, in the timeout
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        conn = self.log._conn
        if exc_type is None:
            try:
                conn.execute("COMMIT")
                return False
            except sqlite3.Error as e:
                conn.execute("ROLLBACK")
                raise sqlite_error(e, self.log.path) from None
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        if isinstance(exc, sqlite3.Error):
            raise sqlite_error(exc, self.log.path) from None
        return False


def log_safely(log: SessionLog | None, session_id: int | None,
               record: InteractionRecord) -> tuple[int | None, str | None]:
    """(interaction id, None), or (None, a warning to show) when logging failed; never raises a
    SessionLogError, so the instruction's result is kept. No log (--no-log): (None, None)."""
    if log is None or session_id is None:
        return None, None
    try:
        return log.log_interaction(session_id, record), None
    except SessionLogError as e:
        return None, f"this interaction was not logged: {e}"


def start_session_safely(log: SessionLog | None, kind: str) -> tuple[int | None, str | None]:
    """Like log_safely, for starting a session."""
    if log is None:
        return None, None
    try:
        return log.start_session(kind), None
    except SessionLogError as e:
        return None, f"the session log is off for this session: {e}"


def file_sha256(path: Path | str) -> str:
    """For the weights and calibration identities."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ---- helpers ----

def _record_row(record: InteractionRecord) -> dict[str, Any]:
    if not isinstance(record.instruction, str):
        raise SessionLogError("an interaction's instruction must be text")
    row = {k: getattr(record, k) for k in _PLAIN_FIELDS}
    row["tokens"] = json.dumps([str(t) for t in record.tokens])
    row["unknown_words"] = json.dumps([str(t) for t in record.unknown_words])
    for k in _JSON_FIELDS:
        value = getattr(record, k)
        row[k] = None if value is None else json.dumps(to_jsonable(value))
    for k in ("verification_error_mm", "duration_ms"):
        row[k] = None if row[k] is None else float(row[k])
    return row


def _png_bytes(image: np.ndarray) -> bytes:
    import cv2

    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise SessionLogError(f"the frame to log must be an (H, W[, 3]) uint8 image, not {image.dtype} {image.shape}")
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise SessionLogError("the frame could not be encoded as PNG")
    return buf.tobytes()


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **{str(k): np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()
