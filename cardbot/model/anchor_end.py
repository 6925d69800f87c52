"""The end point read off the cards themselves (LangUNetConfig.end_anchor; not in the paper).

People place a card relative to others: "left of the 5" is the 5's position one pitch to the left,
"between the 5 and the 9" the middle of the two, "in the top left corner" a place on the table.
The heat map's end is a grid cell plus a learned offset, a centimetre or two off such a spot (and
a midpoint of two distant cards is hard for a convolution to find). This head says the same thing
the exact way:

    end = (anchor_1 + anchor_2) / 2 + step

- anchor_j: one of the occupied cells (at the exact position of the card in it, from the offset
  channels F) or the table's centre, chosen by a 1x1 convolution of the last feature map (which
  has the U-Net's view of the whole scene) and a sentence logit for the table;
- step: per axis one of -4.5 .. 4.5 pitches by halves (half a card, a card, two cards, the table's
  corners at 0.75 = 4.5 pitches), from the relation heads [e_3; e_4; ...];
- a gate, also from the relation heads, says whether this end or the heat map's end is meant
  (Blocks ends lie on the board's lattice, not at a block plus whole steps).

Training uses the soft versions (softmax-weighted anchors and steps, the gate's logit for a loss);
inference takes the likeliest anchor, step and branch, so a right answer is exact. The targets are
the anchors a line states (generated card scenes carry their intent: `given`), else the choice that
explains the label (`explain`: a Blocks sentence).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn as nn

STEP_BINS = 19  # steps -9..9 half pitches per axis
STEP_UNIT = 0.5  # pitches per bin
SELF_FLOOR = -30.0  # anchor_self: the start map's log-probabilities are floored here (-inf on a far cell times a
#                    zero weight would be NaN)


class AnchorEndOutput(NamedTuple):
    end: torch.Tensor  # (B, 2) board units
    gate_logit: torch.Tensor  # (B,) > 0: this end is meant, not the heat map's
    anchor_weights: torch.Tensor  # (B, 2 slots, H*W + 1) over cells, then the table centre
    step_weights: torch.Tensor  # (B, 2 xy, STEP_BINS)
    candidates: torch.Tensor  # (B, 2 xy, H*W + 1) where each anchor choice lies
    valid: torch.Tensor  # (B, H*W + 1) bool: the choices that are a card (or the table)
    anchors: torch.Tensor  # (B, 2 slots, 2 xy) the weighted anchors
    step: torch.Tensor  # (B, 2) the weighted step
    confidence: torch.Tensor  # (B,) probability of the likeliest choice: both anchors and both steps


class AnchorEnd(nn.Module):
    def __init__(self, feat_channels: int, rel_features: int, cell: float,
                 named: tuple[int, int, int] | None = None, lattice: bool = False, self_start: bool = False,
                 context: bool = False):
        """named: (BiLSTM features, embedding size, identity channels) to choose the two cards by
        their words as well (LangUNetConfig.anchor_named); None: by the feature map alone.
        self_start: the start map's log-probabilities weigh in too (LangUNetConfig.anchor_self);
        context: with named, the BiLSTM states each slot attends to select too (anchor_context)."""
        super().__init__()
        self.self_weight = nn.Linear(rel_features, 2) if self_start else None  # per slot
        if self.self_weight is not None:  # adds nothing at first: a warm start predicts as before
            nn.init.zeros_(self.self_weight.weight)
            nn.init.zeros_(self.self_weight.bias)
        self.cell, self.lattice = cell, lattice  # lattice: the end snaps to multiples of cell
        self.anchor = nn.Conv2d(feat_channels, 2, 1)  # (B, 2 slots, H, W) logits
        self.named_attend = self.named_select = None
        if named is not None:
            lstm_features, embed_dim, n_identities = named
            self.named_attend = nn.Conv1d(lstm_features, 2, 3, padding=1)  # (B, 2 slots, T) token scores
            self.named_select = nn.Linear(embed_dim, n_identities)  # a slot's words -> identity channels
            nn.init.zeros_(self.named_select.weight)  # adds nothing at first: a warm start predicts as before
            nn.init.zeros_(self.named_select.bias)
        self.context_select = nn.Linear(named[0], named[2]) if named is not None and context else None
        if self.context_select is not None:  # zero at first, as named_select
            nn.init.zeros_(self.context_select.weight)
            nn.init.zeros_(self.context_select.bias)
        self.table = nn.Linear(rel_features, 2)  # per slot: the table's centre as the anchor
        self.step = nn.Linear(rel_features, 2 * STEP_BINS)  # x and y steps
        self.gate = nn.Linear(rel_features, 1)
        nn.init.constant_(self.gate.bias, -2.0)  # start by trusting the heat map (a warm start keeps its end)
        bins = (torch.arange(STEP_BINS, dtype=torch.float32) - (STEP_BINS - 1) / 2) * STEP_UNIT * cell
        self.register_buffer("steps", bins, persistent=False)  # (STEP_BINS,) board units

    def forward(self, feat: torch.Tensor, rel: torch.Tensor, occupied: torch.Tensor, positions: torch.Tensor,
                hard: bool, words: tuple | None = None, start_logits: torch.Tensor | None = None) -> AnchorEndOutput:
        """feat (B, C, H, W); rel (B, R); occupied (B, H, W) bool; positions (B, 2, H, W) board xy of
        the card in each cell (anything where no card is); words (with named): BiLSTM outputs
        (B, T, 2h), token embeddings (B, T, D), token mask (B, T) and X (B, N_o, H, W); start_logits
        (with self_start) the start map's logits (B, H, W)."""
        b = feat.shape[0]
        cells = self.anchor(feat).flatten(2)  # (B, 2, HW)
        if self.named_select is not None:
            lstm, emb, token_mask, x = words
            energy = self.named_attend(lstm.transpose(1, 2)).masked_fill(~token_mask[:, None, :], float("-inf"))
            attn = torch.softmax(energy, -1)  # (B, 2, T)
            select = self.named_select(torch.einsum("bst,btd->bsd", attn, emb))  # (B, 2, N_o) each slot's words
            if self.context_select is not None:  # and the states at them
                select = select + self.context_select(torch.einsum("bst,btd->bsd", attn, lstm))
            cells = cells + torch.einsum("bnp,bsn->bsp", x.flatten(2), select)  # (B, 2, HW)
        if self.self_weight is not None:  # the start map is trained by its own loss, not by this one
            start_logp = torch.log_softmax(start_logits.detach().flatten(1), -1).clamp_min(SELF_FLOOR)  # (B, HW)
            cells = cells + self.self_weight(rel)[:, :, None] * start_logp[:, None, :]
        cells = cells.masked_fill(~occupied.flatten(1)[:, None, :], float("-inf"))
        logits = torch.cat([cells, self.table(rel)[:, :, None]], -1)  # (B, 2, HW + 1)
        valid = torch.cat([occupied.flatten(1), occupied.new_ones(b, 1)], -1)  # (B, HW + 1)
        where = torch.cat([positions.flatten(2), positions.new_zeros(b, 2, 1)], -1)  # (B, xy, HW + 1)
        step_logits = self.step(rel).view(b, 2, STEP_BINS)  # (B, xy, bins)
        w, sw = torch.softmax(logits, -1), torch.softmax(step_logits, -1)
        confidence = w.amax(-1).prod(-1) * sw.amax(-1).prod(-1)  # (B,)
        if hard:
            w = nn.functional.one_hot(logits.argmax(-1), logits.shape[-1]).to(feat.dtype)  # (B, 2, HW + 1)
            sw = nn.functional.one_hot(step_logits.argmax(-1), STEP_BINS).to(feat.dtype)  # (B, xy, bins)
        anchors = torch.einsum("bsp,bcp->bsc", w, where)  # (B, 2 slots, xy)
        step = sw @ self.steps  # (B, 2)
        end = anchors.mean(1) + step
        if self.lattice:
            end = snap(end, self.cell)
        return AnchorEndOutput(end, self.gate(rel)[:, 0], w, sw, where, valid, anchors, step, confidence)


