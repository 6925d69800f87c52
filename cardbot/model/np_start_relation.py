"""The start relation (model/start_relation.py) at inference, in numpy: one sentence, one scene."""

from __future__ import annotations

from typing import Mapping

import numpy as np

from .np_attention import token_attention

# as model/start_relation.py
QUERY_HEADS, DX_BINS, COUNT_BINS, FAR_PITCHES, SAME_LINE = 4, 13, 5, 6.0, 0.5
CORNERS_BOARD = ((-0.75, 0.75), (0.75, 0.75), (-0.75, -0.75), (0.75, -0.75))
_N_LAYOUT = 4 * COUNT_BINS + 4 + len(CORNERS_BOARD) + 2 + 1


def start_scores(p: Mapping[str, np.ndarray], lstm: np.ndarray, emb: np.ndarray, feat: np.ndarray, x: np.ndarray,
                 s: np.ndarray, f: np.ndarray, centres: np.ndarray, cell: float) -> np.ndarray:
    """(H, W) scores to add to the start logits (zero where no card is).

    lstm (T, 2h) BiLSTM outputs, emb (T, D) token embeddings, feat (C, H, W) the last feature
    map with U1 and U2, X (N_o, H, W), S (1, H, W), F (2, H, W), centres (2, H, W)."""
    w, bias = p["start_relation.attend.weight"], p["start_relation.attend.bias"]  # (1 + Q, 2h, 3), (1 + Q,)
    attn = token_attention(lstm, w, bias)  # (1 + Q, T)
    e_ref = attn[0] @ emb  # (D,)
    q = np.concatenate([(attn[1:] @ lstm).reshape(-1), (attn[1:] @ emb).reshape(-1)])  # (Q * (2h + D),)
    select = p["start_relation.select.weight"] @ e_ref + p["start_relation.select.bias"]  # (N_o,)
    cell_logits = (np.tensordot(p["start_relation.anchor.weight"][0, :, 0, 0], feat, axes=(0, 0))
                   + p["start_relation.anchor.bias"][0] + np.tensordot(select, x, axes=(0, 0))).reshape(-1)  # (HW,)

    cards = np.flatnonzero(s.reshape(-1) > 0)  # (N,) card cells in cell order
    out = np.zeros(cell_logits.shape, np.float32)
    if cards.size == 0:
        return out.reshape(s.shape[1:])
    pos = (centres + f * (cell / 2)).reshape(2, -1)[:, cards].T  # (N, 2) board
    logits = cell_logits[cards]
    ref = np.exp(logits - logits.max())
    ref /= ref.sum()  # (N,)
    relative, layout = layout_features(pos, cell)  # (N, N, R), (N, L)
    feats = np.concatenate([np.einsum("jkr,k->jr", relative, ref), layout], -1)  # (N, F)
    hidden = p["start_relation.query.weight"] @ q + p["start_relation.query.bias"]  # (QUERY_HIDDEN,)
    hidden = np.where(hidden > 0, hidden, np.expm1(np.minimum(hidden, 0)))  # ELU
    weights = p["start_relation.weigh.weight"] @ hidden + p["start_relation.weigh.bias"]  # (F,)
    side = p["start_relation.count_side.weight"] @ hidden + p["start_relation.count_side.bias"]  # (4,)
    rank = p["start_relation.count_rank.weight"] @ hidden + p["start_relation.count_rank.bias"]  # (COUNT_BINS,)
    first = weights.shape[0] - _N_LAYOUT  # the count features open the layout block
    weights[first:first + 4 * COUNT_BINS] += np.outer(side, rank).reshape(-1)
    out[cards] = feats @ weights
    return out.reshape(s.shape[1:])


def _one_hot(index: np.ndarray, bins: int) -> np.ndarray:
    """(..., bins) float32 one-hot of integer `index`, all zero out of range."""
    return (index[..., None] == np.arange(bins)).astype(np.float32)


def _half_bin(v: np.ndarray) -> np.ndarray:
    return np.round(2 * v).astype(np.int64) + (DX_BINS - 1) // 2


def layout_features(pos: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """pos (N, 2) board of every card -> (relative (N, N, R) for candidate j and reference k,
    layout (N, L) per candidate), the same features as start_relation.layout_features."""
    n = pos.shape[0]
    pt = (pos / np.float32(cell)).astype(np.float32)  # (N, 2) pitches
    d = pt[:, None, :] - pt[None, :, :]  # (N, N, 2): card j minus card k
    dx, dy = d[..., 0], d[..., 1]
    dist = np.sqrt(dx * dx + dy * dy)  # (N, N)
    other = ~np.eye(n, dtype=bool)
    nearest_of = np.where(other, dist, np.inf).argmin(0)  # (N,): the card nearest to each k
    nearest = (np.arange(n)[:, None] == nearest_of[None, :]) & other  # (N, N)
    same_row, same_col = (np.abs(dy) < SAME_LINE) & other, (np.abs(dx) < SAME_LINE) & other
    relative = np.concatenate([
        (np.minimum(dist, FAR_PITCHES) / FAR_PITCHES)[..., None], np.eye(n, dtype=np.float32)[..., None],
        nearest[..., None], _one_hot(_half_bin(dx), DX_BINS), _one_hot(_half_bin(dy), DX_BINS),
        same_row[..., None], same_col[..., None]], -1).astype(np.float32)  # (N, N, R)

    counts = [(same_row & (dx > 0)).sum(1), (same_row & (dx < 0)).sum(1),  # left of j, right of j
              (same_col & (dy < 0)).sum(1), (same_col & (dy > 0)).sum(1)]  # above j, below j
    x, y = pt[:, 0], pt[:, 1]
    edges = np.stack([y > y.max() - SAME_LINE, y < y.min() + SAME_LINE, x < x.min() + SAME_LINE,
                      x > x.max() - SAME_LINE], -1)  # (N, 4) top / bottom row, left / right column
    c = pt[:, None, :] - (np.asarray(CORNERS_BOARD, np.float32) / np.float32(cell))[None]  # (N, 4, 2)
    to_corner = np.sqrt(c[..., 0] * c[..., 0] + c[..., 1] * c[..., 1])  # (N, 4)
    near_corner = np.arange(n)[:, None] == to_corner.argmin(0)[None, :]  # (N, 4)
    layout = np.concatenate([_one_hot(np.minimum(k, COUNT_BINS - 1), COUNT_BINS) for k in counts]
                            + [edges, near_corner, pos, np.ones((n, 1))], -1).astype(np.float32)  # (N, L)
    return relative, layout
