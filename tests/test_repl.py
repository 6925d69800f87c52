"""`cardbot repl` through the real CLI: driven through a real pty (line editing, history across
runs, :commands, Ctrl-C during a move of the simulated arm, Ctrl-C at the prompt, Ctrl-D), a
piped script, bare `cardbot`, and the start-up errors (no arm, locked log) with nothing moved."""

from __future__ import annotations

import fcntl
import os
import pty
import re
import select
import signal
import sqlite3
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cardbot.assistant import default_weights_path
from cardbot.cli.app import app

ROOT = Path(__file__).resolve().parent.parent
WATCHDOG_S = 240
SEEDS = (8, 5, 1, 3)
MOVES = ("one space left", "one space right", "a little to the right", "a little to the left", "up a bit",
         "down a bit", "to the center")
RELATIONS = ("below", "above", "to the left of", "to the right of")
ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b[()][A-Z0-9]|\x1b[=>]|\r")
_found: dict = {}

needs_weights = pytest.mark.skipif(not default_weights_path().is_file(), reason="no Lang-UNet weights in weights/")


def scenario() -> tuple[str, str]:
    """(camera, instruction) that the default model plans on a virtual deal. The model decides
    (and the default weights change), so it is searched for among plain instructions, not assumed."""
    if "found" not in _found:
        from cardbot.assistant import Assistant, AssistantConfig

        _found["found"] = None
        for seed in SEEDS:
            with Assistant(AssistantConfig(camera=f"sim:{seed}")) as bot:
                ranks = [c.code[:-1] for c in bot.source.scene.cards]
                texts = [f"move the {r} {m}" for r in ranks for m in MOVES] + \
                        [f"put the {r} {rel} the {o}" for r in ranks for o in ranks if o != r for rel in RELATIONS]
                text = next((t for t in texts if bot.say(t).refusal is None), None)
            if text is not None:
                _found["found"] = (f"sim:{seed}", text)
                break
    if _found["found"] is None:
        pytest.skip(f"the default weights refuse every plain instruction on deals {SEEDS}")
    return _found["found"]


