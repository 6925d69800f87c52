"""What every baseline shares: the spec it is built from, the batch it reads, what it returns,
the top-down renderer for the end-to-end models, and small building blocks.

Every model's forward takes a `Batch` and returns a `BaselineOutput` with start and end in
board units ([-1, 1], x right, y up). A model reads only the fields its row of Table I may use:
the text-only models the tokens, the end-to-end models the tokens and the rendered image, the
pipelined models (Lang-FCNet, Lang-UNet) the tokens and the object list.
"""

from __future__ import annotations

import colorsys
from dataclasses import asdict, dataclass, fields
from typing import NamedTuple

import torch
import torch.nn as nn
import torch.nn.functional as F

STEP_BOARD = 0.166  # the NoGround models' hard-coded offset, as in the paper ({0, +-0.166})
OFFSETS = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))  # E, NE, N, NW, W, SW, S, SE


@dataclass(frozen=True)
class ModelSpec:
    vocab_size: int  # token ids 0 (pad) .. vocab_size - 1
    n_identities: int  # N_o: 12 kinds (synthetic) or 20 block numbers (Blocks)
    max_objects: int  # objects per scene the list models are sized for (24 or 20)
    predicts_end: bool  # Blocks: start and end; synthetic: start only
    image_size: int = 48  # side of the rendered top-down image (pixels), for end-to-end models
    image_extent: float = 1.0  # the image covers [-extent, extent]^2 board units
    shape: str = "disc"  # how objects are drawn: "disc" (radius 0.04 x size) or "square" (side = size)
    embed_dim: int = 32
    hidden: int = 64

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelSpec":
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


@dataclass(frozen=True)
class Batch:
    tokens: torch.Tensor  # (B, T) long, 0 = padding
    token_mask: torch.Tensor  # (B, T) bool
    positions: torch.Tensor  # (B, N, 2) board units
    identities: torch.Tensor  # (B, N, N_o) one-hot
    sizes: torch.Tensor  # (B, N): the paper's size unit (synthetic) or side in board units (Blocks)
    obj_mask: torch.Tensor  # (B, N) bool, True for a real object
    start: torch.Tensor  # (B, 2) board units (labels)
    end: torch.Tensor  # (B, 2) board units, 0 where has_end is False
    has_end: torch.Tensor  # (B,) bool
    start_obj: torch.Tensor  # (B,) long: index of the object at start
    anchor_obj: torch.Tensor  # (B,) long: the anchor that, with one of OFFSETS, lands nearest end
    offset: torch.Tensor  # (B,) long: that offset's index in OFFSETS

    def __len__(self) -> int:
        return self.tokens.shape[0]

    def take(self, idx: torch.Tensor) -> "Batch":
        return Batch(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    def to(self, device) -> "Batch":
        return Batch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})


class BaselineOutput(NamedTuple):
    start: torch.Tensor  # (B, 2) board units
    end: torch.Tensor  # (B, 2) board units (a copy of start for start-only models)
    aux: dict  # model-specific tensors for its loss (logits, heat maps)


def palette(n: int) -> torch.Tensor:
    """(n, 3) distinct RGB colours in [0, 1]: evenly spaced hues, alternating brightness."""
    return torch.tensor([colorsys.hsv_to_rgb(k / n, 0.85, 1.0 if k % 2 == 0 else 0.6) for k in range(n)],
                        dtype=torch.float32)


def render(batch: Batch, spec: ModelSpec) -> torch.Tensor:
    """The scene seen from above as an RGB image (B, 3, R, R), row 0 at the top (largest y).
    Each object is a disc (radius 0.04 x size) or a square (side = size) in its kind's colour."""
    r, ext = spec.image_size, spec.image_extent
    centres = (torch.arange(r, device=batch.positions.device) + 0.5) * (2 * ext / r) - ext  # (R,)
    px, py = centres[None, :], centres.flip(0)[:, None]  # (1, R) x right, (R, 1) y up
    dx = px[None, None] - batch.positions[..., 0, None, None]  # (B, N, R, R)
    dy = py[None, None] - batch.positions[..., 1, None, None]  # (B, N, R, R)
    s = batch.sizes[..., None, None]  # (B, N, 1, 1)
    if spec.shape == "disc":
        inside = dx ** 2 + dy ** 2 <= (0.04 * s) ** 2
    else:
        inside = (dx.abs() <= s / 2) & (dy.abs() <= s / 2)
    inside = inside & batch.obj_mask[..., None, None]  # (B, N, R, R)
    colour = batch.identities @ palette(spec.n_identities).to(batch.identities.device)  # (B, N, 3)
    img = torch.einsum("bnhw,bnc->bchw", inside.float(), colour)  # (B, 3, R, R)
    return img.clamp(0.0, 1.0)


class TextLSTM(nn.Module):
    """Embedding -> LSTM (uni- or bidirectional); returns every output and the last state."""

    def __init__(self, spec: ModelSpec, layers: int = 2, bidirectional: bool = False, cell: str = "lstm"):
        super().__init__()
        self.embed = nn.Embedding(spec.vocab_size, spec.embed_dim, padding_idx=0)
        rnn = nn.LSTM if cell == "lstm" else nn.RNN
        self.rnn = rnn(spec.embed_dim, spec.hidden, num_layers=layers, batch_first=True, bidirectional=bidirectional)
        self.out_dim = spec.hidden * (2 if bidirectional else 1)

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        emb = self.embed(tokens)  # (B, T, D)
        lengths = mask.sum(1).clamp(min=1).cpu()  # (B,)
        packed = nn.utils.rnn.pack_padded_sequence(emb, lengths, batch_first=True, enforce_sorted=False)
        h, state = self.rnn(packed)
        h, _ = nn.utils.rnn.pad_packed_sequence(h, batch_first=True, total_length=tokens.shape[1])  # (B, T, H')
        last = state[0] if isinstance(state, tuple) else state  # (layers * dirs, B, H)
        dirs = 2 if self.rnn.bidirectional else 1
        final = torch.cat([last[-d] for d in range(dirs, 0, -1)], -1)  # (B, H'): the top layer's last state
        return h, final


def mlp(dims: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(dims, dims[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers[:-1])  # no activation on the output


def points(out: torch.Tensor, spec: ModelSpec) -> BaselineOutput:
    """(B, 4) regression -> start, end (end = start when only the start is predicted)."""
    start = out[:, :2]  # (B, 2)
    return BaselineOutput(start, out[:, 2:4] if spec.predicts_end else start, {})


def regression_loss(out: BaselineOutput, batch: Batch) -> torch.Tensor:
    """The paper's loss: mean absolute error on start, and on end where there is one."""
    l_start = (out.start - batch.start).abs().sum(1)  # (B,)
    l_end = (out.end - batch.end).abs().sum(1) * batch.has_end.float()  # (B,)
    return (l_start + l_end).mean()


def soft_argmax(logits: torch.Tensor, xs: torch.Tensor, ys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """logits (B, K, H, W), cell centres xs (W,), ys (H,) -> points (B, K, 2), probabilities (B, K, H, W)."""
    b, k, h, w = logits.shape
    prob = F.softmax(logits.reshape(b, k, h * w), -1).view(b, k, h, w)
    x = (prob.sum(2) * xs).sum(-1)  # (B, K)
    y = (prob.sum(3) * ys).sum(-1)  # (B, K)
    return torch.stack([x, y], -1), prob
