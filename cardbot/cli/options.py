"""Options that several commands share, spelled and explained the same way everywhere.

Values left out fall back to the settings (cardbot.toml, then CARDBOT_* variables), which is
why none of these reads an environment variable itself: `cardbot config` then tells the truth
about where a value came from.
"""

from __future__ import annotations

from typing import Annotated, Optional

import typer

CameraOpt = Annotated[Optional[str], typer.Option(
    "--camera", "-c", help="Device index (0), image, video, URL, folder of images, or sim[:SEED] "
    "(default: the `camera` setting, the virtual tabletop unless set).", show_default=False)]
ArmOpt = Annotated[Optional[str], typer.Option(
    "--arm", help="dobot | sim | dry-run (default: the `arm` setting; dry-run, nothing moves, unless set).",
    show_default=False)]
PortOpt = Annotated[Optional[str], typer.Option(
    "--port", "-p", help="Serial port of the Dobot (default: the `port` setting).", show_default=False)]
WeightsOpt = Annotated[Optional[str], typer.Option(
    "--weights", help="Lang-UNet weights file (default: the `weights` setting, the shipped card model unless set).",
    show_default=False)]
CalibrationOpt = Annotated[Optional[str], typer.Option(
    "--calibration", help="Calibration file (default: the `calibration` setting, the newest calibration unless set).", show_default=False)]
NoLogOpt = Annotated[bool, typer.Option("--no-log", help="Do not record this in the session log.")]

__all__ = ["ArmOpt", "CalibrationOpt", "CameraOpt", "NoLogOpt", "PortOpt", "WeightsOpt"]
