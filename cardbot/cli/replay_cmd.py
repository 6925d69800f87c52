"""`cardbot replay`: list the logged sessions, or re-run them and show what changed."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import err, out, settings_of

EXIT_REGRESSION = 1
EXIT_ARM_FAILED = 4
EXIT_NOT_LOGGED = 6


def register(app: typer.Typer) -> None:
    @app.command("replay")
    def replay(
        ctx: typer.Context,
        sessions: Annotated[Optional[list[str]], typer.Argument(
            help="Session ids to replay (12, a range 3-5, or last); none: list the sessions.", show_default=False)]
        = None,
        interaction: Annotated[Optional[list[int]], typer.Option(
            "--interaction", "-i", help="Replay this one interaction (repeatable).", show_default=False)] = None,
        log_path: Annotated[Optional[Path], typer.Option(
            "--log", help="The session database (or a folder holding sessions.db, e.g. an exported session); "
            "default: the one in the data directory.", show_default=False)] = None,
        weights: Annotated[Optional[str], typer.Option("--weights", help="Lang-UNet weights to replay with "
                                                       "(default: the current default).", show_default=False)] = None,
        calibration: Annotated[Optional[Path], typer.Option(
            "--calibration", help="Use this calibration for every row instead of the logged one.",
            show_default=False)] = None,
        tolerance_mm: Annotated[float, typer.Option(
            "--tolerance-mm", help="A place that moved further than this (table mm) is a regression.")] = 5.0,
        execute: Annotated[bool, typer.Option("--execute", help="Perform the plans again (a dry run unless "
                                              "--arm is given).")] = False,
        arm: Annotated[str, typer.Option("--arm", help="With --execute: dry-run | sim | dobot.")] = "dry-run",
        port: Annotated[str, typer.Option("--port", help="Serial port of the Dobot.")] = "",
        yes: Annotated[bool, typer.Option("--yes", "-y", help="With --execute and an arm: move without "
                                          "asking.")] = False,
        as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
        no_log: Annotated[bool, typer.Option("--no-log", help="Do not record this replay in the session log.")]
        = False,
    ) -> None:
        """List logged sessions, or re-run their instructions on the logged frames; exit 1 on a regression."""
        from ..replay import resolve_log_path
        from ..session import SessionLog

        path = resolve_log_path(log_path)
        if not path.is_file():
            from ..session import SessionLogError

            raise SessionLogError(f"there is no session log at {path}; run `cardbot say` or `cardbot repl` first, "
                                  "or point --log at one")
        with SessionLog.open(path, read_only=True) as log:
            if not sessions and not interaction:
                _list(log, as_json)
                return
            if arm not in ("dry-run", "sim", "dobot"):
                from ..errors import BadInput

                raise BadInput(f"--arm {arm!r}: use dry-run, sim or dobot")
            code = _replay(ctx, log, sessions or [], interaction or [], weights=weights, calibration=calibration,
                           tolerance_mm=tolerance_mm, execute=execute, arm=arm, port=port, yes=yes,
                           as_json=as_json, no_log=no_log)
        if code:
            raise typer.Exit(code)


def _list(log, as_json: bool) -> None:
    from rich.table import Table

    infos = log.sessions()
    if as_json:
        print(json.dumps([{"id": s.id, "kind": s.kind, "started": s.started, "interactions": s.interactions,
                           "cardbot_version": s.cardbot_version, "host": s.host} for s in infos]))
        return
    if not infos:
        out.print(f"no sessions in {log.path} yet", markup=False)
        return
    table = Table(title=f"sessions in {log.path}")
    for name in ("id", "kind", "started", "interactions", "cardbot"):
        table.add_column(name, justify="right" if name in ("id", "interactions") else "left")
    for s in infos:
        table.add_row(str(s.id), s.kind, s.started, str(s.interactions), s.cardbot_version)
    out.print(table)
    out.print("replay one with `cardbot replay ID` (or `last`)", markup=False)


def _replay(ctx, log, words, interaction_ids, *, weights, calibration, tolerance_mm, execute, arm, port, yes,
            as_json, no_log) -> int:
    from ..inference import prefer_torch

    prefer_torch()  # many rows
    from ..assistant import AssistantConfig
    from ..calibration import load_calibration
    from ..replay import Replayer, parse_selection, select
    from ..session import SessionLog, file_sha256

    infos = log.sessions()
    ids = parse_selection(words, infos[-1].id if infos else None)
    items = select(log, ids, interaction_ids)
    settings = settings_of(ctx).with_flags(weights=weights)
    config = AssistantConfig(camera="session log", arm="dry-run", weights=settings.weights)
    cal = load_calibration(calibration) if calibration is not None else None
    sha = file_sha256(config.weights_path) if config.weights_path.is_file() else None
    logged = {i.record.weights_sha256 for i in items if i.record.weights_sha256}
    err.print(f"replaying {len(items)} interaction(s) from {log.path} with {config.weights_path}", markup=False)
    if sha is not None and logged and logged != {sha}:
        err.print(f"note: these weights differ from the ones logged ({', '.join(sorted(s[:12] for s in logged))}; "
                  f"now {sha[:12]})", markup=False)
    replay_log = sid = None
    if not no_log:
        replay_log = SessionLog.open()
        sid = replay_log.start_session("replay")
    try:
        with Replayer(log, config, tolerance_mm=tolerance_mm, calibration=cal) as rp:
            rows = [rp.replay(item) for item in items]
            for note in rp.notes:
                err.print(f"note: {note}", markup=False)
            executed = _execute(rows, rp, arm, port, yes) if execute else {}
            warnings = _log_rows(replay_log, sid, rows, executed, rp)
    finally:
        if replay_log is not None:
            replay_log.close()
    comparisons = [c for c, _ in rows]
    _show(comparisons, executed, tolerance_mm, as_json)
    for w in warnings:
        err.print(f"[yellow]warning:[/] {w}")
    regressions = [c for c in comparisons if c.regression]
    if regressions:
        err.print(f"[bold red]regression:[/] {len(regressions)} of {len(comparisons)} interaction(s) changed "
                  f"({', '.join(str(c.interaction_id) for c in regressions)})")
        return EXIT_REGRESSION
    if any(r.get("ok") is False for r in executed.values()):
        return EXIT_ARM_FAILED
    return EXIT_NOT_LOGGED if warnings else 0


def _execute(rows, rp, backend: str, port: str, yes: bool) -> dict:
    """Run the new plans on an arm (the dry-run arm prints each checked command); {id: result}."""
    from ..arm import make_arm
    from ..errors import BadInput
    from ..execute import execute_plan
    from ..planner import limits_for

    plans = [(c, r) for c, r in rows if r is not None and r.plan is not None]
    if not plans:
        err.print("nothing to execute: no replayed instruction has a plan", markup=False)
        return {}
    if backend != "dry-run" and not yes:
        question = (f"Perform {len(plans)} plan(s) on the {backend} arm? They are for the logged frames: the cards "
                    "must lie where those frames show them")
        if not sys.stdin.isatty():
            raise BadInput("not moving: no terminal to ask for confirmation; pass --yes to perform the plans")
        if not typer.confirm(question, default=False, err=True):
            raise typer.Exit(1)
    limits = limits_for(rp.bot.calibration)  # the calibration of the rows replayed
    echo = (lambda line: out.print("  " + line, markup=False)) if backend == "dry-run" else None
    done = {}
    with make_arm(backend, port=port, limits=limits, echo=echo) as arm:
        for c, r in plans:
            out.print(f"executing interaction {c.interaction_id}: {c.instruction}", markup=False)
            done[c.interaction_id] = {"mode": backend, **execute_plan(r.plan, arm).to_json()}
            if not done[c.interaction_id]["ok"]:
                err.print(f"[bold red]not done:[/] {done[c.interaction_id]['error']}; the rest is not executed")
                break
    return done


def _log_rows(log, sid, rows, executed, rp) -> list[str]:
    import dataclasses

    from .say_cmd import log_result

    warnings = []
    for c, r in rows:
        if r is None:
            continue
        done = executed.get(c.interaction_id)
        if done is not None:
            moved = done.get("steps_done", 0) > 0 and done["mode"] != "dry-run"
            r = dataclasses.replace(r, result={**done, "moved": moved})
        rp.bot.calibration = rp.used[c.interaction_id]  # the row's own calibration identity goes in the log
        warning = log_result(log, sid, r, rp.bot)
        if warning:
            warnings.append(warning)
            break  # one warning says it: the log is unusable
    return warnings


def _show(comparisons, executed, tolerance_mm: float, as_json: bool) -> None:
    from rich.table import Table

    if as_json:
        rows = []
        for c in comparisons:
            row = c.to_json()
            row["regression"] = c.regression
            if c.interaction_id in executed:
                row["executed"] = executed[c.interaction_id]
            rows.append(row)
        print(json.dumps({"tolerance_mm": tolerance_mm, "interactions": rows}))
        return
    table = Table(title=f"replay (place tolerance {tolerance_mm:g} mm)")
    for name in ("id", "instruction", "logged", "now", "status", "what changed"):
        table.add_column(name, justify="right" if name == "id" else "left",
                         no_wrap=name not in ("instruction", "what changed"),
                         min_width=16 if name in ("instruction", "what changed") else None)
    styles = {"same": "green", "changed": "bold red", "error": "bold red", "skipped": "dim"}
    for c in comparisons:
        what = list(c.changes)
        if c.place_shift_mm is not None and c.status == "same":
            what.insert(0, f"place within {c.place_shift_mm:.1f} mm")
        if c.interaction_id in executed:
            e = executed[c.interaction_id]
            what.append(f"executed {e['steps_done']}/{e['steps_total']} steps" if e["ok"]
                        else f"execution failed: {e['error']}")
        table.add_row(str(c.interaction_id), c.instruction, c.before.text() if c.before else "-",
                      c.after.text() if c.after else "-", c.status, "; ".join(what), style=styles.get(c.status, ""))
    out.print(table)
    counts = {s: sum(c.status == s for c in comparisons) for s in ("same", "changed", "error", "skipped")}
    out.print(", ".join(f"{n} {s}" for s, n in counts.items() if n), markup=False)
