"""The card to move read off the layout (LangUNetConfig.start_relation; not in the paper).

The start heat map names a card by what it is well ("the 7 of hearts") but by where it lies
badly: "the card nearest the 7", "the second card from the left in the top row", "the card just
above the king" ask for a comparison between cards that a stack of convolutions does not make.
This head makes the comparisons explicitly, from the exact card positions, and lets the sentence
weigh them:

- cards: the occupied cells, at the exact position of the card in each (from the offset channels);
- a reference card: a softmax over the cards of a 1x1 convolution of the last feature map plus an
  identity selection (as the paper's e_1 -> N_o) from the head's own token attention, so
  a = (B, cards) weights;
- per candidate card j, features relative to the soft reference, sum_k a_k phi(p_j - p_k):
  distance, being the reference itself, being the card nearest to it, dx and dy binned in half
  pitches, same row or column; and layout features from all cards: how many cards lie to its
  left / right in its row and above / below in its column (one-hot 0..4+), top / bottom row,
  left / right column, nearest to each table corner, its position;
- a score per card, <w(q), features_j>, w(q) = W ELU(V q + c) + b, q the head's query attention
  over the BiLSTM outputs and over the token embeddings (contexts: "second" next to "left" reads
  differently from "second" next to "right"; the words themselves: "left" and "right" differ
  from the first step, which a short run needs to tell the two sides apart); the hidden layer
  makes conjunctions easier to learn; the
  weights on the count features also get a factored term, side (4) x count (5): "the Nth from
  the left" is which side times which count, and a short run learns it much faster this way.

The score is added to the start logits at each card's cell before the spatial softmax, so the
start cross-entropy and MAE train it with no new loss or label. W, b and the count factor start
at zero, so every score is exactly 0: a warm start from a model without the head predicts
exactly as that model did until it trains.

"nearest" is one weight on the nearest-to-reference feature (the reference itself excluded by
construction); "the second from the left in the top row" is the sum of the [top row] and
[one card to its left in the row] weights. Features are computed without gradient: they are
facts of the layout; gradients reach the reference choice, the attention and the weights.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn as nn

QUERY_HEADS = 4  # token attention heads that make q (one more head picks the reference card's words)
QUERY_HIDDEN = 64  # q -> ELU(Linear) -> feature weights: a hidden layer for conjunctions ("second" and "left")
DX_BINS = 13  # dx and dy of a card from the reference: -6..6 half pitches (farther: no bin)
COUNT_BINS = 5  # cards to the left / right / above / below: 0, 1, 2, 3, 4 or more
FAR_PITCHES = 6.0  # distances are clipped here and scaled to [0, 1]
SAME_LINE = 0.5  # pitches: two cards share a row when |dy| is below this (a column: |dx|)
CORNERS_BOARD = ((-0.75, 0.75), (0.75, 0.75), (-0.75, -0.75), (0.75, -0.75))  # the table's corners
N_RELATIVE = 3 + 2 * DX_BINS + 2  # distance, is the reference, nearest to it, dx bins, dy bins, same row, same column
N_LAYOUT = 4 * COUNT_BINS + 4 + len(CORNERS_BOARD) + 2 + 1  # counts, top/bottom row, left/right column,
#                                                           corners, x and y, a card at all
N_FEATURES = N_RELATIVE + N_LAYOUT


def feature_names() -> tuple[str, ...]:
    """A name per feature, in the order of the weights (for reading what a sentence weighs)."""
    bins = [f"{(k - (DX_BINS - 1) // 2) / 2:+.1f}" for k in range(DX_BINS)]
    counts = [f"{k}" if k < COUNT_BINS - 1 else f"{k}+" for k in range(COUNT_BINS)]
    return (("ref_distance", "is_ref", "nearest_to_ref") + tuple(f"ref_dx{b}" for b in bins)
            + tuple(f"ref_dy{b}" for b in bins) + ("ref_same_row", "ref_same_column")
            + tuple(f"{side}_count_{c}" for side in ("left", "right", "above", "below") for c in counts)
            + ("top_row", "bottom_row", "left_column", "right_column")
            + ("nearest_top_left", "nearest_top_right", "nearest_bottom_left", "nearest_bottom_right")
            + ("x", "y", "card"))


class StartRelationOutput(NamedTuple):
    scores: torch.Tensor  # (B, H*W) added to the start logits; zero where there is no card
    reference: torch.Tensor  # (B, H*W) the reference card's weights over the cells
    attention: torch.Tensor  # (B, 1 + QUERY_HEADS, T) the head's token attention (reference, queries)


class TableCards(NamedTuple):
    """The cards of a scene as the head compares them: facts of the layout, the same for every member."""
    order: torch.Tensor  # (B, N) long: the cells holding cards first, in cell order
    valid: torch.Tensor  # (B, N) bool: that cell holds a card
    relative: torch.Tensor  # (B, N, N, N_RELATIVE) layout_features
    layout: torch.Tensor  # (B, N, N_LAYOUT)


@torch.no_grad()  # the features are facts of the layout: no gradient through them
def table_cards(occupied: torch.Tensor, positions: torch.Tensor, cell: float) -> TableCards:
    """occupied (B, H, W) bool, positions (B, 2, H, W) board -> the cards and their features."""
    b = occupied.shape[0]
    occ = occupied.flatten(1)  # (B, HW)
    n = max(1, int(occ.sum(1).max()))
    order = torch.argsort((~occ).to(torch.uint8), dim=1, stable=True)[:, :n]  # (B, N) card cells first, in cell order
    valid = occ.gather(1, order)  # (B, N)
    pos = positions.flatten(2).gather(2, order[:, None, :].expand(b, 2, n)).transpose(1, 2)  # (B, N, 2) board
    relative, layout = layout_features(pos, valid, cell)  # (B, N, N, R), (B, N, L)
    return TableCards(order, valid, relative, layout)


class StartRelation(nn.Module):
    def __init__(self, feat_channels: int, lstm_features: int, embed_dim: int, n_identities: int, cell: float):
        super().__init__()
        self.cell = cell
        self.attend = nn.Conv1d(lstm_features, 1 + QUERY_HEADS, 3, padding=1)  # (B, 1 + Q, T) token scores
        self.select = nn.Linear(embed_dim, n_identities)  # reference words -> identity channels
        self.anchor = nn.Conv2d(feat_channels, 1, 1)  # the U-Net's view of which card is the reference
        self.query = nn.Linear(QUERY_HEADS * (lstm_features + embed_dim), QUERY_HIDDEN)
        self.weigh = nn.Linear(QUERY_HIDDEN, N_FEATURES)  # -> a weight per feature
        nn.init.zeros_(self.weigh.weight)  # zero scores: a warm start predicts as before
        nn.init.zeros_(self.weigh.bias)
        # "the Nth from the left" is a product: which side is counted times which count; as a factored
        # weight on the count features it is learnt from few sentences (the rank factor starts at zero)
        self.count_side = nn.Linear(QUERY_HIDDEN, 4)  # left, right, above, below
        self.count_rank = nn.Linear(QUERY_HIDDEN, COUNT_BINS)
        nn.init.zeros_(self.count_rank.weight)
        nn.init.zeros_(self.count_rank.bias)

    def forward(self, lstm: torch.Tensor, emb: torch.Tensor, token_mask: torch.Tensor, feat: torch.Tensor,
                x: torch.Tensor, occupied: torch.Tensor, positions: torch.Tensor,
                cards: TableCards | None = None) -> StartRelationOutput:
        """lstm (B, T, 2h) BiLSTM outputs, emb (B, T, D) token embeddings, token_mask (B, T) bool,
        feat (B, C, H, W) the last feature map, X (B, N_o, H, W), occupied (B, H, W) bool,
        positions (B, 2, H, W) board xy of the card in each cell; `cards`, table_cards() of those
        two when the caller has it (an ensemble's members share one)."""
        b = lstm.shape[0]
        energy = self.attend(lstm.transpose(1, 2)).masked_fill(~token_mask[:, None, :], float("-inf"))
        attn = torch.softmax(energy, -1)  # (B, 1 + Q, T)
        e_ref = torch.einsum("bt,btd->bd", attn[:, 0], emb)  # (B, D) the reference card's words
        q = torch.cat([torch.einsum("bqt,btc->bqc", attn[:, 1:], lstm).reshape(b, -1),  # (B, Q * 2h) contexts
                       torch.einsum("bqt,btd->bqd", attn[:, 1:], emb).reshape(b, -1)], 1)  # (B, Q * D) the words
        cell_logits = self.anchor(feat).flatten(1) + torch.einsum("bnp,bn->bp", x.flatten(2), self.select(e_ref))  # (B, HW)

        order, valid, relative, layout = cards if cards is not None else table_cards(occupied, positions, self.cell)
        ref = torch.softmax(cell_logits.gather(1, order).masked_fill(~valid, -1e30), -1)  # (B, N)
        feats = torch.cat([torch.einsum("bjkr,bk->bjr", relative, ref), layout], -1)  # (B, N, F)
        hidden = nn.functional.elu(self.query(q))  # (B, QUERY_HIDDEN)
        counted = self.count_side(hidden)[:, :, None] * self.count_rank(hidden)[:, None, :]  # (B, 4, COUNT_BINS)
        w = self.weigh(hidden) + nn.functional.pad(counted.flatten(1), (N_RELATIVE, N_LAYOUT - 4 * COUNT_BINS))  # (B, F)
        score = torch.einsum("bjf,bf->bj", feats, w) * valid  # (B, N)
        scores = torch.zeros_like(cell_logits).scatter_add(1, order, score)  # (B, HW)
        reference = torch.zeros_like(cell_logits).scatter_add(1, order, ref * valid)  # (B, HW)
        return StartRelationOutput(scores, reference, attn)


def _one_hot(index: torch.Tensor, bins: int, keep: torch.Tensor) -> torch.Tensor:
    """(..., bins) float one-hot of integer `index`, all zero where `keep` is False or out of range."""
    inside = keep & (index >= 0) & (index < bins)
    hot = torch.nn.functional.one_hot(index.clamp(0, bins - 1), bins).to(torch.float32)
    return hot * inside[..., None]


def _half_bin(v: torch.Tensor) -> torch.Tensor:
    """Bin index of an offset in pitches, rounded to half pitches (bin (DX_BINS - 1) / 2 is 0)."""
    return torch.round(2 * v).long() + (DX_BINS - 1) // 2


def layout_features(pos: torch.Tensor, valid: torch.Tensor, cell: float) -> tuple[torch.Tensor, torch.Tensor]:
    """pos (B, N, 2) board, valid (B, N) bool -> (relative (B, N, N, N_RELATIVE) for candidate j
    and reference k, layout (B, N, N_LAYOUT) per candidate). Distances in pitches (= cells)."""
    b, n, _ = pos.shape
    p = pos / cell  # (B, N, 2) pitches
    d = p[:, :, None, :] - p[:, None, :, :]  # (B, N, N, 2): card j minus card k
    dx, dy = d[..., 0], d[..., 1]  # (B, N, N)
    dist = torch.sqrt(dx * dx + dy * dy)  # (B, N, N)
    pair = valid[:, :, None] & valid[:, None, :]  # (B, N, N)
    eye = torch.eye(n, dtype=torch.bool, device=pos.device)[None]  # (1, N, N)
    other = pair & ~eye
    nearest_of = torch.where(other, dist, torch.full_like(dist, float("inf"))).argmin(1)  # (B, N): per k
    nearest = (torch.arange(n, device=pos.device)[None, :, None] == nearest_of[:, None, :]) & other  # (B, N, N)
    same_row, same_col = (dy.abs() < SAME_LINE) & other, (dx.abs() < SAME_LINE) & other  # (B, N, N)
    relative = torch.cat([
        (dist.clamp(max=FAR_PITCHES) / FAR_PITCHES * pair)[..., None], (eye & pair)[..., None].float(),
        nearest[..., None].float(), _one_hot(_half_bin(dx), DX_BINS, pair), _one_hot(_half_bin(dy), DX_BINS, pair),
        same_row[..., None].float(), same_col[..., None].float()], -1)  # (B, N, N, N_RELATIVE)

    counts = [(same_row & (dx > 0)).sum(2), (same_row & (dx < 0)).sum(2),  # cards left of j, right of j
              (same_col & (dy < 0)).sum(2), (same_col & (dy > 0)).sum(2)]  # above j, below j; (B, N) each
    big = torch.tensor(1e9, dtype=p.dtype, device=pos.device)
    x, y = p[..., 0], p[..., 1]  # (B, N)
    x_min, x_max = torch.where(valid, x, big).amin(1, keepdim=True), torch.where(valid, x, -big).amax(1, keepdim=True)
    y_min, y_max = torch.where(valid, y, big).amin(1, keepdim=True), torch.where(valid, y, -big).amax(1, keepdim=True)
    edges = torch.stack([y > y_max - SAME_LINE, y < y_min + SAME_LINE, x < x_min + SAME_LINE, x > x_max - SAME_LINE], -1)
    corners = torch.tensor(CORNERS_BOARD, dtype=p.dtype, device=pos.device) / cell  # (4, 2) pitches
    c = p[:, :, None, :] - corners[None, None]  # (B, N, 4, 2)
    to_corner = torch.where(valid[..., None], torch.sqrt(c[..., 0] * c[..., 0] + c[..., 1] * c[..., 1]),
                            torch.full_like(c[..., 0], float("inf")))  # (B, N, 4)
    near_corner = (torch.arange(n, device=pos.device)[None, :, None] == to_corner.argmin(1)[:, None, :]) & valid[..., None]
    layout = torch.cat([_one_hot(k.clamp(max=COUNT_BINS - 1), COUNT_BINS, valid) for k in counts]
                       + [(edges & valid[..., None]).float(), near_corner.float(),
                          pos * valid[..., None], valid[..., None].float()], -1)  # (B, N, N_LAYOUT)
    return relative, layout