def snap(xy: torch.Tensor, cell: float) -> torch.Tensor:
    """The nearest point of the board's lattice (multiples of cell)."""
    return torch.round(xy / cell) * cell


def cell_positions(centres: torch.Tensor, f: torch.Tensor, s: torch.Tensor, cell: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(occupied (B, H, W) bool, positions (B, 2, H, W)): where the card in each cell lies exactly,
    from the cell centres (2, H, W) and the sub-cell offsets F (B, 2, H, W) in half cells."""
    return s[:, 0] > 0, centres[None] + f * (cell / 2)


EXPLAINED = 1e-3  # board units: a label this close to anchors + steps is explained by them


def explain(candidates: torch.Tensor, valid: torch.Tensor, target: torch.Tensor, steps: torch.Tensor,
            lattice: float = 0.0):
    """The anchors and step that put an end exactly on each label, found from the label alone:
    over every pair of choices (a card twice for "left of the 5", two cards for "between", the
    table), the step is the bin nearest label - their mean; the pair with the smallest remainder
    wins, one card before two when both fit. Returns (slot 1, slot 2 (B,) choice indices,
    step bins (B, xy), remainder (B,) board units)."""
    b, _, k = candidates.shape
    c = candidates.transpose(1, 2)  # (B, K, xy)
    mid = (c[:, :, None, :] + c[:, None, :, :]) / 2  # (B, K, K, xy)
    want = target[:, None, None, :] - mid  # (B, K, K, xy)
    unit = float(steps[1] - steps[0])
    bins = torch.round((want - steps[0]) / unit).clamp(0, len(steps) - 1).long()  # (B, K, K, xy)
    rest = (want - steps[bins]).abs().sum(-1)  # (B, K, K)
    if lattice > 0:  # the end is snapped: a choice explains the label when it snaps onto it; the
        # nearest (smallest step) is taken, so "left of 5" means the 5 and not a card three pitches off
        on = (snap(mid + steps[bins], lattice) - target[:, None, None, :]).abs().amax(-1) < EXPLAINED  # (B, K, K)
        rest = torch.where(on, 0.0, float("inf"))
        # (any card reaches any spot within its steps, so two cards are taken only where no one does)
        order = steps[bins].abs().sum(-1) + 10.0 * (~torch.eye(k, dtype=torch.bool, device=c.device))[None]  # (B, K, K)
    else:
        order = torch.zeros_like(rest)
    pair_ok = valid[:, :, None] & valid[:, None, :]  # (B, K, K)
    two = ~torch.eye(k, dtype=torch.bool, device=c.device)[None]  # (1, K, K)
    rest = torch.where(pair_ok, rest + two * 1e-6, torch.full_like(rest, float("inf")))  # one card first
    best = (rest + 1e-3 * order).flatten(1).argmin(1)  # (B,)
    p, q = best // k, best % k
    ar = torch.arange(b, device=c.device)
    return p, q, bins[ar, p, q], rest.flatten(1)[ar, best]  # (rest: 0 or inf with a lattice)


def only_named(candidates: torch.Tensor, valid: torch.Tensor, named: torch.Tensor) -> torch.Tensor:
    """valid (B, K) narrowed to the choices at a named point (named (B, M, 2), NaN where not named),
    on the rows where any is; other rows keep every choice."""
    near = ((candidates[:, None, :, :] - named[:, :, :, None]).abs().sum(2) < EXPLAINED).any(1) & valid  # (B, K)
    return torch.where(near.any(1, keepdim=True), near, valid)


def given(candidates: torch.Tensor, valid: torch.Tensor, target: torch.Tensor, steps: torch.Tensor,
          anchors: torch.Tensor):
    """As `explain`, for anchors the data states (anchors (B, 2 slots, xy) board points, NaN where
    unknown): each slot is the choice at its point, the step the bin nearest label - their mean. The
    remainder is inf where a point is unknown or matches no choice (a card lost to a shared cell)."""
    b = candidates.shape[0]
    ar = torch.arange(b, device=candidates.device)
    d = (candidates[:, None, :, :] - anchors[:, :, :, None]).abs().sum(2)  # (B, 2 slots, K)
    d = torch.where(valid[:, None, :], d.nan_to_num(float("inf")), torch.full_like(d, float("inf")))
    near, choice = d.min(-1)  # (B, 2)
    p, q = choice[:, 0], choice[:, 1]
    mid = (candidates[ar, :, p] + candidates[ar, :, q]) / 2  # (B, xy)
    unit = float(steps[1] - steps[0])
    bins = torch.round((target - mid - steps[0]) / unit).clamp(0, len(steps) - 1).long()  # (B, xy)
    rest = (target - mid - steps[bins]).abs().sum(-1)  # (B,)
    rest = torch.where((near < EXPLAINED).all(-1), rest, torch.full_like(rest, float("inf")))
    return p, q, bins, rest


def anchor_end_loss(out: AnchorEndOutput, heat_end: torch.Tensor, target: torch.Tensor, has_end: torch.Tensor,
                    steps: torch.Tensor, lattice: float = 0.0, anchors: torch.Tensor | None = None,
                    named: torch.Tensor | None = None) -> torch.Tensor:
    """Sum over the batch: cross-entropies towards the anchors (either slot order) and step that
    explain the label (`explain`; only where some do: a Blocks end on the board's lattice may have none), and a
    logistic loss teaching the gate which end, this or the heat map's (heat_end (B, 2): its peak
    cell's point, as decoded at inference), is nearer the label. anchors (B, 2, 2), NaN where
    unknown: the data's own anchors (`given`), used instead of `explain`'s where known; on a lattice
    many cards and steps reach a label exactly, and `explain` cannot tell which the sentence meant.
    named (B, M, 2): points of the objects the sentence names, NaN elsewhere; where a row has any,
    `explain` chooses among them only (a row they do not explain teaches the gate alone)."""
    with torch.no_grad():
        valid = out.valid if named is None else only_named(out.candidates, out.valid, named)
        p, q, bins, rest = explain(out.candidates, valid, target, steps, lattice)
        if anchors is not None and lattice == 0.0:
            known = ~anchors.isnan().any(-1).any(-1)  # (B,)
            gp, gq, gbins, grest = given(out.candidates, out.valid, target, steps, anchors)
            p, q, bins, rest = (torch.where(known, gp, p), torch.where(known, gq, q),
                                torch.where(known[:, None], gbins, bins), torch.where(known, grest, rest))
    explained = (rest < EXPLAINED).to(target.dtype)  # (B,)
    w = out.anchor_weights  # (B, 2, K)
    logs = torch.log(out.step_weights.clamp_min(1e-12))  # (B, xy, bins)
    # the end is the mean of the two slots, so either slot may hold either card of a pair
    # ("between the 5 and the 9"): the likelihood sums both assignments
    pq = w[:, 0].gather(1, p[:, None])[:, 0] * w[:, 1].gather(1, q[:, None])[:, 0]  # (B,)
    qp = w[:, 0].gather(1, q[:, None])[:, 0] * w[:, 1].gather(1, p[:, None])[:, 0]
    pair = torch.where(p == q, pq, pq + qp)
    ce = -(torch.log(pair.clamp_min(1e-12)) + logs.gather(2, bins[:, :, None])[..., 0].sum(1))  # (B,)
    # the gate learns which end is nearer the label as inference will decode them: the likeliest
    # anchors and step, against heat_end (the heat map's peak); the soft mixtures of training
    # blur a midpoint of two cards more than the heat map's mean, and taught it to say "heat map"
    with torch.no_grad():
        pick = out.anchor_weights.argmax(-1)  # (B, 2 slots)
        anchors = out.candidates.gather(2, pick[:, None, :].expand(-1, 2, -1)).mean(2)  # (B, xy)
        hard_end = anchors + steps[out.step_weights.argmax(-1)]  # (B, xy)
        if lattice > 0:
            hard_end = snap(hard_end, lattice)
        err_anchor = (hard_end - target).abs().sum(1)  # (B,)
        err_heat = (heat_end - target).abs().sum(1)
    prefer = ((err_anchor < err_heat) & (explained > 0)).to(target.dtype)  # (B,)
    gate = nn.functional.binary_cross_entropy_with_logits(out.gate_logit, prefer, reduction="none")  # (B,)
    m = has_end.to(target.dtype)
    return ((ce * explained + gate) * m).sum()
