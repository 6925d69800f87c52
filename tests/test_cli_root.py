import json
import os
import subprocess
import sys

from typer.testing import CliRunner

from cardbot import __version__
from cardbot.cli.app import app

runner = CliRunner()


def test_version_and_help():
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and __version__ in r.stdout
    r = runner.invoke(app, ["-h"])
    assert r.exit_code == 0 and "detect" in r.stdout and "config" in r.stdout


def test_config_shows_sources(tmp_path, monkeypatch):
    cfg = tmp_path / "c.toml"
    cfg.write_text('camera = "3"\n')
    monkeypatch.setenv("CARDBOT_ARM", "sim")
    r = runner.invoke(app, ["--config", str(cfg), "config", "--json"])
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["settings"]["camera"] == {"value": "3", "source": str(cfg)}
    assert data["settings"]["arm"] == {"value": "sim", "source": "env CARDBOT_ARM"}


def test_bad_config_is_one_red_line_and_nonzero(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("camera = = 1\n")
    env = {k: v for k, v in os.environ.items() if k != "CARDBOT_DEBUG"}
    p = subprocess.run([sys.executable, "-m", "cardbot", "--config", str(cfg), "config"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode == 2
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "not valid TOML" in lines[0]
    assert "Traceback" not in p.stderr


def test_debug_shows_traceback(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("camera = = 1\n")
    env = dict(os.environ, CARDBOT_DEBUG="1")
    p = subprocess.run([sys.executable, "-m", "cardbot", "--config", str(cfg), "config"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode != 0 and "Traceback" in p.stderr
