"""Attention over a sentence's tokens, in numpy, as the heads of model/start_relation.py and
model/anchor_end.py compute it in torch (a width-3 Conv1d scoring each token, then a softmax)."""

from __future__ import annotations

import numpy as np


def token_attention(states: np.ndarray, w: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """(K, T) attention of K heads over one unpadded sentence: states (T, C) BiLSTM outputs, w (K, C, 3)
    and bias (K,) the Conv1d (zero padding of one token each side, as torch's padding=1)."""
    padded = np.pad(states, ((1, 1), (0, 0)))  # (T + 2, C)
    t_len = states.shape[0]
    energy = sum(padded[j:j + t_len] @ w[:, :, j].T for j in range(w.shape[-1])).T + bias[:, None]  # (K, T)
    attn = np.exp(energy - energy.max(1, keepdims=True))
    return attn / attn.sum(1, keepdims=True)
