"""Showing a `say` result to people: Rich tables and text, and the overlay with heat maps.

- `cards_table`: the cards seen (the pick marked).
- `attention_text`: the instruction's tokens, each coloured by the attention head that weighs it
  most (which words chose the card, which the anchor, which the direction), its weight as
  brightness, with a legend.
- `plan_lines`: the pick and place in image px, table mm and arm mm, and every waypoint.
- `draw_say_overlay`: the frame with the start (blue) and end (red) heat maps, the pick and the
  place drawn (cv2 imported inside).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from rich.table import Table
from rich.text import Text

from .planner import card_name

HEAD_STYLES = ("bold green", "bold magenta", "bold cyan", "bold yellow", "bold blue", "bold red")  # start, anchor, relations


def cards_table(detections: Sequence, pick_index: int | None = None) -> Table:
    table = Table(title=f"{len(detections)} cards seen")
    for name in ("#", "card", "centre px", "centre mm", "angle°", "conf", "flags"):
        table.add_column(name, justify="left" if name in ("card", "flags") else "right")
    for i, d in enumerate(detections):
        mm = "-" if d.center_mm is None else f"{d.center_mm[0]:.1f}, {d.center_mm[1]:.1f}"
        style = "bold green" if i == pick_index else ("red" if d.card == "unknown" or "cut" in d.flags else "")
        card = d.card + ("  <- pick" if i == pick_index else "")
        table.add_row(str(i + 1), card, f"{d.center_px[0]:.1f}, {d.center_px[1]:.1f}", mm, f"{d.angle_deg:.1f}",
                      f"{d.confidence:.2f}", ", ".join(d.flags), style=style)
    return table


def attention_text(tokens: Sequence[str], attention: np.ndarray, names: Sequence[str],
                   unknown: Sequence[str] = ()) -> Text:
    """Tokens coloured by their strongest head; attention (heads, T). Unknown words struck through.
    names: what each head is for (model.runtime.head_names, which needs the model's config)."""
    att = np.asarray(attention, dtype=np.float64)  # (heads, T)
    text = Text()
    for k, tok in enumerate(tokens):
        head = int(att[:, k].argmax())
        weight = float(att[head, k])
        style = HEAD_STYLES[head % len(HEAD_STYLES)] if weight >= 0.15 else "dim"
        if tok in unknown:
            style += " strike"
        text.append(tok, style=style)
        text.append(" ")
    text.append("\n")
    for h, name in enumerate(names):
        top = int(att[h].argmax())
        text.append(f"  {name}", style=HEAD_STYLES[h % len(HEAD_STYLES)])
        text.append(f": '{tokens[top]}' ({att[h, top]:.0%})")
    return text


def pick_place_lines(result) -> list[str]:
    lines = []
    if result.pick is not None:
        p = result.pick
        lines.append(f"pick:  the {card_name(p.card)} at px ({p.center_px[0]:.1f}, {p.center_px[1]:.1f}), "
                     f"table ({p.center_mm[0]:.1f}, {p.center_mm[1]:.1f}) mm  ({p.mass:.0%} of the start map)")
    if result.place is not None:
        q = result.place
        lines.append(f"place: px ({q.target_px[0]:.1f}, {q.target_px[1]:.1f}), table ({q.target_mm[0]:.1f}, "
                     f"{q.target_mm[1]:.1f}) mm, board ({q.target_board[0]:.3f}, {q.target_board[1]:.3f})  "
                     + (f"({q.mass:.0%} sure, a place on the table, in the arm's task area)"
                        if getattr(q, "on_table", False) else
                        f"({q.mass:.0%} sure, read off the cards by the model's anchor end)"
                        if getattr(q, "by_anchor", False) else f"({q.mass:.0%} of the end map)")
                     + (f"; squared up with the cards ({q.aligned_mm:.0f} mm from the model's point)"
                        if getattr(q, "aligned_mm", 0.0) >= 0.5 else ""))
    if result.plan is not None:
        a, b = result.plan.waypoint("pick"), result.plan.waypoint("place")
        lines.append(f"arm:   pick at ({a.x_mm:.1f}, {a.y_mm:.1f}, {a.z_mm:.1f}) mm, place at ({b.x_mm:.1f}, "
                     f"{b.y_mm:.1f}, {b.z_mm:.1f}) mm, wrist turn {result.plan.rotation_deg:.1f} deg")
    return lines


def plan_lines(result) -> list[str]:
    return [row.text() for row in result.rows]


def draw_say_overlay(image_bgr: np.ndarray, result, calibration) -> np.ndarray:
    """The frame with the cards, the start/end heat maps (blue/red), the pick and the place."""
    import cv2

    from .overlay import draw_detections

    canvas = draw_detections(image_bgr, result.detections).astype(np.float32)
    h, w = canvas.shape[:2]
    if result.model is not None:
        for heat, colour in ((result.model.heat_start, (255, 120, 0)), (result.model.heat_end, (0, 0, 255))):
            canvas = _blend_heat(canvas, heat, calibration, colour)
    out = np.clip(canvas, 0, 255).astype(np.uint8)
    if result.pick is not None:
        u, v = (int(round(c)) for c in result.pick.center_px)
        cv2.drawMarker(out, (u, v), (255, 120, 0), cv2.MARKER_CROSS, 30, 3, cv2.LINE_AA)
    if result.place is not None:
        u, v = (int(round(c)) for c in result.place.target_px)
        cv2.drawMarker(out, (u, v), (0, 0, 255), cv2.MARKER_TILTED_CROSS, 30, 3, cv2.LINE_AA)
        if result.pick is not None:
            a = tuple(int(round(c)) for c in result.pick.center_px)
            cv2.arrowedLine(out, a, (u, v), (0, 200, 255), 2, cv2.LINE_AA, tipLength=0.05)
    if result.refusal:
        cv2.putText(out, "refused", (20, 40), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (0, 0, 255), 3, cv2.LINE_AA)
    return out


def _blend_heat(canvas: np.ndarray, heat: np.ndarray, calibration, colour) -> np.ndarray:
    """Each heat-map cell as a filled quad on the image (board -> table mm -> px)."""
    import cv2

    from .geometry import board_to_table

    heat = np.asarray(heat, dtype=np.float64)  # (H, W), row 0 = top
    rows, cols = heat.shape
    cell = 1.0 / 6.0
    peak = max(float(heat.max()), 1e-9)
    layer = np.zeros(canvas.shape[:2], dtype=np.float32)  # (H_img, W_img)
    for r in range(rows):
        for c in range(cols):
            if heat[r, c] < 0.02 * peak:
                continue
            x, y = (c - (cols - 1) / 2) * cell, ((rows - 1) / 2 - r) * cell
            quad_board = np.array([[x - cell / 2, y + cell / 2], [x + cell / 2, y + cell / 2],
                                   [x + cell / 2, y - cell / 2], [x - cell / 2, y - cell / 2]])  # (4, 2)
            quad_px = calibration.table_to_px(board_to_table(quad_board, calibration.pitch_mm))  # (4, 2)
            cv2.fillConvexPoly(layer, np.round(quad_px).astype(np.int32), float(heat[r, c] / peak))
    alpha = (0.6 * layer)[..., None]  # (H_img, W_img, 1)
    return canvas * (1 - alpha) + np.asarray(colour, dtype=np.float32) * alpha
