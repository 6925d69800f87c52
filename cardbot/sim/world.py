"""The simulated world: the virtual tabletop, a simulated Dobot standing beside it, and the glue.

Geometry (ground truth, table mm -> arm mm): the Dobot's base stands at table (0, -base_offset_mm),
turned by base_yaw_deg from facing the table's +y. With no yaw, arm x = table y + base_offset_mm
and arm y = -table x (the arm's left is the table's -x). The table surface is at arm z
`table_z_mm`. The default task area (a table rectangle) lies inside the Magician's reach at
table height and at travel height; `check_task_area()` proves it with cardbot.arm.safety.

Glue: when the pump starts holding with the cup on a card (at table height, within
`grab_radius_mm` of its centre), the card leaves the table; when the cup lets go, the card is
put down under the cup, turned by the cup's rotation since the pick. A simulated user puts a
card centred under the cup with a little placement noise (seeded).

    world = SimWorld(seed=3, camera=random_camera(3, max_tilt_deg=25))
    with world.arm as arm:
        arm.move_to(*world.true_table_to_arm([(0, 0)])[0], world.table_z_mm + 15)
        world.place_card_under_cup("Qs")
        frame = world.source.read()
"""

from __future__ import annotations

import dataclasses
import math
import threading
from typing import Optional

import numpy as np

from ..arm.base import Arm, Unreachable
from ..camera import VirtualTableSource
from ..errors import CardbotError
from .camera_model import CameraModel, default_camera
from .scene import CardPlacement, Scene
from .scene_random import random_scene

DEFAULT_TASK_AREA_MM = ((-110.0, -60.0), (110.0, 60.0))  # table rectangle (lo, hi) the arm can work in
CARD_THICKNESS_MM = 0.3


class SimWorldError(CardbotError):
    """The simulated world was asked for something impossible (no cup pose, card not on the table)."""

    exit_code = 2


