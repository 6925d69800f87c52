"""Lang-UNet inference in numpy: the same forward pass as model/lang_unet.py for one instruction,
from the same checkpoint, without importing torch (a two-second import, most of a cold start).

Only inference, batch 1, no dropout. `supports(config)` says whether a checkpoint's config is
one this module computes; anything else loads in torch as before. tests/test_np_runtime.py holds
it to the torch model's outputs on the shipped weights.
"""

from __future__ import annotations

from typing import Mapping, NamedTuple

import numpy as np

from .np_anchor_end import anchor_end, vote
from .np_start_relation import start_scores

UNSUPPORTED: dict = {}  # config values this module does not compute
_MIRRORS = ((), (-1,), (-2,), (-1, -2))  # as given, mirrored in x, in y, in both (as lang_unet.py)


def supports(config: Mapping) -> bool:
    return all(config.get(k) != v for k, v in UNSUPPORTED.items()) and config.get("refine") in ("none", "exact", "learned")


class NpOutput(NamedTuple):
    start: np.ndarray  # (2,) board
    end: np.ndarray  # (2,)
    attention: np.ndarray  # (heads, T)
    heat_start: np.ndarray  # (H, W)
    heat_end: np.ndarray  # (H, W)
    end_mass: float | None = None  # end_anchor: the probability of the anchor end, when it is the one used
    end_on_table: bool = False  # that end is a place on the table (both anchors the table's centre)


# ---------------------------------------------------------------- layers (channels first, batch 1)

def elu(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0)))


def softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    e = np.exp(x - x.max(axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


def log_softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    m = x.max(axis=axis, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(axis=axis, keepdims=True))


def conv2d(x: np.ndarray, w: np.ndarray, b: np.ndarray | None, stride: int = 1, pad: int = 0) -> np.ndarray:
    """x (C, H, W), w (O, C, k, k) -> (O, H', W'), as torch's Conv2d (cross-correlation)."""
    c, h, wd = x.shape
    k = w.shape[-1]
    xp = np.pad(x, ((0, 0), (pad, pad), (pad, pad)))
    oh, ow = (h + 2 * pad - k) // stride + 1, (wd + 2 * pad - k) // stride + 1
    cols = np.empty((c, k, k, oh, ow), dtype=x.dtype)
    for i in range(k):
        for j in range(k):
            cols[:, i, j] = xp[:, i:i + stride * (oh - 1) + 1:stride, j:j + stride * (ow - 1) + 1:stride]
    out = np.tensordot(w, cols, axes=([1, 2, 3], [0, 1, 2]))  # (O, oh, ow)
    return out if b is None else out + b[:, None, None]


def conv_transpose2d(x: np.ndarray, w: np.ndarray, b: np.ndarray, stride: int, pad: int,
                     output_size: tuple[int, int]) -> np.ndarray:
    """x (C, H, W), w (C, O, k, k) -> (O, *output_size), as torch's ConvTranspose2d(output_size=...)."""
    c, h, wd = x.shape
    k = w.shape[-1]
    y = np.tensordot(w, x, axes=([0], [0]))  # (O, k, k, H, W): each input pixel's stamp
    full = np.zeros((w.shape[1], (h - 1) * stride + k, (wd - 1) * stride + k), dtype=x.dtype)
    for i in range(k):
        for j in range(k):
            full[:, i:i + stride * (h - 1) + 1:stride, j:j + stride * (wd - 1) + 1:stride] += y[:, i, j]
    oh, ow = output_size
    out = np.zeros((w.shape[1], oh, ow), dtype=x.dtype)  # output_padding reads as zeros past the stamp
    part = full[:, pad:pad + oh, pad:pad + ow]
    out[:, :part.shape[1], :part.shape[2]] = part
    return out + b[:, None, None]


def lstm_direction(x: np.ndarray, w_ih, w_hh, b_ih, b_hh, reverse: bool) -> np.ndarray:
    """x (T, in) -> (T, hidden); torch's gate order i, f, g, o."""
    t_len, hid = x.shape[0], w_hh.shape[1]
    gates_x = x @ w_ih.T + (b_ih + b_hh)  # (T, 4h)
    h, c = np.zeros(hid, x.dtype), np.zeros(hid, x.dtype)
    out = np.empty((t_len, hid), x.dtype)
    for t in (range(t_len - 1, -1, -1) if reverse else range(t_len)):
        g = gates_x[t] + w_hh @ h
        i, f, gg, o = 1 / (1 + np.exp(-g[:hid])), 1 / (1 + np.exp(-g[hid:2 * hid])), np.tanh(g[2 * hid:3 * hid]), \
            1 / (1 + np.exp(-g[3 * hid:]))
        c = f * c + i * gg
        h = o * np.tanh(c)
        out[t] = h
    return out


# ---------------------------------------------------------------- the network

class NpLangUNet:
    """One Lang-UNet (or an ensemble: `members` state dicts) from a checkpoint's config and weights."""

    def __init__(self, config: Mapping, states: list[Mapping[str, np.ndarray]]):
        if not supports(config):
            raise ValueError("this config needs the torch model")
        self.c = dict(config)
        self.states = [{k: np.asarray(v, dtype=np.float32) for k, v in s.items()} for s in states]
        # the mirror tables (token id -> id) as indices, once (tta_mirror reads them every call)
        self.swaps = [{k: np.asarray(s[k], dtype=np.int64) for k in ("swap_x", "swap_y") if k in s} for s in states]
        c = self.c
        w, h, cell = c["grid_width"], c["grid_height"], c["grid_cell"]
        cx = (np.arange(w) - (w - 1) / 2) * cell  # grid origin (0, 0): the checkpoints' grid
        cy = ((h - 1) / 2 - np.arange(h)) * cell
        self.centres = np.stack(np.meshgrid(cx, cy, indexing="xy")).astype(np.float32)  # (2, H, W): x, y

    def _encode(self, p, tokens: np.ndarray):
        c = self.c
        emb = p["encoder.embed.weight"][tokens]  # (T, D)
        h = emb
        for layer in range(c["lstm_layers"]):
            outs = []
            for rev, sfx in ((False, ""), (True, "_reverse")):
                key = f"encoder.lstm.{{}}_l{layer}{sfx}"
                outs.append(lstm_direction(h, p[key.format("weight_ih")], p[key.format("weight_hh")],
                                           p[key.format("bias_ih")], p[key.format("bias_hh")], rev))
            h = np.concatenate(outs, 1)  # (T, 2h)
        energy = _conv1d(h.T, p["encoder.score.weight"], p["encoder.score.bias"], c["attn_kernel"] // 2)  # (heads, T)
        k = c.get("relation_window", 0)
        if k:  # the relation heads scored from the token embeddings (see model/config.py)
            first = c["heads"] - p["encoder.score_words.weight"].shape[0]
            energy = np.concatenate([energy[:first], _conv1d(emb.T, p["encoder.score_words.weight"],
                                                            p["encoder.score_words.bias"], k // 2)], 0)
        attn = softmax(energy, -1)  # (heads, T); one unpadded sentence
        return attn @ emb, attn @ h, attn, emb, h  # (heads, D), (heads, 2h), (heads, T), (T, D), (T, 2h)

    def _maps(self, p, tokens, x, s, f):
        c = self.c
        heads, context, attn, emb, states = self._encode(p, tokens)
        sel1 = p["select_start.weight"] @ heads[0] + p["select_start.bias"]  # (N_o,)
        sel2 = p["select_anchor.weight"] @ heads[1] + p["select_anchor.bias"]
        u1 = np.tensordot(sel1, x, axes=(0, 0))[None]  # (1, H, W)
        u2 = np.tensordot(sel2, x, axes=(0, 0))[None]
        local = [u1, u2, s] + ([f] if c["offset_channels"] else [])
        second = c.get("second_anchor", False)  # head 3 picks a second anchor (see model/config.py)
        rel = (heads if c.get("relation_source", "embeddings") == "embeddings" else context)[3 if second else 2:].reshape(-1)
        k = c.get("gated_anchor", 0)
        g = p["gate.weight"] @ rel + p["gate.bias"] if k else None  # (K,) or (2K,)
        if g is not None:
            local.append(u2 * g[:k, None, None])
        if second:
            sel3 = p["select_anchor2.weight"] @ heads[2] + p["select_anchor2.bias"]
            u3 = np.tensordot(sel3, x, axes=(0, 0))[None]  # (1, H, W)
            local.append(u3)
            if g is not None:
                local.append(u3 * g[k:, None, None])
        hh, ww = x.shape[1:]
        if c.get("anchor_lines"):  # each anchor map's row and column maxima, spread back along them
            for u in [u2] + ([u3] if second else []):
                local += [np.broadcast_to(u.max(2, keepdims=True), u.shape), np.broadcast_to(u.max(1, keepdims=True), u.shape)]
        v = np.concatenate(local + [np.broadcast_to(rel[:, None, None], (rel.size, hh, ww))], 0)
        pad = c["kernel"] // 2
        sizes, skips, z = [], [], v
        for i in range(c["depth"]):
            sizes.append(z.shape[1:])
            z = elu(conv2d(z, p[f"unet.down.{i}.weight"], p[f"unet.down.{i}.bias"], 2, pad))
            skips.append(z)
        skips.pop()
        for i in range(c["depth"]):
            z = elu(conv_transpose2d(z, p[f"unet.up.{i}.weight"], p[f"unet.up.{i}.bias"], 2, pad, sizes[-1 - i]))
            if skips:
                z = np.concatenate([z, skips.pop()], 0)
        z = np.concatenate([z] + local, 0)
        if c["full_res_head"]:
            z = elu(conv2d(z, p["head_conv.weight"], p["head_conv.bias"], 1, pad))
        o = conv2d(z, p["out.weight"], p["out.bias"])  # (n_out, H, W)
        feat = np.concatenate([z, u1, u2], 0)  # the anchor end's and start relation's features: see lang_unet.py
        if c.get("start_relation"):  # a score per card added to the start logits (model/start_relation.py)
            o[0] += start_scores(p, states, emb, feat, x, s, f, self.centres, c["grid_cell"])
        return o, attn, feat, rel, (states, emb)

    def _mirrored(self, p, swaps, tokens, x, s, f):
        """(mean log-probabilities (2, HW) over the scene as given and mirrored, the unmirrored
        maps): the grid is symmetric about the board centre, so a mirror is a flip of the raster,
        with the direction words swapped and the x or y offsets negated."""
        total, first = 0.0, None
        for axes in _MIRRORS:
            t, xx, ss, ff = tokens, x, s, f
            if axes:
                xx, ss, ff = (np.ascontiguousarray(np.flip(a, axes)) for a in (x, s, f))
                if -1 in axes:
                    t, ff[0] = swaps["swap_x"][t], -ff[0]
                if -2 in axes:
                    t, ff[1] = swaps["swap_y"][t], -ff[1]
            maps = self._maps(p, t, xx, ss, ff)
            lg = maps[0][:2]
            lg = np.flip(lg, axes) if axes else lg
            total = total + log_softmax(lg.reshape(2, -1), -1)
            first = first or maps
        return total / len(_MIRRORS), first

    def _coords(self, f: np.ndarray, o: np.ndarray) -> np.ndarray:
        """(2 maps, 2 xy, H, W) board point each cell stands for."""
        half = self.c["grid_cell"] / 2
        base = np.broadcast_to(self.centres, (2,) + self.centres.shape)
        if self.c["refine"] == "exact":
            coords = base + (f * half)[None]
        elif self.c["refine"] == "learned":
            coords = base + np.tanh(o[2:6]).reshape(2, 2, *o.shape[1:]) * half
        else:
            coords = base.copy()
        if self.c.get("end_offset"):
            coords = np.stack([coords[0], base[1] + np.tanh(o[-2:]) * half])
        return coords

    def __call__(self, tokens: np.ndarray, x: np.ndarray, s: np.ndarray, f: np.ndarray) -> NpOutput:
        """tokens (T,) ids; X (N_o, H, W), S (1, H, W), F (2, H, W) float32."""
        total, every = None, []
        for p, swaps in zip(self.states, self.swaps):
            if self.c.get("tta_mirror"):
                logits, maps = self._mirrored(p, swaps, tokens, x, s, f)
            else:
                maps = self._maps(p, tokens, x, s, f)
                logits = maps[0][:2].reshape(2, -1)
            logp = log_softmax(logits, -1)  # (2, HW)
            total = logp if total is None else total + logp
            every.append(maps)
        o, attn = every[0][:2]
        prob = softmax(total / len(self.states), -1)  # (2, HW)
        coords = self._coords(f, o).reshape(2, 2, -1)  # (map, xy, HW)
        if self.c["decode"] == "softargmax":
            points = np.einsum("kp,kcp->kc", prob, coords)
        else:
            peak = prob.argmax(-1)
            points = np.stack([coords[k, :, peak[k]] for k in range(2)])
        heat = prob.reshape(2, *x.shape[1:])
        end, mass, on_table = points[1], None, False
        if self.c.get("end_anchor"):  # each member's, then (an ensemble) the end most of them agree on
            point, gate, confidence, table = vote([
                anchor_end(p, feat, rel, s, f, self.centres, self.c["grid_cell"], (states, emb, x),
                           bool(self.c.get("anchor_lattice")), om[0])
                for p, (om, _, feat, rel, (states, emb)) in zip(self.states, every)])
            if gate > float(self.c.get("anchor_gate", 0.0)):
                end, mass, on_table = point, confidence, table
        return NpOutput(points[0], end, attn, heat[0], heat[1], mass, on_table)


def _conv1d(x: np.ndarray, w: np.ndarray, b: np.ndarray, pad: int) -> np.ndarray:
    """x (C, T), w (O, C, k) -> (O, T'), as torch's Conv1d."""
    k = w.shape[-1]
    xp = np.pad(x, ((0, 0), (pad, pad)))
    t_out = xp.shape[1] - k + 1
    cols = np.stack([xp[:, j:j + t_out] for j in range(k)], 1)  # (C, k, T')
    return np.tensordot(w, cols, axes=([1, 2], [0, 1])) + b[:, None]
