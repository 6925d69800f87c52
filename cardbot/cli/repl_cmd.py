"""`cardbot repl` (and bare `cardbot`): a prompt where each line is an instruction."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from .common import err, out, settings_of
from .options import ArmOpt, CalibrationOpt, CameraOpt, NoLogOpt, PortOpt, WeightsOpt


def register(app: typer.Typer) -> None:
    @app.command("repl")
    def repl(
        ctx: typer.Context,
        camera: CameraOpt = None,
        arm: ArmOpt = None,
        port: PortOpt = None,
        weights: WeightsOpt = None,
        calibration: CalibrationOpt = None,
        yes: Annotated[bool, typer.Option("--yes", "-y", help="Move the arm without asking first "
                                          "(needed to move when the lines come from a pipe).")] = False,
        no_log: NoLogOpt = False,
        sim_speed: Annotated[float, typer.Option("--sim-speed", help="How many times faster than a real arm the "
                                                 "simulated arm moves.", min=0.1, max=1000.0)] = 50.0,
    ) -> None:
        """Open a prompt: type instructions (or :help); piped scripts work too (`cardbot repl < script.txt`)."""
        raise typer.Exit(run_repl(ctx, camera=camera, arm=arm, port=port, weights=weights, calibration=calibration,
                                  yes=yes, no_log=no_log, sim_speed=sim_speed))


def run_repl(ctx: typer.Context, *, camera: Optional[str] = None, arm: Optional[str] = None,
             port: Optional[str] = None, weights: Optional[str] = None, calibration: Optional[str] = None,
             yes: bool = False, no_log: bool = False, sim_speed: float = 50.0) -> int:
    """Open camera, model and arm, then loop; the exit code. Bare `cardbot` calls this with defaults."""
    import dataclasses
    from ..inference import prefer_torch

    prefer_torch()  # a long session

    from ..assistant import Assistant, AssistantConfig
    from ..repl import LineReader, Repl, history_path
    from ..session import SessionLog
    from .say_cmd import log_result, show_result

    settings = settings_of(ctx).with_flags(camera=camera, arm=arm, port=port, weights=weights,
                                           calibration=calibration)
    log = sid = None
    if not no_log:  # a locked or read-only log stops here, before anything moves
        log = SessionLog.open()
        sid = log.start_session("repl")
    try:
        config = dataclasses.replace(AssistantConfig.from_settings(settings), sim_time_scale=sim_speed)
        with Assistant(config) as bot:
            for note in bot.notes:
                err.print(note, markup=False)
            bot.connect_arm()  # a missing or alarmed arm fails now, before the first prompt
            repl = Repl(bot, LineReader(history_path()), show=lambda result: show_result(result, False),
                        log=lambda result: log_result(log, sid, result, bot), ask=_ask, out=out, err=err, yes=yes)
            return repl.run()
    finally:
        if log is not None:
            log.close()


def _ask(question: str) -> bool:
    try:
        return typer.confirm(question, default=False, err=True)
    except typer.Abort:  # Ctrl-C or Ctrl-D at the question: that is a no
        err.print("")
        return False


__all__ = ["register", "run_repl"]
