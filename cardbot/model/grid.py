"""Rasterisation: a list of objects in the board frame -> the image channels Lang-UNet sees.

X (N_o, H, W): each object's identity channel vector at its cell; S (1, H, W): its size;
F (2, H, W): its sub-cell offset (x, y) in [-1, 1] half-cells, what quantisation would lose.
Row 0 is the top of the board (largest y), column 0 its left, as the user sees the scene.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:  # torch loads only where tensors are made: inference can run on numpy alone
    import torch


@dataclass(frozen=True)
class SceneObject:
    position_board: tuple[float, float]  # centre (x, y), board units
    identity: tuple[float, ...]  # identity channel vector, length N_o (one-hot for a block)
    size: float  # side length, board units
    label: str = ""  # for people: "block 6", "3h"


@dataclass(frozen=True)
class Grid:
    width: int = 13  # cells across (x)
    height: int = 13  # cells up (y)
    cell: float = 1.0 / 6.0  # cell side in board units; 1/6 is the board's pitch
    origin_x: float = 0.0  # board position of the grid's centre
    origin_y: float = 0.0

    def centres_x(self) -> "torch.Tensor":  # (W,) board x of each column's centre
        import torch

        return torch.from_numpy(self.centres_x_np()).float()

    def centres_y(self) -> "torch.Tensor":  # (H,) board y of each row's centre, row 0 on top
        import torch

        return torch.from_numpy(self.centres_y_np()).float()

    def centres_x_np(self) -> np.ndarray:  # (W,) float32
        return (self.origin_x + (np.arange(self.width) - (self.width - 1) / 2) * self.cell).astype(np.float32)

    def centres_y_np(self) -> np.ndarray:  # (H,) float32
        return (self.origin_y + ((self.height - 1) / 2 - np.arange(self.height)) * self.cell).astype(np.float32)

    def cell_of(self, xy_board: "torch.Tensor") -> tuple["torch.Tensor", "torch.Tensor"]:
        """(row, col) of the cell nearest each point, clamped to the grid; xy (..., 2)."""
        import torch

        col = torch.round((xy_board[..., 0] - self.origin_x) / self.cell + (self.width - 1) / 2)
        row = torch.round((self.height - 1) / 2 - (xy_board[..., 1] - self.origin_y) / self.cell)
        return row.clamp(0, self.height - 1).long(), col.clamp(0, self.width - 1).long()

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "cell": self.cell,
                "origin_x": self.origin_x, "origin_y": self.origin_y}


@dataclass(frozen=True)
class SceneTensors:
    """A batch of scenes as padded tensors (objects past `mask` are padding)."""
    positions: torch.Tensor  # (B, N, 2) board units
    identities: torch.Tensor  # (B, N, N_o)
    sizes: torch.Tensor  # (B, N) board units
    mask: torch.Tensor  # (B, N) bool, True for a real object


def scene_tensors(scenes: Sequence[Sequence[SceneObject]], n_identities: int) -> SceneTensors:
    import torch

    n_max = max(1, max(len(s) for s in scenes))
    b = len(scenes)
    pos, ident = [[(0.0, 0.0)] * n_max for _ in scenes], [[(0.0,) * n_identities] * n_max for _ in scenes]
    sizes, mask = [[0.0] * n_max for _ in scenes], [[False] * n_max for _ in scenes]
    for i, scene in enumerate(scenes):
        for j, o in enumerate(scene):
            if len(o.identity) != n_identities:
                raise ValueError(f"object {o.label or j} has {len(o.identity)} identity channels, "
                                 f"the model expects {n_identities}")
            pos[i][j], ident[i][j], sizes[i][j], mask[i][j] = o.position_board, o.identity, o.size, True
    return SceneTensors(torch.tensor(pos, dtype=torch.float32).view(b, n_max, 2),
                        torch.tensor(ident, dtype=torch.float32).view(b, n_max, n_identities),
                        torch.tensor(sizes, dtype=torch.float32), torch.tensor(mask))


def rasterise(grid: Grid, scene: SceneTensors) -> tuple["torch.Tensor", "torch.Tensor", "torch.Tensor"]:
    """X (B, N_o, H, W), S (B, 1, H, W), F (B, 2, H, W). Objects sharing a cell add up."""
    import torch

    b, n, n_o = scene.identities.shape
    hw = grid.height * grid.width
    row, col = grid.cell_of(scene.positions)  # (B, N) each
    flat = (row * grid.width + col)  # (B, N)
    keep = scene.mask.to(scene.identities.dtype)  # (B, N)
    x = torch.zeros(b, n_o, hw).scatter_add_(
        2, flat[:, None, :].expand(b, n_o, n), (scene.identities * keep[..., None]).transpose(1, 2))
    s = torch.zeros(b, 1, hw).scatter_add_(2, flat[:, None, :], (scene.sizes * keep)[:, None, :])
    centre = torch.stack([grid.centres_x()[col], grid.centres_y()[row]], -1)  # (B, N, 2)
    # sub-cell offset in half-cells, so a point on a cell edge reads +-1
    offset = ((scene.positions - centre) / (grid.cell / 2)).clamp(-1, 1) * keep[..., None]  # (B, N, 2)
    f = torch.zeros(b, 2, hw).scatter_add_(2, flat[:, None, :].expand(b, 2, n), offset.transpose(1, 2))
    shape = (grid.height, grid.width)
    return x.view(b, n_o, *shape), s.view(b, 1, *shape), f.view(b, 2, *shape)


def rasterise_np(grid: Grid, objects: Sequence[SceneObject], n_identities: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One scene as rasterise() makes it, in numpy float32: X (N_o, H, W), S (1, H, W), F (2, H, W)."""
    x = np.zeros((n_identities, grid.height, grid.width), np.float32)
    s = np.zeros((1, grid.height, grid.width), np.float32)
    f = np.zeros((2, grid.height, grid.width), np.float32)
    cx, cy = grid.centres_x_np(), grid.centres_y_np()
    for j, o in enumerate(objects):
        if len(o.identity) != n_identities:
            raise ValueError(f"object {o.label or j} has {len(o.identity)} identity channels, "
                             f"the model expects {n_identities}")
        px, py = np.float32(o.position_board[0]), np.float32(o.position_board[1])
        col = int(np.clip(np.round((px - grid.origin_x) / grid.cell + (grid.width - 1) / 2), 0, grid.width - 1))
        row = int(np.clip(np.round((grid.height - 1) / 2 - (py - grid.origin_y) / grid.cell), 0, grid.height - 1))
        x[:, row, col] += np.asarray(o.identity, np.float32)
        s[0, row, col] += np.float32(o.size)
        half = np.float32(grid.cell / 2)
        f[0, row, col] += np.clip((px - cx[col]) / half, -1, 1)
        f[1, row, col] += np.clip((py - cy[row]) / half, -1, 1)
    return x, s, f
