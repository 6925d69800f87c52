"""`cardbot calibrate`: the camera-to-arm walkthrough, `--check`, `--from-samples`, and `calibrate camera`."""

from __future__ import annotations

import datetime as dt
import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from ..errors import ConfigError
from .common import err, new_app, out, settings_of
from .options import CameraOpt, PortOpt


class TerminalPrompter:
    """Questions on stderr, answers from stdin, one line each (arrow keys arrive as escape
    sequences); with assume_yes every question takes its default and says so."""

    def __init__(self, assume_yes: bool, live_path: Optional[Path]):
        self.assume_yes, self.live_path, self._told = assume_yes, live_path, False

    def say(self, text: str) -> None:
        err.print(text, markup=False, highlight=False)

    def ask(self, question: str, default: str = "") -> str:
        shown = f" [{default}]" if default else ""
        if self.assume_yes:
            err.print(f"? {question}{shown} -> {default or 'Enter'}", markup=False, highlight=False)
            return default
        err.print(f"? {question}{shown} ", markup=False, highlight=False, end="")
        sys.stderr.flush()
        line = sys.stdin.readline()
        if not line:
            from ..calibration import CalibrationError

            raise CalibrationError("the input ended before the walkthrough did; run it in a terminal or pass --yes")
        answer = line.rstrip("\r\n")
        return answer if answer.strip() else default

    def show(self, frame, marks_px) -> None:
        if self.live_path is None:
            return
        import cv2

        img = frame.image_bgr.copy()
        for u, v in marks_px:
            cv2.drawMarker(img, (int(round(u)), int(round(v))), (0, 0, 255), cv2.MARKER_CROSS, 40, 2)
        self.live_path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(self.live_path), img)
        if not self._told:
            err.print(f"live view: {self.live_path} (refreshed at every step)", markup=False)
            self._told = True


def _floats(text: Optional[str], n: int, what: str) -> Optional[tuple[float, ...]]:
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        values = ()
    if len(values) != n:
        raise ConfigError(f"{what} {text!r}: give {n} comma-separated numbers")
    return values


def _setup(ctx, camera, port, arm_backend, out_dir):
    """(settings, camera spec, arm, SimWorld or None, output folder)."""
    from ..arm import make_arm
    from ..calibration import calibration_dir
    from ..camera import parse_sim_seed

    settings = settings_of(ctx)
    spec = camera or settings.camera
    backend = arm_backend or ("dobot" if port else settings.arm)
    if backend == "dry-run":
        raise ConfigError("a dry-run arm cannot calibrate (it does not move); use --arm sim or --port P")
    if backend not in ("sim", "dobot"):
        raise ConfigError(f"--arm {backend!r}: use sim, or --port P for a Dobot")
    port = port or settings.port
    if backend == "dobot" and not port:
        raise ConfigError("no serial port: pass --port (see `cardbot arm ports`) or --arm sim")
    world = None
    seed = parse_sim_seed(spec)
    if seed is not None:
        from ..sim.world import SimWorld, reachable_or_raise

        external = make_arm("dobot", port=port) if backend == "dobot" else None
        world = reachable_or_raise(SimWorld(seed, arm=external))
        world.source.spec = spec
        arm = world.arm
    elif backend == "sim":
        raise ConfigError("--arm sim needs --camera sim (the simulated arm stands beside the virtual table)")
    else:
        arm = make_arm("dobot", port=port)
    folder = Path(out_dir).expanduser() if out_dir else calibration_dir()
    return settings, spec, arm, world, folder


def _intrinsics_for(path: Optional[Path], no_lens: bool, folder: Path, spec: str, size: tuple[int, int]):
    from ..intrinsics import load_intrinsics, newest_intrinsics

    if no_lens:
        return None, "lens correction: off (--no-lens)"
    if path is not None:
        return load_intrinsics(path), f"lens correction: {path}"
    found = newest_intrinsics(folder, spec, size)
    if found is None:
        return None, (f"lens correction: none for camera {spec} at {size[0]}x{size[1]} in {folder} "
                      "(run `cardbot calibrate camera` for a wide-angle webcam)")
    return load_intrinsics(found), f"lens correction: {found}"


