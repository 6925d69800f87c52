"""An ensemble's members computed side by side: each convolution of all members is one grouped
convolution, so an ensemble costs little more than one model (most of a small network's time on a
CPU is the per-call overhead, not the arithmetic).

The same numbers as running the members one after another (tests/test_model.py checks it); the
instruction encoders run as one too (stacked_encoder.py). Used by `LangUNetEnsemble` for
configs that set only the fields in _HANDLED (not tta_mirror); the card model's start relation and
anchor end (_HEADS) stay each member's own code, fed by `features`.
"""

from __future__ import annotations

from dataclasses import fields

import torch
import torch.nn.functional as F

from . import stacked_encoder
from .config import LangUNetConfig
from .stacked_encoder import StackedEncoder

# the config fields this module computes (or that do not touch the maps it makes); a field not
# named here, a new one included, sends a config that sets it to the members' own code
_HANDLED = {"vocab_size", "n_identities", "grid_width", "grid_height", "grid_cell", "embed_dim", "lstm_hidden",
            "lstm_layers", "heads", "attn_kernel", "channels", "depth", "kernel", "dropout", "offset_channels",
            "refine", "full_res_head", "decode", "gated_anchor", "relation_source", "relation_window", "end_offset",
            "second_anchor", "anchor_lines"}


# heads the members compute themselves from what `features` gives them (LangUNet.add_start_relation,
# LangUNet.with_anchor_end): the card model's
_HEADS = {"end_anchor", "anchor_named", "anchor_context", "anchor_self", "anchor_gate", "anchor_lattice",
          "start_relation"}


def supports(c: LangUNetConfig, heads: bool = False) -> bool:
    """Whether `score_maps` computes this config (with `heads`: whether `features` gives what the
    members' own start relation and anchor end need)."""
    known = _HANDLED | _HEADS if heads else _HANDLED
    return all(f.name in known or getattr(c, f.name) == f.default for f in fields(c))


