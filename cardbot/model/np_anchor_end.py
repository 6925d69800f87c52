"""The anchor end (model/anchor_end.py) at inference, in numpy: the likeliest anchors and steps."""

from __future__ import annotations

from typing import Mapping

import numpy as np

from .np_attention import token_attention

STEP_BINS, STEP_UNIT, SELF_FLOOR = 19, 0.5, -30.0  # as model/anchor_end.py


def anchor_end(p: Mapping[str, np.ndarray], feat: np.ndarray, rel: np.ndarray, s: np.ndarray, f: np.ndarray,
               centres: np.ndarray, cell: float, words: tuple | None = None,
               lattice: bool = False,
               start_logits: np.ndarray | None = None) -> tuple[np.ndarray, float, float, bool]:
    """(end (2,) board, the gate's logit (above the threshold: this end, not the heat map's), the
    probability of the choice: both anchors and both steps, whether both anchors are the table's
    centre: a place on the table such as "the top left corner", not one read off the cards).

    feat (C, H, W) the last feature map, rel (R,) the relation heads, S (1, H, W), F (2, H, W),
    centres (2, H, W) the cell centres; words (anchor_named): BiLSTM outputs (T, 2h), token
    embeddings (T, D) and X (N_o, H, W); start_logits (anchor_self) the start map's logits (H, W)."""
    w, b = p["anchor_end.anchor.weight"][:, :, 0, 0], p["anchor_end.anchor.bias"]  # (2, C), (2,)
    cells = np.tensordot(w, feat, axes=(1, 0)).reshape(2, -1) + b[:, None]  # (2, HW)
    if "anchor_end.named_select.weight" in p:
        lstm, emb, x = words
        attn = token_attention(lstm, p["anchor_end.named_attend.weight"], p["anchor_end.named_attend.bias"])  # (2, T)
        select = (attn @ emb) @ p["anchor_end.named_select.weight"].T + p["anchor_end.named_select.bias"]  # (2, N_o)
        if "anchor_end.context_select.weight" in p:  # anchor_context: the states at the slot's words too
            select = select + (attn @ lstm) @ p["anchor_end.context_select.weight"].T + p["anchor_end.context_select.bias"]
        cells = cells + np.tensordot(select, x, axes=(1, 0)).reshape(2, -1)
    if "anchor_end.self_weight.weight" in p:  # anchor_self: the card the start map found weighs in
        z = start_logits.reshape(-1) - start_logits.max()
        start_logp = np.maximum(z - np.log(np.exp(z).sum()), SELF_FLOOR)  # (HW,)
        weight = p["anchor_end.self_weight.weight"] @ rel + p["anchor_end.self_weight.bias"]  # (2,)
        cells = cells + weight[:, None] * start_logp[None, :]
    cells = np.where(s.reshape(1, -1) > 0, cells, -np.inf)  # only cells holding a card
    table = p["anchor_end.table.weight"] @ rel + p["anchor_end.table.bias"]  # (2,)
    logits = np.concatenate([cells, table[:, None]], 1)  # (2, HW + 1)
    where = np.concatenate([(centres + f * (cell / 2)).reshape(2, -1), np.zeros((2, 1), np.float32)], 1)  # (xy, HW+1)
    choice = logits.argmax(1)  # (2 slots,) a cell, or HW: the table
    anchors = where[:, choice]  # (xy, 2 slots)
    steps = ((np.arange(STEP_BINS) - (STEP_BINS - 1) / 2) * STEP_UNIT * cell).astype(np.float32)  # (bins,)
    step_logits = (p["anchor_end.step.weight"] @ rel + p["anchor_end.step.bias"]).reshape(2, STEP_BINS)
    end = anchors.mean(1) + steps[step_logits.argmax(1)]  # (2,)
    if lattice:
        end = np.round(end / cell) * cell
    gate = float(p["anchor_end.gate.weight"][0] @ rel + p["anchor_end.gate.bias"][0])
    confidence = float(np.prod(_max_prob(logits)) * np.prod(_max_prob(step_logits)))
    return end.astype(np.float32), gate, confidence, bool(np.all(choice == logits.shape[1] - 1))


def _max_prob(logits: np.ndarray) -> np.ndarray:
    """Per row, the softmax probability of the largest logit."""
    z = logits - logits.max(1, keepdims=True)
    return 1.0 / np.exp(z).sum(1)


VOTE_TOLERANCE = 1e-3  # board units: two members' anchor ends this close are the same end (LangUNetEnsemble too)


def vote(results: list[tuple]) -> tuple[np.ndarray, float, float, bool]:
    """An ensemble's anchor end from its members' (end, gate logit, confidence, on the table), as
    LangUNetEnsemble decides it: the end most members agree on (then the most probability), its
    confidence their probability on it over their number, the gate the mean of theirs, on the
    table as the chosen member says."""
    ends = np.stack([r[0] for r in results])  # (M, 2)
    conf = np.array([r[2] for r in results])  # (M,)
    same = np.abs(ends[:, None] - ends[None]).max(-1) < VOTE_TOLERANCE  # (M, M)
    support = (same * conf[None]).sum(1)  # (M,)
    pick = int(np.argmax(same.sum(1) + support / len(results)))
    gate = float(np.mean([r[1] for r in results]))
    return ends[pick], gate, float(support[pick] / len(results)), bool(results[pick][3])