def _stop_arm(arm) -> None:
    """After Ctrl-C: stop the arm and turn the pump off, as far as the link allows."""
    from ..arm.base import ArmError

    try:
        if arm.connected:
            arm.stop()
    except ArmError as e:
        err.print(f"[yellow]warning:[/] stopping the arm: {e}")
    finally:
        arm.disconnect()


def register(app: typer.Typer) -> None:
    cal_app = new_app("Calibrate the camera to the arm (a guided walkthrough), check or recompute a calibration.")
    cal_app.info.invoke_without_command = True
    cal_app.info.no_args_is_help = False
    app.add_typer(cal_app, name="calibrate")

    @cal_app.callback(invoke_without_command=True)
    def calibrate(
        ctx: typer.Context,
        camera: CameraOpt = None,
        port: PortOpt = None,
        arm_backend: Annotated[Optional[str], typer.Option("--arm", help="sim (with --camera sim) or dobot.")] = None,
        points: Annotated[int, typer.Option("--points", help="Card positions to measure (at least 4).")] = 6,
        name: Annotated[Optional[str], typer.Option("--name", help="Calibration name (file NAME.json).")] = None,
        out_dir: Annotated[Optional[Path], typer.Option("--out", help="Folder (default: the data directory's calibration/).")] = None,
        table_z: Annotated[Optional[float], typer.Option("--table-z", help="Table height in arm z (mm); default: measure it.")] = None,
        max_rms: Annotated[float, typer.Option("--max-rms", help="Refuse to save above this RMS residual (mm).")] = 2.0,
        area: Annotated[Optional[str], typer.Option("--area", help="Where the points go, arm mm: x0,y0,x1,y1.")] = None,
        park: Annotated[Optional[str], typer.Option("--park", help="Where the arm waits out of view: x,y,z mm.")] = None,
        intrinsics: Annotated[Optional[Path], typer.Option("--intrinsics", help="Lens intrinsics file (default: the newest for this camera).")] = None,
        no_lens: Annotated[bool, typer.Option("--no-lens", help="Do not correct lens distortion.")] = False,
        from_samples: Annotated[Optional[Path], typer.Option("--from-samples", help="Recompute from a NAME.samples folder (no camera or arm).")] = None,
        check: Annotated[bool, typer.Option("--check", help="Re-measure a few points against the newest (or --name) calibration.")] = False,
        yes: Annotated[bool, typer.Option("--yes", "-y", help="Take every default answer (the simulated user places the cards).")] = False,
        as_json: Annotated[bool, typer.Option("--json", help="Print the result as one JSON object on stdout.")] = False,
    ) -> None:
        """Run the walkthrough: home, measure N card positions, the table height, fit, save."""
        if ctx.invoked_subcommand is not None:
            return
        if from_samples is not None:
            return _from_samples(from_samples, name, out_dir, max_rms, as_json)
        from ..arm.dobot import exit_on_sigterm
        from ..calibration_walkthrough import Walkthrough, WalkthroughOptions

        exit_on_sigterm()
        settings, spec, arm, world, folder = _setup(ctx, camera, port, arm_backend, out_dir)
        options = dict(points=points, max_rms_mm=max_rms, table_z_mm=table_z,
                       card_size_mm=(settings.card_width_mm, settings.card_height_mm))
        if area:
            options["area_arm_mm"] = _floats(area, 4, "--area")
        if park:
            options["park_mm"] = _floats(park, 3, "--park")
        if yes and world is None and table_z is None:
            raise ConfigError("--yes with a real arm needs --table-z (nobody is there to say when the cup touches)")
        from ..camera import open_source

        source = world.source if world is not None else open_source(spec, settings.frame_width_px, settings.frame_height_px)
        size = source.read().size_px
        lens, lens_note = _intrinsics_for(intrinsics, no_lens, folder, spec, size)
        err.print(lens_note, markup=False)
        name = name or (f"check-{_stamp()}" if check else f"calibration-{_stamp()}")
        prompter = TerminalPrompter(yes, folder / "live.png")
        try:
            with source:
                if check:
                    _check(ctx, source, arm, prompter, options, lens, world, name, max_rms, as_json, folder)
                else:
                    opt = WalkthroughOptions(name=name, **options)
                    wt = Walkthrough(source, arm, prompter, opt, intrinsics=lens, helper=world)
                    try:
                        result = wt.calibrate()
                    finally:
                        arm.disconnect()
                    _save(result, folder, max_rms, world, as_json, wt)
        except KeyboardInterrupt:
            _stop_arm(arm)
            err.print("[yellow]interrupted:[/] the arm was stopped and its pump turned off; nothing was saved")
            raise typer.Exit(130)

    @cal_app.command("camera")
    def camera_cmd(
        ctx: typer.Context,
        camera: CameraOpt = None,
        views: Annotated[int, typer.Option("--views", help="Chessboard views to take.")] = 12,
        pattern: Annotated[str, typer.Option("--pattern", help="Inner corners of the board, COLSxROWS.")] = "9x6",
        square_mm: Annotated[float, typer.Option("--square", help="Side of one square, mm.")] = 25.0,
        name: Annotated[Optional[str], typer.Option("--name", help="File name (NAME.intrinsics.json).")] = None,
        out_dir: Annotated[Optional[Path], typer.Option("--out", help="Folder (default: the data directory's calibration/).")] = None,
        yes: Annotated[bool, typer.Option("--yes", "-y", help="Take each view without asking.")] = False,
    ) -> None:
        """Lens intrinsics from a printed chessboard held in front of the camera (removes distortion)."""
        from ..calibration import calibration_dir
        from ..camera import VirtualTableSource, open_source
        from ..intrinsics import INTRINSICS_SUFFIX, calibrate_intrinsics, find_chessboard, save_intrinsics

        settings = settings_of(ctx)
        spec = camera or settings.camera
        try:
            cols, rows = (int(v) for v in pattern.lower().split("x"))
        except ValueError:
            raise ConfigError(f"--pattern {pattern!r}: give the inner corners as COLSxROWS, e.g. 9x6") from None
        folder = Path(out_dir).expanduser() if out_dir else calibration_dir()
        source = open_source(spec, settings.frame_width_px, settings.frame_height_px)
        with source:
            if isinstance(source, VirtualTableSource):
                from ..sim.chessboard import chessboard_views

                err.print(f"simulation: a simulated user holds the {cols}x{rows} board in {views} poses")
                images = chessboard_views(source.camera, views, seed=source.seed, pattern=(cols, rows),
                                          square_mm=square_mm)
            else:
                prompter = TerminalPrompter(yes, None)
                images = []
                while len(images) < views:
                    prompter.ask(f"view {len(images) + 1}/{views}: hold the whole board still (a new angle "
                                 "or place each time), then press Enter", "")
                    image = source.read().image_bgr
                    if find_chessboard(image, (cols, rows)) is None:
                        err.print("the whole board was not found in that view; try again")
                        continue
                    images.append(image)
        intr = calibrate_intrinsics(images, (cols, rows), square_mm, camera=spec)
        safe = "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in spec)
        path = save_intrinsics(intr, folder / f"{name or 'camera-' + safe}{INTRINSICS_SUFFIX}")
        k = intr.camera_matrix
        err.print(f"focal {k[0, 0]:.1f} px, centre ({k[0, 2]:.1f}, {k[1, 2]:.1f}) px, k1 {intr.dist_coeffs[0]:+.4f}, "
                  f"k2 {intr.dist_coeffs[1]:+.4f}; reprojection error {intr.rms_px:.3f} px over {intr.views} views",
                  markup=False)
        out.print(str(path), markup=False)


