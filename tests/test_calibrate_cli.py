"""`cardbot calibrate` through the real CLI: unattended in simulation, offline recompute, refusals,
and driven as a person would in a terminal (a pty) against the Dobot simulator on a pty."""

import json
import os
import pty
import re
import select
import sys
import time

import pytest
from typer.testing import CliRunner

from cardbot.calibration import load_calibration, newest_calibration

ENTRY = ("from cardbot.cli.app import app\n"
         "from cardbot.cli import calibrate_cmd\n"
         "if not any(g.name == 'calibrate' for g in app.registered_groups):\n"
         "    calibrate_cmd.register(app)\n"
         "app()\n")


@pytest.fixture
def cli():
    from cardbot.cli import calibrate_cmd
    from cardbot.cli.app import app

    if not any(g.name == "calibrate" for g in app.registered_groups):
        calibrate_cmd.register(app)
    return app


def _run(app, args):
    return CliRunner().invoke(app, args, catch_exceptions=False)


def test_unattended_simulated_walkthrough_json(cli, isolated_home):
    r = _run(cli, ["calibrate", "--camera", "sim", "--arm", "sim", "--yes", "--json", "--name", "desk"])
    assert r.exit_code == 0, r.output
    obj = json.loads(r.stdout.strip().splitlines()[-1])
    assert obj["name"] == "desk" and obj["points"] == 6
    assert obj["rms_mm"] < 1.0 and obj["true_rms_mm"] < 1.5
    folder = isolated_home / "calibration"
    cal = load_calibration(folder / "desk.json")
    assert newest_calibration(folder) == folder / "desk.json"
    samples = folder / "desk.samples"
    assert (samples / "samples.json").is_file() and (samples / "background.png").is_file()
    assert len(list(samples.glob("point-*.png"))) == 6
    # offline recompute from the saved frames gives the same fit
    r = _run(cli, ["calibrate", "--from-samples", str(samples), "--name", "desk2", "--json"])
    assert r.exit_code == 0, r.output
    again = load_calibration(folder / "desk2.json")
    assert abs(again.rms_mm - cal.rms_mm) < 1e-6
    # --check re-measures against the newest and says it holds
    r = _run(cli, ["calibrate", "--check", "--camera", "sim", "--arm", "sim", "--yes", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout.strip().splitlines()[-1])["holds"] is True


def test_rms_limit_refuses_to_save(cli, isolated_home):
    r = _run(cli, ["calibrate", "--camera", "sim", "--arm", "sim", "--yes", "--points", "5", "--name", "strict",
                   "--max-rms", "0.0001", "--table-z", "-44.7"])
    assert r.exit_code == 4
    assert "not saved: the RMS residual" in r.stderr and "exceeds the limit 0.00 mm" in r.stderr
    assert not (isolated_home / "calibration" / "strict.json").exists()
    assert (isolated_home / "calibration" / "strict.samples" / "samples.json").is_file()


def test_bad_files_and_options_give_one_clear_line(cli, tmp_path):
    bad = tmp_path / "x.samples"
    bad.mkdir()
    r = _run(cli, ["calibrate", "--from-samples", str(bad)])
    assert r.exit_code == 4 and "holds no samples.json" in r.stderr
    (bad / "samples.json").write_text("{broken")
    r = _run(cli, ["calibrate", "--from-samples", str(bad)])
    assert r.exit_code == 4 and "corrupt" in r.stderr and "Traceback" not in r.stderr
    r = _run(cli, ["calibrate", "--camera", "sim", "--arm", "dry-run"])
    assert r.exit_code == 2 and "dry-run arm cannot calibrate" in r.stderr
    r = _run(cli, ["calibrate", "--camera", "sim", "--arm", "sim", "--points", "3", "--yes"])
    assert r.exit_code == 4 and "at least 4" in r.stderr


class Terminal:
    """A child process on a pseudo-terminal, read and typed into like a person would."""

    def __init__(self, argv, env):
        self.pid, self.fd = pty.fork()
        if self.pid == 0:  # the child: cardbot in a terminal of its own
            os.execve(argv[0], argv, env)
        self.text, self.pos = "", 0

    def expect(self, pattern, timeout_s=60.0) -> re.Match:
        """Wait for the pattern in what appeared since the last match (like pexpect); return the match."""
        deadline = time.monotonic() + timeout_s
        while True:
            m = re.compile(pattern).search(self.text, self.pos)
            if m:
                self.pos = m.end()
                return m
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"{pattern!r} not seen; the terminal shows:\n{self.text[-3000:]}")
            ready, _, _ = select.select([self.fd], [], [], left)
            if ready:
                try:
                    chunk = os.read(self.fd, 4096)
                except OSError:
                    chunk = b""
                if not chunk:
                    raise AssertionError(f"{pattern!r} not seen before the program ended:\n{self.text[-3000:]}")
                self.text += chunk.decode("utf-8", "replace")

    def type(self, keys: str):
        os.write(self.fd, keys.encode())

    def wait(self, timeout_s=30.0) -> int:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if select.select([self.fd], [], [], 0.05)[0]:  # a bare read would block on a silent program
                try:
                    self.text += os.read(self.fd, 4096).decode("utf-8", "replace")
                except OSError:
                    pass
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                return os.waitstatus_to_exitcode(status)
        os.kill(self.pid, 9)
        raise AssertionError("the program did not exit")


