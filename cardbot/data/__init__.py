"""Training data for the language network: examples made of an instruction, a scene and labels.

`Example` is the one record every corpus loader produces (Blocks here, generated card worlds
later): positions are in the board frame ([-1, 1], x right, y up), sizes in board units.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..model.grid import SceneObject


@dataclass(frozen=True)
class Example:
    instruction: str  # the sentence as written
    objects: tuple[SceneObject, ...]  # the scene before the move
    start_board: tuple[float, float]  # where the moved object is (board units)
    end_board: tuple[float, float] | None  # where it goes; None for selection-only examples
    source: str = ""  # where it came from, e.g. "devset.json.gz:3/0/2" (world/group/sentence)
    # the two points the end is read from (a card twice for "left of the 5", two cards for "between", the
    # table's centre (0, 0) for a place on the table), where the corpus knows them (generated card scenes);
    # the anchor end trains on them instead of guessing them from the label (model/anchor_end.py)
    anchors_board: tuple[tuple[float, float], tuple[float, float]] | None = None
