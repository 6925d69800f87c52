"""Settings in layers: defaults < cardbot.toml < CARDBOT_* environment < command-line flags.

Each resolved value remembers where it came from, so `cardbot config` can say so.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

from .errors import ConfigError
from .paths import data_dir


@dataclass(frozen=True)
class Settings:
    camera: str = "sim"  # camera source: device index, file, folder, URL or sim[:SEED]
    arm: str = "dry-run"  # arm backend: dobot | sim | dry-run
    port: str = ""  # serial port of a real Dobot ("" = ask `cardbot arm ports`)
    weights: str = ""  # language-model weights ("" = the shipped default)
    calibration: str = ""  # calibration file ("" = the newest one)
    card_width_mm: float = 63.0  # playing-card size on the table
    card_height_mm: float = 88.0
    frame_width_px: int = 1280  # requested capture size for live cameras
    frame_height_px: int = 720
    min_confidence: float = 0.6  # below this a card is reported as unknown
    thorough_search: str = "auto"  # on | off | auto: the detector also looks for cards on straight edges all
    #                                over the table (more time per frame); auto: on for single frames (say,
    #                                the REPL, detect) when the finder network is not installed (thorough_for)
    verbose: bool = False
    # where each value came from: "default", a file path, "env CARDBOT_X" or "flag"
    sources: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)

    def with_flags(self, **flags: Any) -> "Settings":
        """Override with command-line values; None means the flag was not given."""
        given = {k: v for k, v in flags.items() if v is not None}
        unknown = set(given) - _names()
        if unknown:
            raise ConfigError(f"unknown setting(s): {', '.join(sorted(unknown))}")
        sources = dict(self.sources) | {k: "flag" for k in given}
        return dataclasses.replace(self, **given, sources=sources)

    def thorough_for(self, single_frame: bool) -> bool:
        """Whether the detector searches thoroughly (thorough_search). auto: for single frames, and
        only when the finder network is not installed (with it, the thorough search finds no more
        cards: benchmarks/results/detect.md)."""
        if self.thorough_search == "auto":
            from .vision.finder import default_finder_path

            return single_frame and not default_finder_path().exists()
        return self.thorough_search == "on"

    def items(self) -> list[tuple[str, Any, str]]:
        return [(n, getattr(self, n), self.sources.get(n, "default")) for n in sorted(_names())]


_CHOICES = {"thorough_search": ("auto", "on", "off")}  # string settings with a fixed set of values


def _names() -> set[str]:
    return {f.name for f in fields(Settings) if f.name != "sources"}


def _coerce(name: str, raw: Any, origin: str) -> Any:
    """Turn a TOML or environment value into the field's type, or say what is wrong."""
    default = getattr(Settings, name)
    kind = type(default)
    try:
        if kind is bool:
            if isinstance(raw, bool):
                return raw
            text = str(raw).strip().lower()
            if text in ("1", "true", "yes", "on"):
                return True
            if text in ("0", "false", "no", "off", ""):
                return False
            raise ValueError(raw)
        if kind is int:
            if isinstance(raw, float) or isinstance(raw, bool):
                raise ValueError(raw)
            return int(raw)
        if kind is float:
            if isinstance(raw, bool):
                raise ValueError(raw)
            return float(raw)
        if name in _CHOICES and str(raw) not in _CHOICES[name]:
            raise ConfigError(f"{origin}: {name} = {raw!r} is not one of {', '.join(_CHOICES[name])}; fix or remove it")
        return str(raw)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{origin}: {name} = {raw!r} is not a valid {kind.__name__}; fix or remove it"
        ) from None


def default_config_path(environ: Mapping[str, str] | None = None) -> Path:
    return data_dir(environ) / "cardbot.toml"


def load_settings(config_path: Path | None = None, environ: Mapping[str, str] | None = None) -> Settings:
    """Resolve defaults, then the TOML file, then CARDBOT_* variables."""
    environ = os.environ if environ is None else environ
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}

    explicit = config_path is not None or "CARDBOT_CONFIG" in environ
    path = Path(config_path or environ.get("CARDBOT_CONFIG") or default_config_path(environ))
    if path.exists():
        try:
            table = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
            raise ConfigError(f"{path}: not valid TOML ({e}); fix the file or pass another --config") from None
        for key, raw in table.items():
            name = key.replace("-", "_")
            if name not in _names():
                raise ConfigError(f"{path}: unknown setting '{key}'; known: {', '.join(sorted(_names()))}")
            values[name] = _coerce(name, raw, str(path))
            sources[name] = str(path)
    elif explicit:
        raise ConfigError(f"config file {path} does not exist; create it or drop --config")

    for name in _names():
        var = f"CARDBOT_{name.upper()}"
        if var in environ:
            values[name] = _coerce(name, environ[var], f"environment {var}")
            sources[name] = f"env {var}"
    return Settings(**values, sources=sources)