@pytest.mark.slow
def test_walkthrough_typed_in_a_terminal_with_a_redo_and_ctrl_c(isolated_home, tmp_path):
    """Against the Dobot simulator on a pty (the real dobot backend): the person jogs the cup with
    an arrow key and typed offsets, leaves point 3 off its card, redoes the flagged points, and
    measures the table height; a second run is stopped with Ctrl-C mid-walkthrough."""
    from cardbot.sim.dobot_sim import DobotSimulator

    env = dict(os.environ, CARDBOT_HOME=str(isolated_home), PYTHONPATH=os.getcwd(), NO_COLOR="1", COLUMNS="200")
    with DobotSimulator(time_scale=20.0) as sim:
        term = Terminal([sys.executable, "-c", ENTRY, "calibrate", "--camera", "sim", "--port", sim.port,
                         "--points", "6", "--name", "typed", "--json"], env)
        term.expect(r"Clear the task area")
        term.type("\n")
        for k in range(1, 7):
            term.expect(rf"\? point {k}/6: place one card")
            if k == 2:
                term.type("\x1b[A\n")  # one arrow press: 1 mm forward, still on the card
                term.expect(r"cup at \(176\.0, 0\.0")
                term.expect(rf"\? point {k}/6: place one card")
            if k == 3:
                term.type("y+12\n")  # the cup leaves the card's centre
                term.expect(r"cup at \(175\.0, -88\.0")
                term.expect(rf"\? point {k}/6: place one card")
            term.type("\n")
        # the table height: the simulated person's eyes suggest each answer; Enter takes it
        while term.expect(r"\? table height: the cup is at z = |table height: z = ").group(0).startswith("?"):
            term.type("\n")
        m = term.expect(r"one of points ([\d, ]+) is about [\d.]+ mm off|point (\d) is [\d.]+ mm off")
        flagged = [int(v) for v in re.findall(r"\d", m.group(1) or m.group(2))]
        assert 3 in flagged
        term.type("r\n")  # redo the flagged point(s): each is placed again and confirmed
        for k in flagged:
            term.expect(rf"\? point {k} \(redo\): place one card")
            term.type("\n")
        assert term.wait() == 0
        assert "saved " in term.text
        obj = json.loads(re.findall(r"\{\"name\": \"typed\".*?\}", term.text)[-1])
        assert obj["points"] == 6 and obj["rms_mm"] < 1.0 and obj["true_rms_mm"] < 1.5

        # Ctrl-C while the walkthrough waits for the person: the arm stops, the pump is off
        term = Terminal([sys.executable, "-c", ENTRY, "calibrate", "--camera", "sim", "--port", sim.port,
                         "--name", "stopped"], env)
        term.expect(r"Clear the task area")
        term.type("\n")
        term.expect(r"\? point 1/6: place one card")
        term.type("\x03")
        code = term.wait(90.0)  # a hang, not speed: on a loaded 2-core host 30 s was once too short
        assert code == 130
        lines = [ln for ln in term.text.splitlines() if "interrupted" in ln]
        assert len(lines) == 1 and "arm was stopped and its pump turned off" in lines[0]
        assert "Traceback" not in term.text
        assert not sim.pump_on and not sim.moving and sim.queue_length == 0
        assert not (isolated_home / "calibration" / "stopped.json").exists()
