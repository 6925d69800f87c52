"""Which library runs cardbot's two networks at inference: numpy or torch.

numpy needs no torch import (about two seconds of CPU), which is most of a one-shot command's
start; torch's convolutions are faster per frame, which pays for its import in long sessions.
CARDBOT_INFERENCE=numpy|torch chooses; unset, one-shot commands use numpy and long sessions call
`prefer_torch()` first.
"""

from __future__ import annotations

import os

from .errors import ConfigError

ENV = "CARDBOT_INFERENCE"


def backend() -> str:
    """"numpy" or "torch" (default numpy); ConfigError for anything else."""
    value = os.environ.get(ENV, "numpy").strip().lower() or "numpy"
    if value not in ("numpy", "torch"):
        raise ConfigError(f"{ENV}={value!r}: use numpy or torch")
    return value


def prefer_torch() -> None:
    """For a long session (the REPL, replay, detect --watch, the closed loop): torch, unless the
    user chose otherwise."""
    os.environ.setdefault(ENV, "torch")