def _stamp() -> str:
    return dt.datetime.now().strftime("%Y%m%d-%H%M%S")


def _save(result, folder: Path, max_rms: float, world, as_json: bool, wt) -> None:
    from ..calibration import check_rms, save_calibration
    from ..calibration_samples import SampleSet, save_samples

    cal = result.calibration
    sset = SampleSet(cal.name, cal.camera, cal.frame_size_px, cal.table_z_mm, cal.card_size_mm, cal.card_gap_mm,
                     tuple(r.sample for r in result.records), tuple(r.frame.image_bgr for r in result.records),
                     result.background.image_bgr, cal.intrinsics, cal.created)
    samples = save_samples(sset, folder / f"{cal.name}.samples")
    true = world.true_error_mm(cal.px_to_arm_mm) if world is not None else None
    if true is not None:
        err.print(f"simulation: true error over the task area: RMS {true[0]:.3f} mm, max {true[1]:.3f} mm", markup=False)
    try:
        check_rms(cal, max_rms)
    except Exception:
        err.print(f"the raw samples are kept in {samples} (recompute with --from-samples after fixing)", markup=False)
        raise
    path = save_calibration(cal, folder)
    err.print(f"saved {path} (samples in {samples})", markup=False)
    if as_json:
        _print_json(cal, true)