def child_env(home: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CARDBOT_")}
    env.update(CARDBOT_HOME=str(home), PYTHONPATH=str(ROOT), TERM="xterm", COLUMNS="200", LINES="50")
    return env


class Pty:
    """`python -m cardbot ARGS` on a real pseudo-terminal: send keys, wait for text, get the exit code."""

    def __init__(self, args: list[str], home: Path):
        self.pid, self.fd = pty.fork()
        if self.pid == 0:  # the child: cardbot on the pty's slave side
            os.chdir(ROOT)
            os.execve(sys.executable, [sys.executable, "-m", "cardbot", *args], child_env(home))
        fcntl.ioctl(self.fd, termios.TIOCSWINSZ, struct.pack("HHHH", 50, 200, 0, 0))
        self.seen = ""  # everything read so far, ANSI codes taken out
        self.pos = 0  # expect() searches from here
        self.status = None

    def _read(self, timeout_s: float) -> bool:
        ready, _, _ = select.select([self.fd], [], [], timeout_s)
        if not ready:
            return True
        try:
            data = os.read(self.fd, 65536)
        except OSError:  # EIO: the child closed the terminal
            return False
        if not data:
            return False
        self.seen += ANSI.sub("", data.decode("utf-8", "replace"))
        return True

    def expect(self, text: str, timeout_s: float = 60.0) -> str:
        """Wait until `text` appears after the last match; the output up to and including it."""
        deadline = time.monotonic() + timeout_s
        while True:
            at = self.seen.find(text, self.pos)
            if at >= 0:
                chunk = self.seen[self.pos:at + len(text)]
                self.pos = at + len(text)
                return chunk
            if time.monotonic() > deadline or not self._read(0.2):
                raise AssertionError(f"did not see {text!r}; the output after the last match was:\n"
                                     f"{self.seen[self.pos:][-3000:]}")

    def prompt(self, timeout_s: float = 60.0) -> str:
        return self.expect("cardbot> ", timeout_s)

    def send(self, keys: str) -> None:
        os.write(self.fd, keys.encode())

    def line(self, text: str) -> str:
        """Type a line, press Enter, and return what it printed up to the next prompt."""
        self.send(text + "\r")
        self.expect(text)  # the terminal's echo
        return self.prompt()

    def wait(self, timeout_s: float = 30.0) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.status = os.waitstatus_to_exitcode(status)
                return self.status
            self._read(0.1)
        raise AssertionError(f"cardbot did not exit; last output:\n{self.seen[-2000:]}")

    def close(self) -> None:
        if self.status is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
                os.waitpid(self.pid, 0)
            except ProcessLookupError:
                pass
        os.close(self.fd)


@pytest.fixture()
def spawn(tmp_path):
    made = []

    def start(*args: str) -> Pty:
        p = Pty(list(args), tmp_path / "home")
        made.append(p)
        return p

    yield start
    for p in made:
        p.close()


def log_rows(home: Path) -> list[tuple]:
    with sqlite3.connect(home / "sessions.db") as con:
        return con.execute("SELECT s.kind, i.instruction, i.refusal, i.result, i.frame_path FROM interactions i "
                           "JOIN sessions s ON s.id = i.session_id ORDER BY i.id").fetchall()


@needs_weights
def test_a_session_at_the_terminal(spawn, tmp_path):
    import json

    camera, text = scenario()
    home = tmp_path / "home"
    p = spawn("repl", "--camera", camera, "--arm", "sim", "--yes")
    p.prompt()
    assert all(c in p.line(":help") for c in (":look", ":undo", ":dry", ":home", ":stop", ":quit"))
    assert "unknown command :bogus; :help lists the commands" in p.line(":bogus")
    assert "nothing to undo" in p.line(":undo")
    said = p.line(text)
    assert "moving the" in said and "done: 7 of 7 steps on the sim arm" in said and "from the intended place" in said
    assert "cards seen" in p.line(":look")
    undone = p.line(":undo")
    assert "goes back to" in undone and "done: 7 of 7 steps on the sim arm" in undone
    assert "nothing to undo" in p.line(":undo")
    assert "dry run on" in p.line(":dry")
    assert "dry run: nothing moved" in p.line(text)
    assert "dry run off: the sim arm moves" in p.line(":dry")
    assert "home: x=" in p.line(":home")
    assert "stopped: the arm's queue was cleared" in p.line(":stop")
    # Ctrl-C at the prompt throws the half-typed line away: the next line is read on its own
    p.send("move the card somewhere")
    p.expect("somewhere")
    # a person's Ctrl-C comes long after the echo. One sent the instant the echo is seen may land
    # while readline is still handling the keys, before it waits for input again, and Python then
    # notices it only at the next key: the likely cause of one CI failure on a loaded machine
    time.sleep(1.0)
    p.send("\x03")
    p.prompt()
    assert "cards seen" in p.line(":look")
    p.send("\x04")  # Ctrl-D leaves
    assert p.wait() == 0
    rows = log_rows(home)
    assert [r[:2] for r in rows] == [("repl", text), ("repl", ":undo"), ("repl", text)]
    results = [json.loads(r[3]) for r in rows]
    assert results[0]["moved"] and results[0]["ok"] and results[1]["moved"] and results[1]["ok"]
    assert results[2] == {"mode": "dry-run", "moved": False, "ok": True}
    assert all(r[4] for r in rows)  # every row kept its frame
    history = (home / "repl_history").read_text()
    assert text in history and ":undo" in history


@needs_weights
def test_ctrl_c_during_a_move_stops_the_arm_and_returns_to_the_prompt(spawn, tmp_path):
    import json

    camera, text = scenario()
    p = spawn("repl", "--camera", camera, "--arm", "sim", "--yes", "--sim-speed", "1")  # real arm speed
    p.prompt()
    p.send(text + "\r")
    p.expect("Ctrl-C stops the arm")
    time.sleep(0.5)  # the arm is on its way to the card
    p.send("\x03")
    stopped = p.prompt()
    assert "stopped: interrupted (Ctrl-C) at step" in stopped
    assert "the arm was stopped and the pump turned off" in stopped and "done: 7 of 7" not in stopped
    assert "nothing to undo" in p.line(":undo")  # an interrupted move is not undone blindly
    assert "cards seen" in p.line(":look")  # the REPL and the arm still work
    p.send(":quit\r")
    assert p.wait() == 0
    rows = log_rows(tmp_path / "home")
    assert len(rows) == 1 and rows[0][1] == text
    result = json.loads(rows[0][3])
    assert result["ok"] is False and result["error_type"] == "ExecutionInterrupted"


@pytest.mark.slow  # two cardbot processes (or a lock timeout): about 10-20 s
def test_history_is_kept_across_runs(spawn, tmp_path):
    p = spawn("repl", "--no-log")
    p.prompt()
    p.line(":help")
    p.send("\x04")
    assert p.wait() == 0
    assert ":help" in (tmp_path / "home" / "repl_history").read_text()
    p = spawn("repl", "--no-log")
    p.prompt()
    p.send("\x1b[A")  # arrow up: the last line of the earlier run
    p.expect(":help")
    p.send("\r")
    assert ":undo" in p.prompt() and "put the last moved card back" in p.seen
    p.send("\x04")
    assert p.wait() == 0


@pytest.mark.slow  # two cardbot processes (or a lock timeout): about 10-20 s
@needs_weights
def test_a_piped_script(tmp_path):
    camera, text = scenario()
    home = tmp_path / "home"
    script = f"# comments and blank lines are skipped\n\n:help\n{text}\n:undo\n:frobnicate\nxyzzy plugh\n"
    p = subprocess.run([sys.executable, "-m", "cardbot", "repl", "--camera", camera, "--arm", "sim", "--yes"],
                       input=script, capture_output=True, text=True, env=child_env(home), cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "cardbot> " not in p.stdout + p.stderr  # no prompt noise when the lines come from a pipe
    assert p.stdout.count("done: 7 of 7 steps on the sim arm") == 2  # the instruction and the undo
    assert "unknown command :frobnicate" in p.stderr and "don't know any of these words" in p.stderr
    assert [r[1] for r in log_rows(home)] == [text, ":undo", "xyzzy plugh"]
    assert not (home / "repl_history").exists()  # a script is not typed history
    # without --yes a pipe cannot confirm a move: nothing moves, and it says how to move
    p = subprocess.run([sys.executable, "-m", "cardbot", "repl", "--camera", camera, "--arm", "sim", "--no-log"],
                       input=f"{text}\n", capture_output=True, text=True, env=child_env(home), cwd=ROOT,
                       timeout=120)
    assert "not moving: no terminal to ask for confirmation" in p.stderr and "--yes" in p.stderr
    assert "done: 7 of 7" not in p.stdout


def test_bare_cardbot_opens_the_repl_and_help_still_works(tmp_path):
    p = subprocess.run([sys.executable, "-m", "cardbot"], input=":help\n:quit\n", capture_output=True, text=True,
                       env=child_env(tmp_path / "home"), cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "put the last moved card back" in p.stdout and "dry run, nothing moves" in p.stdout
    r = CliRunner().invoke(app, ["--help"])
    assert r.exit_code == 0 and "repl" in r.stdout and "replay" in r.stdout


def test_no_arm_on_the_port_fails_before_the_prompt(tmp_path):
    r = CliRunner().invoke(app, ["repl", "--arm", "dobot", "--port", "/dev/cardbot-no-such-port", "--no-log"],
                           input="move the 5 up\n")
    assert r.exit_code == 4, r.output
    assert "Traceback" not in r.output and "cards seen" not in r.output


def test_locked_log_fails_before_anything_moves(isolated_home):
    from cardbot.session import SessionLog

    SessionLog.open(isolated_home / "sessions.db").close()
    holder = sqlite3.connect(isolated_home / "sessions.db", isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        r = CliRunner().invoke(app, ["repl", "--camera", "sim:8", "--arm", "sim", "--yes"], input=":look\n")
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    assert r.exit_code == 6 and "locked" in r.output and "--no-log" in r.output
    assert "cards seen" not in r.output


@pytest.mark.slow  # two cardbot processes (or a lock timeout): about 10-20 s
@needs_weights
def test_a_log_locked_mid_session_keeps_the_result_and_says_so(spawn, tmp_path):
    camera, text = scenario()
    home = tmp_path / "home"
    p = spawn("repl", "--camera", camera)
    p.prompt()
    holder = sqlite3.connect(home / "sessions.db", isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")  # another program holds the log now
    try:
        said = p.line(text)
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    assert "dry run: nothing moved" in said and "plan:" in said  # the result is shown in full
    assert "this interaction was not logged" in said and "locked" in said
    assert "dry run: nothing moved" in p.line(text)
    p.send("\x04")
    assert p.wait() == 0  # at a terminal, leaving is exit 0 even so
    assert [r[1] for r in log_rows(home)] == [text]  # the second one, once the lock was gone
