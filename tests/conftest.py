import os
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture(autouse=True)
def isolated_home(tmp_path, monkeypatch):
    """Every test gets its own data directory and no stray CARDBOT_* settings."""
    for key in list(os.environ):
        if key.startswith("CARDBOT_") and key not in ("CARDBOT_BLOCKS_DIR",):
            monkeypatch.delenv(key, raising=False)
    home = tmp_path / "cardbot-home"
    monkeypatch.setenv("CARDBOT_HOME", str(home))
    return home


@pytest.fixture
def shared_dir() -> Path:
    if not SHARED.exists():
        pytest.skip(f"shared data folder {SHARED} is not present")
    return SHARED
