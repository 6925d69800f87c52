"""`cardbot say "INSTRUCTION"`: see, understand, plan and (with an arm) do one instruction."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import err, out, settings_of
from .options import ArmOpt, CalibrationOpt, CameraOpt, NoLogOpt, PortOpt, WeightsOpt

EXIT_REFUSED = 2
EXIT_ARM_FAILED = 4
EXIT_NOT_LOGGED = 6


def register(app: typer.Typer) -> None:
    @app.command("say")
    def say(
        ctx: typer.Context,
        instruction: Annotated[str, typer.Argument(help='What to do, e.g. "move the 7 one space left of the 3".',
                                                   show_default=False)],
        camera: CameraOpt = None,
        arm: ArmOpt = None,
        port: PortOpt = None,
        weights: WeightsOpt = None,
        calibration: CalibrationOpt = None,
        overlay: Annotated[Optional[Path], typer.Option("--overlay", help="Write the frame with heat maps, pick "
                                                        "and place to this PNG/JPEG.", show_default=False)] = None,
        as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object for scripts.")] = False,
        yes: Annotated[bool, typer.Option("--yes", "-y", help="Move the arm without asking first.")] = False,
        no_log: NoLogOpt = False,
    ) -> None:
        """Do one instruction with the cards on the table (a dry run unless an arm is given)."""
        from ..assistant import Assistant, AssistantConfig
        from ..interpret import check_instruction
        from ..session import SessionLog

        settings = settings_of(ctx).with_flags(camera=camera, arm=arm, port=port, weights=weights,
                                               calibration=calibration)
        check_instruction(instruction)  # bad text fails before anything loads
        if overlay is not None:
            _check_overlay_path(overlay)
        log = sid = None
        if not no_log:  # a locked or read-only log stops here, before anything moves
            log = SessionLog.open()
            sid = log.start_session("say")
        try:
            config = AssistantConfig.from_settings(settings)
            with Assistant(config) as bot:
                for note in bot.notes:
                    err.print(note, markup=False)
                result = bot.say(instruction, confirm=None if yes or as_json else _ask)
                if as_json and not yes and config.arm != "dry-run" and result.plan is not None \
                        and not result.result.get("moved"):
                    err.print("note: with --json the arm only moves with --yes", markup=False)
                warning = log_result(log, sid, result, bot)
                show_result(result, as_json)
                if overlay is not None:
                    from ..overlay import write_image
                    from ..ui import draw_say_overlay

                    write_image(overlay, draw_say_overlay(result.frame.image_bgr, result, bot.calibration))
                    err.print(f"overlay written to {overlay}", markup=False)
        finally:
            if log is not None:
                log.close()
        if warning:
            err.print(f"[yellow]warning:[/] {warning}")
        code = _exit_code(result)
        if warning and code == 0:
            code = EXIT_NOT_LOGGED
        if code:
            raise typer.Exit(code)


def _ask(plan) -> bool:
    from ..planner import card_name

    if not sys.stdin.isatty():
        err.print("not moving: no terminal to ask for confirmation; pass --yes to move without asking",
                  markup=False)
        return False
    return typer.confirm(f"Move the {card_name(plan.card)} now?", default=False, err=True)


def _check_overlay_path(path: Path) -> None:
    from ..errors import BadInput

    if path.suffix.lower() not in (".png", ".jpg", ".jpeg", ".bmp"):
        raise BadInput(f"overlay path {path}: use a .png or .jpg file name")
    if not path.parent.exists():
        raise BadInput(f"overlay path {path}: folder {path.parent} does not exist")


def _exit_code(result) -> int:
    if result.refusal is not None:
        return EXIT_REFUSED
    if result.result.get("ok") is False:
        return 1 if str(result.result.get("error", "")).startswith("cancelled") else EXIT_ARM_FAILED
    return 0


def log_result(log, sid, result, bot) -> str | None:
    """Record the interaction; a failure is a warning (the result is still shown)."""
    from ..session import InteractionRecord, file_sha256, log_safely

    if log is None:
        return None
    cal = bot.calibration
    j = result.to_json()
    arrays = None
    if result.model is not None:
        arrays = {"attention": result.model.attention, "heat_start": result.model.heat_start,
                  "heat_end": result.model.heat_end}
    record = InteractionRecord(
        instruction=result.instruction, tokens=tuple(j["tokens"]), unknown_words=tuple(j["unknown_words"]),
        detections=j["detections"], pick=j["pick"], place=j["place"], refusal=result.refusal,
        plan=result.plan.to_json() if result.plan else None, result=j["result"],
        model_outputs=None if result.model is None else {"start_board": list(result.model.start_board),
                                                         "end_board": list(result.model.end_board)},
        verification_error_mm=result.verification.error_mm if result.verification else None,
        weights_path=str(bot.config.weights_path), weights_sha256=file_sha256(bot.config.weights_path),
        calibration_name=cal.name,
        calibration_sha256=file_sha256(cal.path) if cal.path is not None else None,
        duration_ms=result.timings_ms.get("total"),
        frame_bgr=result.frame.image_bgr if result.frame is not None else None, model_arrays=arrays)
    _, warning = log_safely(log, sid, record)
    return warning


def show_result(result, as_json: bool) -> None:
    from ..ui import attention_text, cards_table, pick_place_lines, plan_lines

    if as_json:
        print(json.dumps(result.to_json()), flush=True)
        if result.refusal:
            err.print(f"[bold red]refused:[/] {result.refusal}")
        return
    for w in result.warnings:
        err.print(f"[yellow]warning:[/] {w}")
    if result.detections:
        out.print(cards_table(result.detections, result.pick.index if result.pick else None))
    if result.model is not None and result.reading is not None:
        out.print(attention_text(result.reading.tokens, result.model.attention, result.model.head_names,
                                 result.reading.unknown))
    for line in pick_place_lines(result):
        out.print(line, markup=False)
    if result.refusal:
        err.print(f"[bold red]refused:[/] {result.refusal}")
        return
    out.print("plan:", markup=False)
    for line in plan_lines(result):
        out.print("  " + line, markup=False)
    r = result.result
    if r.get("mode") == "dry-run":
        out.print("dry run: nothing moved", markup=False)
    elif r.get("ok"):
        out.print(f"done: {r['steps_done']} of {r['steps_total']} steps on the {r['mode']} arm", markup=False)
    else:
        err.print(f"[bold red]not done:[/] {r.get('error')}")
    if result.verification is not None:
        out.print(result.verification.note, markup=False)