class SimWorld:
    """The virtual table, its camera (`source`) and a simulated Dobot (`arm`, not yet connected)."""

    def __init__(self, seed: int = 0, camera: Optional[CameraModel] = None, *, scene: Optional[Scene] = None,
                 base_offset_mm: float = 225.0, base_yaw_deg: float = 0.0, table_z_mm: float = -45.0,
                 time_scale: float = 20.0, placement_noise_mm: float = 0.5, arm: Optional[Arm] = None,
                 grab_radius_mm: float = 15.0, task_area_mm=DEFAULT_TASK_AREA_MM):
        self.seed = int(seed)
        self.camera = camera or default_camera()
        if scene is None:  # a cleared table: the seed's table, light and deck, no cards or clutter
            scene = dataclasses.replace(random_scene(self.seed, layout="scatter", camera=self.camera).with_cards([]),
                                        distractors=())
        self.source = VirtualTableSource(f"sim:{self.seed}", self.seed, scene=scene, camera=self.camera)
        self.base_offset_mm = float(base_offset_mm)
        self.base_yaw_deg = float(base_yaw_deg)
        self.table_z_mm = float(table_z_mm)
        self.task_area_mm = (tuple(map(float, task_area_mm[0])), tuple(map(float, task_area_mm[1])))
        self.grab_radius_mm = float(grab_radius_mm)
        self.placement_noise_mm = float(placement_noise_mm)
        self._rng = np.random.default_rng([self.seed, 0x0BE5])
        self._lock = threading.Lock()
        self.held: Optional[tuple[CardPlacement, float]] = None  # card in the cup, cup r at the pick
        self.simulator = None
        if arm is None:
            from ..arm import SimArm
            from .dobot_sim import DobotSimulator

            self.simulator = DobotSimulator(time_scale=time_scale, on_suction_change=self._on_suction)
            arm = SimArm(simulator=self.simulator)
        self.arm = arm

    # ---- ground truth ----
    def _rotation(self) -> np.ndarray:
        """Table -> arm rotation: arm +x points along table +y turned by the base yaw."""
        a = math.radians(self.base_yaw_deg)
        fwd = np.array([-math.sin(a), math.cos(a)])  # arm +x in table coordinates
        left = np.array([-fwd[1], fwd[0]])  # arm +y: 90 deg counter-clockwise of forward
        return np.stack([fwd, left])  # (2, 2): rows are the arm axes in table coordinates

    def true_table_to_arm(self, points_mm) -> np.ndarray:
        """(N, 2) table mm -> (N, 2) arm mm (x, y)."""
        pts = np.asarray(points_mm, dtype=np.float64).reshape(-1, 2)
        base = np.array([0.0, -self.base_offset_mm])
        return (pts - base) @ self._rotation().T

    def true_arm_to_table(self, points_arm) -> np.ndarray:
        pts = np.asarray(points_arm, dtype=np.float64).reshape(-1, 2)
        return pts @ self._rotation() + np.array([0.0, -self.base_offset_mm])

    def task_area_corners_mm(self) -> np.ndarray:
        (x0, y0), (x1, y1) = self.task_area_mm
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])  # (4, 2)

    def check_task_area(self, hover_mm: float = 15.0, step_mm: float = 10.0) -> None:
        """Raise Unreachable unless the whole task area is reachable at table, hover and travel height."""
        from ..arm.safety import DEFAULT_LIMITS, check_target

        (x0, y0), (x1, y1) = self.task_area_mm
        xs, ys = np.arange(x0, x1 + 1e-9, step_mm), np.arange(y0, y1 + 1e-9, step_mm)
        grid = np.array([(x, y) for x in xs for y in ys])
        for ax, ay in self.true_table_to_arm(grid):
            for z in (self.table_z_mm, self.table_z_mm + hover_mm, DEFAULT_LIMITS.travel_z_mm):
                check_target(float(ax), float(ay), float(z))

    def true_error_mm(self, px_to_arm_mm, step_mm: float = 5.0) -> tuple[float, float]:
        """(RMS, max) in mm of a calibration's image -> arm mapping over a dense grid of the task
        area: true image px (camera model, lens included) -> px_to_arm_mm -> compared with the
        true arm position of the same table points."""
        (x0, y0), (x1, y1) = self.task_area_mm
        xs, ys = np.arange(x0, x1 + 1e-9, step_mm), np.arange(y0, y1 + 1e-9, step_mm)
        grid = np.array([(x, y) for x in xs for y in ys])  # (G, 2) table mm
        px = self.camera.table_to_image(grid)  # (G, 2)
        err = np.linalg.norm(np.asarray(px_to_arm_mm(px)) - self.true_table_to_arm(grid), axis=1)  # (G,)
        return float(np.sqrt(np.mean(err ** 2))), float(err.max())

    # ---- the scene ----
    @property
    def scene(self) -> Scene:
        return self.source.scene

    def _cup_pose(self) -> tuple[float, float, float, float]:
        if self.simulator is not None:
            return self.simulator.pose_mm
        pose = self.arm.pose()  # an external arm (a simulator on a port): ask it
        return (pose.x_mm, pose.y_mm, pose.z_mm, pose.r_deg)

    def cup_table_mm(self) -> tuple[float, float]:
        x, y, _, _ = self._cup_pose()
        p = self.true_arm_to_table([(x, y)])[0]
        return float(p[0]), float(p[1])

    def place_card_under_cup(self, code: str = "Qs", *, offset_mm: tuple[float, float] = (0.0, 0.0)) -> CardPlacement:
        """The simulated user puts the card centred under the cup (a few tenths of a mm off, a few
        degrees turned); a card of that code already on the table is picked up and moved there."""
        cx, cy = self.cup_table_mm()
        noise = self._rng.normal(0.0, self.placement_noise_mm, 2)
        angle = float(self._rng.normal(0.0, 4.0))
        centre = (cx + offset_mm[0] + float(noise[0]), cy + offset_mm[1] + float(noise[1]))
        with self._lock:
            scene = self.source.scene
            if code in scene.codes:
                scene = scene.moved(code, centre, angle)
            else:
                scene = scene.with_cards(scene.cards + (CardPlacement(code, centre, angle),))
            self.source.scene = scene
        return scene.cards[-1]

    def clear_table(self) -> None:
        with self._lock:
            self.source.scene = self.source.scene.with_cards([])

    # ---- suction glue (runs on the simulator's thread) ----
    def _on_suction(self, pose_mm: tuple[float, float, float, float], holding: bool) -> None:
        x, y, z, r = pose_mm
        with self._lock:
            scene = self.source.scene
            if holding and self.held is None:
                if abs(z - (self.table_z_mm + CARD_THICKNESS_MM)) > 2.0:
                    return  # sucking air: the cup is not on the table
                cup = self.true_arm_to_table([(x, y)])[0]
                for card in reversed(scene.cards):  # the top-most card under the cup
                    if math.dist(card.center_mm, cup) <= self.grab_radius_mm:
                        offset = (card.center_mm[0] - cup[0], card.center_mm[1] - cup[1])
                        self.held = (dataclasses.replace(card, center_mm=offset), r)
                        rest = [c for c in scene.cards if c is not card]
                        self.source.scene = scene.with_cards(rest)
                        return
            elif not holding and self.held is not None:
                card, r_pick = self.held
                turn = math.radians(r - r_pick)  # the cup turned the card with it (arm and table z agree)
                ox, oy = card.center_mm
                off = (ox * math.cos(turn) - oy * math.sin(turn), ox * math.sin(turn) + oy * math.cos(turn))
                cup = self.true_arm_to_table([(x, y)])[0]
                placed = CardPlacement(card.code, (cup[0] + off[0], cup[1] + off[1]), card.angle_deg + (r - r_pick))
                self.source.scene = scene.with_cards(scene.cards + (placed,))
                self.held = None

    # ---- the simulated user's eyes for the table-height step ----
    def cup_touches_table(self, tolerance_mm: float = 0.5) -> bool:
        z = self._cup_pose()[2]
        return z <= self.table_z_mm + CARD_THICKNESS_MM + tolerance_mm


def reachable_or_raise(world: SimWorld) -> SimWorld:
    """The world, after checking its task area against the arm's limits (see check_task_area)."""
    try:
        world.check_task_area()
    except Unreachable as e:
        raise SimWorldError(f"the simulated task area is not reachable by the arm: {e}") from None
    return world