class Stacked:
    """The members' weights, stacked once (the ensemble is evaluated, never trained)."""

    def __init__(self, members):
        self.members = list(members)
        self.config: LangUNetConfig = self.members[0].config
        m0 = self.members[0]
        self.encoder = StackedEncoder(self.members) if stacked_encoder.supports(self.members) else None

        def cat(get):  # along dim 0: a grouped convolution's weights (a transposed one's input channels)
            return torch.cat([get(m).detach() for m in self.members])

        def stack(get):
            return torch.stack([get(m).detach() for m in self.members])

        self.select = [(stack(lambda m, n=n: getattr(m, n).weight), stack(lambda m, n=n: getattr(m, n).bias))
                       for n in ("select_start", "select_anchor", "select_anchor2") if getattr(m0, n) is not None]
        self.gate = (stack(lambda m: m.gate.weight), stack(lambda m: m.gate.bias)) if m0.gate is not None else None
        self.n_v = m0.unet.down[0].in_channels - self.n_constant()  # V's own channels, before the tiled ones
        # the tiled channels' taps as (M, C_c, O*k*k): one batched product per call (laid out per
        # call, this copy was 1.6 ms of a 12 ms forward)
        w_c = stack(lambda m: m.unet.down[0].weight[:, self.n_v:])  # (M, O, C_c, k, k)
        self.first = (cat(lambda m: m.unet.down[0].weight[:, :self.n_v]),
                      w_c.transpose(1, 2).reshape(len(self.members), w_c.shape[2], -1).contiguous(),
                      cat(lambda m: m.unet.down[0].bias))
        self.k = w_c.shape[-1]
        self.down = [(cat(lambda m, i=i: m.unet.down[i].weight), cat(lambda m, i=i: m.unet.down[i].bias))
                     for i in range(1, len(m0.unet.down))]
        self.up = [(cat(lambda m, i=i: m.unet.up[i].weight), cat(lambda m, i=i: m.unet.up[i].bias))
                   for i in range(len(m0.unet.up))]
        # the layers on the smallest maps (2x2, 1x1) as matrices: a grouped convolution there is mostly
        # fixed cost (0.1-0.4 ms a call here), a batched product much less (the forward: 7.6 -> 7.1 ms
        # median); the same linear map, found by convolving the unit inputs
        self.sizes = [(self.config.grid_height, self.config.grid_width)]
        for _ in m0.unet.down:
            self.sizes.append(tuple(-(-d // 2) for d in self.sizes[-1]))
        n, p = len(self.members), self.config.kernel // 2
        with torch.no_grad():
            self.down_maps = [
                _as_matrix(lambda x, w=wt: F.conv2d(x, w, None, 2, p, groups=n), wt.shape[1], n,
                           self.sizes[i + 1], wt.shape[0] // n, self.sizes[i + 2], bs)
                for i, (wt, bs) in enumerate(self.down)]
            self.up_maps, self.up_padding = [], []  # the transposed layers' output_padding, for the grid's sizes
            for i, (wt, bs) in enumerate(self.up):
                hw_in, hw_out = self.sizes[-1 - i], self.sizes[-2 - i]
                self.up_padding.append([hw_out[j] - ((hw_in[j] - 1) * 2 - 2 * p + self.k) for j in range(2)])
                layer = (lambda x, w=wt, e=self.up_padding[-1]: F.conv_transpose2d(x, w, None, 2, p, e, groups=n))
                self.up_maps.append(_as_matrix(layer, wt.shape[0] // n, n, hw_in, wt.shape[1], hw_out, bs))
        self.head = ((cat(lambda m: m.head_conv.weight).contiguous(memory_format=torch.channels_last),
                      cat(lambda m: m.head_conv.bias))
                     if m0.head_conv is not None else None)
        self.out = (cat(lambda m: m.out.weight), cat(lambda m: m.out.bias))

    def n_constant(self) -> int:
        c = self.config
        rel_dim = c.embed_dim if c.relation_source == "embeddings" else 2 * c.lstm_hidden
        return c.n_relation_heads * rel_dim

    def score_maps(self, tokens, token_mask, x, s, f):
        """(mean log-probabilities (B, 2, H, W), the first member's raw output and attention)."""
        o, attn = self.features(tokens, token_mask, x, s, f)[:2]
        b, n, _, h, w = o.shape
        logp = torch.log_softmax(o[:, :, :2].flatten(3), -1).mean(1).view(b, 2, h, w)
        return logp, o[:, 0], attn[:, 0]

    def features(self, tokens, token_mask, x, s, f, named: bool = False) -> tuple:
        """Each member's raw head output (B, M, n_out, H, W) and attention (B, M, heads, T); with
        `named`, also what its start relation and anchor end read, as LangUNet._maps gives them:
        the last feature map with U1 and U2 (B, M, C' + 2, H, W), the relation heads (B, M, R*D),
        BiLSTM outputs (M, B, T, 2h) and token embeddings (M, B, T, D)."""
        c, n = self.config, len(self.members)
        b, _, h, w = x.shape
        if self.encoder is not None and bool(token_mask.all()):
            heads, context, attn, emb, states = self.encoder(tokens, token_mask)  # (B, M, heads, D), ...
        else:
            enc = [m.encoder(tokens, token_mask, states=True) for m in self.members]
            heads = torch.stack([e[0] for e in enc], 1)  # (B, M, heads, D)
            context = torch.stack([e[1] for e in enc], 1)  # (B, M, heads, 2h)
            attn = torch.stack([e[2] for e in enc], 1)  # (B, M, heads, T)
            emb, states = torch.stack([e[3] for e in enc]), torch.stack([e[4] for e in enc])  # (M, B, T, .)
        u = [torch.einsum("bnhw,bmn->bmhw", x, torch.einsum("bmd,mnd->bmn", heads[:, :, k], wt) + bias)
             for k, (wt, bias) in enumerate(self.select)]  # U1, U2 (, U3): (B, M, H, W) each
        local = [u[0][:, :, None], u[1][:, :, None], s[:, None].expand(b, n, 1, h, w)]
        if c.offset_channels:
            local.append(f[:, None].expand(b, n, 2, h, w))
        first_rel = 3 if c.second_anchor else 2
        rel = (heads if c.relation_source == "embeddings" else context)[:, :, first_rel:].reshape(b, n, -1)  # (B, M, R)
        g = None
        if self.gate is not None:
            g = torch.einsum("bmr,mkr->bmk", rel, self.gate[0]) + self.gate[1]  # (B, M, K or 2K)
            local.append(u[1][:, :, None] * g[:, :, :c.gated_anchor, None, None])
        if c.second_anchor:
            local.append(u[2][:, :, None])
            if g is not None:
                local.append(u[2][:, :, None] * g[:, :, c.gated_anchor:, None, None])
        if c.anchor_lines:
            for a in u[1:]:
                local += [a.amax(-1, keepdim=True).expand(-1, -1, h, w)[:, :, None],
                          a.amax(-2, keepdim=True).expand(-1, -1, h, w)[:, :, None]]
        v = torch.cat(local, 2)  # (B, M, C_local, H, W)
        feat = self._unet(v.reshape(b, -1, h, w), rel, n)  # (B, M*C, H, W)
        feat = torch.cat([feat.view(b, n, -1, h, w), v], 2).reshape(b, -1, h, w)
        if self.head is not None:  # channels-last: mkldnn's grouped 5x5 on this map runs ~3x faster
            feat = feat.contiguous(memory_format=torch.channels_last)
            feat = F.elu(F.conv2d(feat, *self.head, padding=c.kernel // 2, groups=n))
        o = F.conv2d(feat, *self.out, groups=n).view(b, n, -1, h, w)  # (B, M, n_out, H, W)
        if not named:
            return o, attn
        feat = torch.cat([feat.reshape(b, n, -1, h, w), u[0][:, :, None], u[1][:, :, None]], 2)  # (B, M, C' + 2, H, W)
        return o, attn, feat, rel, states, emb

    def _unet(self, v, rel, n):
        """The members' U-Nets as grouped convolutions (the layout of UNet.forward, member-major)."""
        c = self.config
        b, p = v.shape[0], c.kernel // 2
        w_v, w_c, bias = self.first
        k = self.k
        w_const = torch.bmm(rel.transpose(0, 1), w_c).transpose(0, 1)  # (B, M, C*k*k): the tiled channels' taps
        ones = v.new_ones(1, b * n, *v.shape[-2:])
        tiled = F.conv2d(ones, w_const.reshape(-1, 1, k, k), stride=2, padding=p, groups=b * n)
        tiled = tiled.view(b, -1, *self.sizes[1])  # (B, M*C, ceil(H/2), ceil(W/2))
        z = F.elu(F.conv2d(v, w_v, bias, 2, p, groups=n) + tiled)
        skips = [z]
        for (wt, bs), mat in zip(self.down, self.down_maps):
            z = F.elu(_apply(mat, z, n) if mat is not None else F.conv2d(z, wt, bs, 2, p, groups=n))
            skips.append(z)
        skips.pop()
        for (wt, bs), mat, extra in zip(self.up, self.up_maps, self.up_padding):
            if mat is not None:
                z = F.elu(_apply(mat, z, n))
            else:
                z = F.elu(F.conv_transpose2d(z, wt, bs, 2, p, extra, groups=n))
            if skips:
                skip = skips.pop()
                z = torch.cat([z.view(b, n, -1, *z.shape[-2:]), skip.view(b, n, -1, *skip.shape[-2:])], 2)
                z = z.reshape(b, -1, *z.shape[-2:])
        return z


_MAX_MATRIX = 1 << 17  # entries per member; larger layers stay convolutions (the matrix's memory would cost)


def _as_matrix(layer, c_in: int, n: int, hw_in, c_out: int, hw_out, bias: torch.Tensor):
    """A grouped layer of n members (`layer`: input (N, n*c_in, h, w) -> output, without bias) as
    (member matrices (n, c_in*h*w, c_out*h'*w'), bias (n, 1, c_out*h'*w'), hw_out), or None when a
    member's matrix would be large. The matrix is the layer applied to every unit input."""
    n_in, n_out = c_in * hw_in[0] * hw_in[1], c_out * hw_out[0] * hw_out[1]
    if n_in * n_out > _MAX_MATRIX:
        return None
    basis = torch.eye(n_in).view(n_in, c_in, *hw_in).repeat(1, n, 1, 1)  # unit input j in every member
    out = layer(basis)  # (n_in, n*c_out, h', w')
    mat = out.reshape(n_in, n, n_out).transpose(0, 1).contiguous()
    full_bias = bias.view(n, c_out, 1).expand(n, c_out, hw_out[0] * hw_out[1]).reshape(n, 1, n_out)
    return mat, full_bias.contiguous(), tuple(hw_out)


def _apply(matrix, z: torch.Tensor, n: int) -> torch.Tensor:
    """A layer made by _as_matrix on z (B, n*c_in, h, w) -> (B, n*c_out, h', w')."""
    mat, bias, hw_out = matrix
    b = z.shape[0]
    out = torch.baddbmm(bias, z.reshape(b, n, -1).transpose(0, 1), mat)  # (n, B, c_out*h'*w')
    return out.transpose(0, 1).reshape(b, -1, *hw_out)
