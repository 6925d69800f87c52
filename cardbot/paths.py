"""Where cardbot keeps its files: the data directory and the project's shipped folders."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Mapping

# The repository root when running from a checkout (weights/, calibration/ live there).
PROJECT_ROOT = Path(__file__).resolve().parent.parent


def data_dir(environ: Mapping[str, str] | None = None) -> Path:
    """The per-user data directory; CARDBOT_HOME moves it. Created on first use by callers."""
    environ = os.environ if environ is None else environ
    home = environ.get("CARDBOT_HOME")
    if home:
        return Path(home).expanduser()
    if sys.platform == "win32":
        base = Path(environ.get("APPDATA", Path.home() / "AppData" / "Roaming"))
    elif sys.platform == "darwin":
        base = Path.home() / "Library" / "Application Support"
    else:
        base = Path(environ.get("XDG_DATA_HOME", Path.home() / ".local" / "share"))
    return base / "cardbot"


def weights_dir() -> Path:
    return PROJECT_ROOT / "weights"


def shipped_calibration_dir() -> Path:
    return PROJECT_ROOT / "calibration"
