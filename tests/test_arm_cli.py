"""`cardbot arm` through Typer's CliRunner and, for `simulate`, a real subprocess."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from cardbot.cli import arm_cmd
from cardbot.cli.common import new_app
from cardbot.config import load_settings
from cardbot.sim.dobot_sim import DobotSimulator

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _app() -> typer.Typer:
    app = new_app("test root")

    @app.callback()
    def root(ctx: typer.Context) -> None:
        ctx.obj = load_settings()

    arm_cmd.register(app)
    return app


APP_SCRIPT = """
import typer
from cardbot.cli import arm_cmd
from cardbot.cli.common import new_app
app = new_app("t")
@app.callback()
def root() -> None: pass
arm_cmd.register(app)
app()
"""


WATCHDOG_S = 40  # a hang fails the test after this long (see conftest.py)


def test_move_on_the_simulator_backend():
    r = runner.invoke(_app(), ["arm", "move", "230", "20", "40", "--backend", "sim"])
    assert r.exit_code == 0, r.output
    assert "x=230.0 y=20.0 z=40.0" in r.stdout


def test_unsafe_move_is_one_line_and_exit_code_4():
    r = runner.invoke(_app(), ["arm", "move", "400", "0", "30", "--dry-run"])
    assert r.exit_code == 4
    assert "farther than 320.0 mm" in r.output and "radius_mm[1]" in r.output and "Traceback" not in r.output


def test_dry_run_prints_every_command():
    r = runner.invoke(_app(), ["arm", "suction", "on", "--dry-run"])
    assert r.exit_code == 0, r.output
    for line in ("[dry-run] connect", "[dry-run] suction on", "[dry-run] suction off (pump off)"):
        assert line in r.output
    r = runner.invoke(_app(), ["arm", "pose", "--dry-run"])
    assert r.exit_code == 0 and "x=200.0 y=0.0 z=50.0" in r.stdout


def test_port_flag_drives_the_dobot_backend():
    with DobotSimulator(time_scale=10) as sim:
        for args, words in ((["home"], "x=200.0"), (["move", "240", "0", "30", "--mode", "movl"], "x=240.0"),
                            (["pose"], "x=240.0"), (["suction", "on"], "suction on"), (["stop"], "stopped")):
            r = runner.invoke(_app(), ["arm", *args, "--port", sim.port])
            assert r.exit_code == 0, r.output
            assert words in r.stdout
        assert not sim.pump_on  # every command turns it off when it exits
        assert sim.commands()[0].name() == "GET_DEVICE_SN"


def test_port_from_settings_and_missing_port(monkeypatch):
    with DobotSimulator(time_scale=10) as sim:
        monkeypatch.setenv("CARDBOT_ARM", "dobot")
        monkeypatch.setenv("CARDBOT_PORT", sim.port)
        r = runner.invoke(_app(), ["arm", "pose"])
        assert r.exit_code == 0 and "x=200.0" in r.stdout, r.output
    monkeypatch.setenv("CARDBOT_PORT", "")
    r = runner.invoke(_app(), ["arm", "pose"])
    assert r.exit_code == 2 and "no serial port" in r.output
    r = runner.invoke(_app(), ["arm", "pose", "--port", "/dev/does-not-exist"])
    assert r.exit_code == 4 and "not found" in r.output


def test_ports_lists_and_probes():
    r = runner.invoke(_app(), ["arm", "ports", "--timeout", "0.05"])
    assert r.exit_code == 0, r.output


def test_simulate_runs_standalone_and_stock_pydobot_connects(tmp_path):
    import pydobot

    link = tmp_path / "dobot"
    proc = subprocess.Popen([sys.executable, "-c", APP_SCRIPT, "arm", "simulate", "--time-scale", "10",
                             "--link", str(link)], cwd=ROOT, env=os.environ | {"PYTHONPATH": str(ROOT)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/") and os.path.realpath(link) == path
        bot = pydobot.Dobot(str(link))  # any Dobot client, stock pydobot included
        assert bot.pose()[:3] == (200.0, 0.0, 50.0)
        bot.move_to(230.0, 0.0, 40.0, 0.0, wait=True)
        assert bot.pose()[0] == pytest.approx(230.0)
        bot.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0 and "simulator stopped" in err and not link.exists()


def test_ctrl_c_stops_a_command_started_with_sigint_ignored(tmp_path):
    """A shell's background job inherits SIGINT ignored; cardbot still stops on Ctrl-C."""
    link = tmp_path / "dobot"
    proc = subprocess.Popen([sys.executable, "-c", APP_SCRIPT, "arm", "simulate", "--link", str(link)],
                            cwd=ROOT, env=os.environ | {"PYTHONPATH": str(ROOT)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert proc.stdout.readline().strip().startswith("/dev/pts/")
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise AssertionError("Ctrl-C did not stop a command started with SIGINT ignored") from None
    assert proc.returncode == 0 and "simulator stopped" in err
