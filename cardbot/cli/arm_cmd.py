"""`cardbot arm`: ports, home, pose, move, suction, stop, simulate."""

from __future__ import annotations

import contextlib
from enum import Enum
from typing import Annotated, Optional

import typer

from ..errors import ConfigError
from .common import err, new_app, out, settings_of
from .options import PortOpt

DryRunOpt = Annotated[bool, typer.Option("--dry-run", help="Print the commands instead of moving the arm.")]
BackendOpt = Annotated[Optional[str], typer.Option("--backend", help="dobot | sim | dry-run (default: the `arm` setting, "
                                                   "or dobot when --port is given).")]


class MoveModeChoice(str, Enum):
    movj = "movj"
    movl = "movl"
    jump = "jump"


class SuctionState(str, Enum):
    on = "on"
    off = "off"
    release = "release"


def _arm(ctx: typer.Context, port: str | None, dry_run: bool, backend: str | None):
    from ..arm import BACKENDS, make_arm

    settings = settings_of(ctx)
    if dry_run:
        chosen = "dry-run"
    elif backend:
        chosen = backend
    elif port:
        chosen = "dobot"
    else:
        chosen = settings.arm
    if chosen not in BACKENDS:
        raise ConfigError(f"arm backend {chosen!r} is not one of {', '.join(BACKENDS)}")
    port = port or settings.port
    if chosen == "dobot" and not port:
        raise ConfigError("no serial port: pass --port (see `cardbot arm ports`) or set `port` in cardbot.toml")
    return make_arm(chosen, port=port, echo=lambda line: err.print(line, markup=False))


@contextlib.contextmanager
def _connected(ctx, port, dry_run, backend):
    from ..arm.dobot import exit_on_sigterm

    exit_on_sigterm()  # a polite kill still turns the pump off
    arm = _arm(ctx, port, dry_run, backend)
    with arm:
        yield arm
    for problem in getattr(arm, "exit_problems", []):
        err.print(f"[yellow]warning:[/] {problem}")


def register(app: typer.Typer) -> None:
    arm_app = new_app("Drive the Dobot Magician (or its simulator, or a dry run).")
    app.add_typer(arm_app, name="arm")

    @arm_app.command("ports")
    def ports(probe: Annotated[bool, typer.Option("--probe/--no-probe", help="Ask each port whether a Dobot answers.")] = True,
              timeout_s: Annotated[float, typer.Option("--timeout", help="Seconds to wait for an answer per port.")] = 0.3) -> None:
        """List serial ports and which answer like a Dobot."""
        from ..arm.ports import list_ports

        found = list_ports()
        if not found:
            err.print("no serial ports found; plug the arm in (or run `cardbot arm simulate`)")
            return
        for info in found:
            verdict = _probe(info.device, timeout_s) if probe else ""
            tag = " (Dobot USB bridge)" if info.likely_dobot else ""
            out.print(f"{info.device}\t{info.description}{tag}\t{info.usb_id}\t{verdict}", markup=False)

    @arm_app.command("home")
    def home(ctx: typer.Context, port: PortOpt = None, dry_run: DryRunOpt = False, backend: BackendOpt = None) -> None:
        """Run the homing routine and print the pose."""
        with _connected(ctx, port, dry_run, backend) as arm:
            out.print(str(arm.home()))

    @arm_app.command("pose")
    def pose(ctx: typer.Context, port: PortOpt = None, dry_run: DryRunOpt = False, backend: BackendOpt = None) -> None:
        """Print the current pose (arm frame, mm and degrees)."""
        with _connected(ctx, port, dry_run, backend) as arm:
            out.print(str(arm.pose()))

    @arm_app.command("move")
    def move(ctx: typer.Context,
             x: Annotated[float, typer.Argument(help="x in mm (arm frame)")],
             y: Annotated[float, typer.Argument(help="y in mm")],
             z: Annotated[float, typer.Argument(help="z in mm")],
             r: Annotated[Optional[float], typer.Argument(help="cup rotation in degrees (default: keep)")] = None,
             mode: Annotated[MoveModeChoice, typer.Option("--mode", help="movj (joint), movl (straight) or jump")] = MoveModeChoice.movj,
             port: PortOpt = None, dry_run: DryRunOpt = False, backend: BackendOpt = None) -> None:
        """Move the cup to X Y Z [R], after the safety checks."""
        with _connected(ctx, port, dry_run, backend) as arm:
            out.print(str(arm.move_to(x, y, z, r, mode=mode.value)))

    @arm_app.command("suction")
    def suction(ctx: typer.Context, state: Annotated[SuctionState, typer.Argument(help="on | off | release")],
                port: PortOpt = None, dry_run: DryRunOpt = False, backend: BackendOpt = None) -> None:
        """Turn the suction cup on, release (blow) or off. The pump is switched off at exit."""
        with _connected(ctx, port, dry_run, backend) as arm:
            {"on": arm.suction_on, "off": arm.suction_off, "release": arm.release}[state.value]()
            out.print(f"suction {state.value}")
            if state.value != "off":
                err.print("note: cardbot turns the pump off when it exits")

    @arm_app.command("stop")
    def stop(ctx: typer.Context, port: PortOpt = None, dry_run: DryRunOpt = False, backend: BackendOpt = None) -> None:
        """Force-stop, clear the queue and the alarms, pump off."""
        with _connected(ctx, port, dry_run, backend) as arm:
            arm.stop()
            active = arm.alarms()
            arm.clear_alarms()
            out.print("stopped" + (f"; cleared alarms {sorted(active)}" if active else ""))

    @arm_app.command("simulate")
    def simulate(time_scale: Annotated[float, typer.Option("--time-scale", help="Run motion this many times faster.")] = 1.0,
                 link: Annotated[Optional[str], typer.Option("--link", help="Also make this symlink to the pty.")] = None) -> None:
        """Run the Dobot simulator on a pseudo-terminal until Ctrl-C; prints the port path."""
        from ..arm.dobot import exit_on_sigterm
        from ..sim.dobot_sim import DobotSimulator, run_standalone

        if time_scale <= 0:
            raise ConfigError(f"--time-scale {time_scale} must be positive")
        exit_on_sigterm()

        def announce(path: str) -> None:
            out.print(path, markup=False)
            err.print(f"Dobot simulator listening on {path}" + (f" (link {link})" if link else "")
                      + "; Ctrl-C to stop")

        try:
            run_standalone(DobotSimulator(time_scale=time_scale), announce, link)
        except KeyboardInterrupt:
            err.print("simulator stopped")


def _probe(device: str, timeout_s: float) -> str:
    from ..arm.base import ArmError
    from ..arm.dobot import SerialLink
    from ..arm.ports import open_exclusive
    from ..arm import protocol as p

    try:
        ser, lock = open_exclusive(device)
    except ArmError as e:
        return f"unavailable: {e}"
    try:
        link = SerialLink(ser, reply_timeout_s=timeout_s, retries=0)
        reply = link.exchange(p.Frame(p.Cmd.GET_DEVICE_SN, 0))
        return f"Dobot, serial number {reply.params.decode('ascii', 'replace')}"
    except ArmError:
        return "no Dobot answer"
    finally:
        ser.close()
        lock.release()