def _print_json(cal, true) -> None:
    obj = {"name": cal.name, "points": len(cal.residuals_mm) - len(cal.excluded), "rms_mm": round(cal.rms_mm, 4)}
    if true is not None:
        obj["true_rms_mm"] = round(true[0], 4)
    out.print(json.dumps(obj), markup=False, highlight=False)


def _from_samples(folder: Path, name: Optional[str], out_dir: Optional[Path], max_rms: float, as_json: bool) -> None:
    from ..calibration import check_rms, save_calibration
    from ..calibration_samples import recompute, save_samples

    cal, sset = recompute(folder, name=name)
    for i, r in enumerate(cal.residuals_mm):
        err.print(f"  point {i + 1}: residual {r:.2f} mm" + ("  <- left out" if i in cal.excluded else ""), markup=False)
    err.print(f"RMS {cal.rms_mm:.2f} mm (recomputed from {folder})", markup=False)
    check_rms(cal, max_rms)
    target = Path(out_dir).expanduser() if out_dir else Path(folder).parent
    if (target / f"{cal.name}.samples").resolve() != Path(folder).resolve():
        from dataclasses import replace

        save_samples(replace(sset, name=cal.name), target / f"{cal.name}.samples")
    path = save_calibration(cal, target)
    err.print(f"saved {path}", markup=False)
    if as_json:
        _print_json(cal, None)


def _check(ctx, source, arm, prompter, options, lens, world, name, max_rms, as_json, folder) -> None:
    from ..calibration import CalibrationError, load_calibration, newest_calibration
    from ..calibration_walkthrough import Walkthrough, WalkthroughOptions

    settings = settings_of(ctx)
    path = Path(settings.calibration) if settings.calibration else newest_calibration(folder)
    if name and not name.startswith("check-") and (folder / f"{name}.json").is_file():
        path = folder / f"{name}.json"
    if path is None:
        raise CalibrationError(f"no calibration in {folder} to check; run `cardbot calibrate` first")
    cal = load_calibration(path)
    err.print(f"checking {cal.summary()}", markup=False)
    options = dict(options, table_z_mm=cal.table_z_mm)
    wt = Walkthrough(source, arm, prompter, WalkthroughOptions(name=cal.name, **options),
                     intrinsics=cal.intrinsics, helper=world)
    try:
        report = wt.check(cal)
    finally:
        arm.disconnect()
    verdict = "holds" if report.holds else "does NOT hold: recalibrate (was the camera or the arm moved?)"
    err.print(f"check: RMS {report.rms_mm:.2f} mm, max {report.max_mm:.2f} mm over {len(report.points)} point(s) "
              f"(limit {report.limit_mm:.2f} mm): the calibration {verdict}", markup=False)
    if as_json:
        out.print(json.dumps({"name": cal.name, "points": len(report.points), "rms_mm": round(report.rms_mm, 4),
                              "max_mm": round(report.max_mm, 4), "holds": report.holds}), markup=False)
    if not report.holds:
        raise typer.Exit(1)
