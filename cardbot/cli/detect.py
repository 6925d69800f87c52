"""`cardbot detect`: what the camera sees, card by card."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from .common import err, out, settings_of
from .options import CameraOpt


def detections_table(detections, calibrated: bool, title: str) -> Table:
    table = Table(title=title)
    for name in ("#", "card", "centre px", *(["centre mm"] if calibrated else []), "angle°", "conf", "flags"):
        table.add_column(name, justify="right" if name not in ("card", "flags") else "left")
    for i, det in enumerate(detections, 1):
        style = "red" if det.card == "unknown" or "cut" in det.flags else ("yellow" if det.flags else "")
        row = [str(i), det.card, f"{det.center_px[0]:.1f}, {det.center_px[1]:.1f}"]
        if calibrated:
            row.append("-" if det.center_mm is None else f"{det.center_mm[0]:.1f}, {det.center_mm[1]:.1f}")
        row += [f"{det.angle_deg:.1f}", f"{det.confidence:.2f}", ", ".join(det.flags)]
        table.add_row(*row, style=style)
    return table


def register(app: typer.Typer) -> None:
    @app.command("detect")
    def detect(
        ctx: typer.Context,
        camera: CameraOpt = None,
        as_json: Annotated[bool, typer.Option("--json", help="Print a JSON list for scripts.")] = False,
        overlay: Annotated[Optional[Path], typer.Option("--overlay", help="Write the frame with outlines and labels to this PNG/JPEG.")] = None,
        watch: Annotated[bool, typer.Option("--watch", help="Keep detecting from a live source until Ctrl-C.")] = False,
        thorough: Annotated[Optional[bool], typer.Option(
            "--thorough/--no-thorough", help="Also search the whole table for cards on straight edges (slower). "
            "Default (setting thorough_search): on for one frame when the finder network is not installed.")] = None,
        whole_view: Annotated[bool, typer.Option(
            "--whole-view", help="Virtual tabletop: deal cards over the whole camera view (a harder table for the "
            "detector) instead of the arm-reachable deal that `say` and the REPL use.")] = False,
    ) -> None:
        """Find and identify every card the camera sees."""
        from ..camera import EndOfStream, open_source
        from ..overlay import draw_detections, write_image
        from ..perception import Perception

        settings = settings_of(ctx).with_flags(camera=camera,
                                                thorough_search=None if thorough is None else ("on" if thorough else "off"))
        if watch:
            from ..inference import prefer_torch

            prefer_torch()  # many frames
        with open_source(settings.camera, settings.frame_width_px, settings.frame_height_px) as source:
            perception = Perception.for_source(source, settings, single_frame=not watch)
            if perception.calibration_note:
                err.print(perception.calibration_note)
            _deal_as_say_does(source, perception.calibration, whole_view)
            if not watch:
                frame = source.read()
                detections = perception.detect(frame)
                _show(detections, perception.calibrated, frame, as_json)
                if overlay is not None:
                    write_image(overlay, draw_detections(frame.image_bgr, detections))
                    err.print(f"overlay written to {overlay}")
                return
            from rich.live import Live

            with Live(console=out, auto_refresh=False) as live:
                try:
                    while True:
                        try:
                            frame = source.read()
                        except EndOfStream as e:
                            err.print(str(e))
                            return
                        start = time.perf_counter()
                        detections = perception.detect(frame)
                        ms = (time.perf_counter() - start) * 1000
                        if as_json:
                            print(json.dumps([d.to_json() for d in detections]), flush=True)
                        else:
                            title = f"frame {frame.index} from {source.spec}: {len(detections)} cards ({ms:.0f} ms)"
                            live.update(detections_table(detections, perception.calibrated, title), refresh=True)
                        if overlay is not None:
                            write_image(overlay, draw_detections(frame.image_bgr, detections))
                except KeyboardInterrupt:
                    err.print("stopped")


def _deal_as_say_does(source, cal, whole_view: bool) -> None:
    """On the virtual tabletop, show the table `say --camera sim:N` acts on, so what detect lists
    is what an instruction can name; --whole-view keeps the seed's crowded deal over the view.
    cal: the calibration perception uses (None: no task area to deal into, the whole view it is)."""
    from ..camera import VirtualTableSource, parse_sim_seed

    if not isinstance(source, VirtualTableSource) or parse_sim_seed(source.spec) is None:
        if whole_view:
            err.print(f"note: --whole-view is for the virtual tabletop (--camera sim); ignored for {source.spec}")
        return
    if whole_view:
        err.print(f"table: the virtual tabletop's deal {source.seed} over the whole view (--whole-view)")
        return
    if cal is None:
        return
    from ..sim.tabletop import reachable_deal

    source.scene = reachable_deal(source.seed, cal, source.camera)
    err.print(f"table: the virtual tabletop's deal {source.seed}, the cards `say` sees "
              f"(--whole-view: a crowded deal over the whole view)")


def _show(detections, calibrated: bool, frame, as_json: bool) -> None:
    if as_json:
        print(json.dumps([d.to_json() for d in detections]), flush=True)
        return
    w, h = frame.size_px
    out.print(detections_table(detections, calibrated, f"{len(detections)} cards seen in {frame.source} ({w}x{h})"))
