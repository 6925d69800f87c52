"""An ensemble's instruction encoders computed as one, for sentences without padding (one
instruction at inference): the members' embedding tables side by side, every member's BiLSTM
direction a block of one batched recurrence (one small matrix product per step for all of them),
their attention convolutions one grouped convolution.

A BiLSTM on a short sentence is mostly fixed cost per call; torch's LSTM run once per member and
direction cost ~2 ms of a ~10 ms ensemble forward here, and one block-diagonal nn.LSTM of all
members was no faster (its weights, mostly zeros, are 5x the real ones). The same numbers as the
members' own encoders to float rounding (tests/test_model.py); padded batches go to the members.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def supports(members) -> bool:
    """Members without word-level relation heads (relation_window 0), as Stacked computes them."""
    return all(m.encoder.score_words is None for m in members)


class StackedEncoder:
    def __init__(self, members):
        encs = [m.encoder for m in members]
        self.n = len(encs)
        lstm0 = encs[0].lstm
        self.h, self.layers = lstm0.hidden_size, lstm0.num_layers
        self.embed = torch.cat([e.embed.weight.detach() for e in encs], 1)  # (V, M*D)
        self.w_ih, self.w_hh, self.bias = [], [], []  # per layer: (2M, in, 4h), (2M, h, 4h) numpy, (2M, 1, 4h)
        for layer in range(self.layers):
            blocks = [(e.lstm, sfx) for sfx in ("", "_reverse") for e in encs]  # forward members, then backward
            name = f"_l{layer}"
            self.w_ih.append(torch.stack([getattr(l, "weight_ih" + name + s).detach().t() for l, s in blocks]))
            self.w_hh.append(torch.stack([getattr(l, "weight_hh" + name + s).detach().t() for l, s in blocks])
                             .numpy())  # the steps run in numpy (recurrence)
            self.bias.append(torch.stack([(getattr(l, "bias_ih" + name + s) + getattr(l, "bias_hh" + name + s))
                                          .detach()[None] for l, s in blocks]))
        self.score_w = torch.cat([e.score.weight.detach() for e in encs])  # (M*heads, 2h, k)
        self.score_b = torch.cat([e.score.bias.detach() for e in encs])
        self.pad = encs[0].score.padding

    def _bilstm(self, x: torch.Tensor) -> torch.Tensor:
        """x (M, B, T, in), member m's inputs -> each member's BiLSTM output (M, B, T, 2h)."""
        m, b, t, _ = x.shape
        h = self.h
        for layer in range(self.layers):
            xin = torch.cat([x, x]).reshape(2 * m, b * t, -1)  # both directions read the same inputs
            proj = torch.baddbmm(self.bias[layer], xin, self.w_ih[layer]).view(2 * m, b, t, 4 * h)
            proj = torch.cat([proj[:m], proj[m:].flip(2)])  # step s: forward reads t = s, backward t = T-1-s
            seq = torch.from_numpy(recurrence(proj.numpy(), self.w_hh[layer]))  # (2M, B, T, h)
            x = torch.cat([seq[:m], seq[m:].flip(2)], -1)  # (M, B, T, 2h): [forward; backward]
        return x

    def __call__(self, tokens: torch.Tensor, token_mask: torch.Tensor):
        """(heads (B, M, heads, D), context (B, M, heads, 2h), attention (B, M, heads, T), token
        embeddings (M, B, T, D), BiLSTM outputs (M, B, T, 2h)); tokens without padding only."""
        b, t = tokens.shape
        n = self.n
        emb = F.embedding(tokens, self.embed).view(b, t, n, -1).permute(2, 0, 1, 3)  # (M, B, T, D)
        hs = self._bilstm(emb)  # (M, B, T, 2h)
        hm = hs.permute(1, 0, 3, 2).reshape(b, -1, t)  # (B, M*2h, T)
        energy = F.conv1d(hm, self.score_w, self.score_b, padding=self.pad, groups=n).view(b, n, -1, t)
        attn = torch.softmax(energy, -1)  # (B, M, heads, T)
        heads = attn @ emb.transpose(0, 1)  # (B, M, heads, D)
        context = attn @ hs.transpose(0, 1)  # (B, M, heads, 2h)
        return heads, context, attn, emb, hs


def recurrence(proj: np.ndarray, w_hh: np.ndarray) -> np.ndarray:
    """The LSTM steps of every block at once: proj (N, B, T, 4h) the input projections with both
    biases, in step order; w_hh (N, h, 4h) -> hidden states (N, B, T, h). In numpy because at batch
    1 each step is a dozen ops on a few hundred numbers, so the per-op cost is the time: 1-2 us
    in numpy against 5-10 us in torch here (the BiLSTMs: 4.8 -> 3.6 ms of a 13 ms Blocks forward)."""
    n, b, t, four_h = proj.shape
    h = four_h // 4
    state = np.zeros((n, b, h), np.float32)
    cell = np.zeros((n, b, h), np.float32)
    out = np.empty((n, b, t, h), np.float32)
    with np.errstate(over="ignore"):  # exp(-x) of a large negative gate is inf, and its sigmoid exactly 0
        for s in range(t):
            gates = proj[:, :, s] + state @ w_hh  # (N, B, 4h); torch's gate order: input, forget, cell, output
            sig = 1.0 / (1.0 + np.exp(-gates))
            cell = sig[..., h:2 * h] * cell + sig[..., :h] * np.tanh(gates[..., 2 * h:3 * h])
            state = sig[..., 3 * h:] * np.tanh(cell)
            out[:, :, s] = state
    return out
