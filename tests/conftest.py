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


def pytest_configure(config):
    """The Ctrl-C tests need SIGINT to raise: a runner started as a background job inherits it ignored."""
    from cardbot.cli.common import ctrl_c_interrupts

    ctrl_c_interrupts()


DEFAULT_WATCHDOG_S = 300  # no test may hang the suite; a module can set a tighter WATCHDOG_S


@pytest.fixture(autouse=True)
def _watchdog(request):
    """Fail a test that runs past its deadline instead of letting it hang CI (main thread, POSIX)."""
    import signal

    seconds = int(getattr(request.module, "WATCHDOG_S", DEFAULT_WATCHDOG_S))

    def expired(*_):
        raise TimeoutError(f"test still running after {seconds} s: something hangs")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


@pytest.fixture(scope="module")
def torch_one_thread():
    """The machine is shared: one torch thread for a module (small tensors gain nothing from more)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    """A tiny synthetic dataset (60 instructions, seed 1) for the baselines' tests."""
    from cardbot.data.synthetic import write_dataset

    d = tmp_path_factory.mktemp("synthetic")
    write_dataset(d, 60, seed=1)
    return d
