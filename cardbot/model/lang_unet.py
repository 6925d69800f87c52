"""Lang-UNet (paper Section IV, Fig. 3): instruction + rasterised scene -> start and end points.

tokens -> embedding -> 2-layer BiLSTM -> Conv1d -> 4 attention heads (softmax over real tokens)
head j embedding  e_j = sum_i a_ij * emb_i
e_1, e_2 -> Linear -> N_o -> correlated with X per pixel -> U1, U2 (which object; which anchor)
V = [U1; U2; S; e_3 tiled; e_4 tiled] -> U-Net (4 x Conv5x5 stride 2 + ELU down, 4 transposed
up with skips) -> Conv1x1 -> 2 maps -> spatial softmax -> soft-argmax -> start, end (board).

Differences from the paper are config flags; the paper's version is
`LangUNetConfig(offset_channels=False, refine="none", full_res_head=False, decode="softargmax")`
(and TrainConfig(ce_weight=0, lr_schedule="constant") for the paper's loss and optimiser).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from .anchor_end import AnchorEnd, AnchorEndOutput, cell_positions
from . import stacked
from .config import LangUNetConfig
from .np_anchor_end import VOTE_TOLERANCE  # one tolerance for both runtimes' vote
from .start_relation import StartRelation, table_cards

__all__ = ["LangUNet", "LangUNetConfig", "LangUNetEnsemble", "LangUNetOutput"]


class LangUNetOutput(NamedTuple):
    start: torch.Tensor  # (B, 2) board units
    end: torch.Tensor  # (B, 2) board units
    attention: torch.Tensor  # (B, heads, T), zero on padding
    heat_start: torch.Tensor  # (B, H, W) spatial softmax of the start map
    heat_end: torch.Tensor  # (B, H, W)
    logits: torch.Tensor  # (B, 2, H, W) before the softmax (for an optional cell loss)
    end_coords: torch.Tensor | None = None  # (B, 2, H, W) the board point each cell stands for in the
    #                                         end map (for a loss on the label's cell)
    anchor: AnchorEndOutput | None = None  # config.end_anchor: the end read off the cards (training:
    #                                        `end` stays the heat map's; inference: the gate's choice)
    raw: torch.Tensor | None = None  # config.end_anchor: the head's raw output (B, n_out, H, W) of the
    #                                  scene as given (an ensemble decodes its mean map with member 0's)


class InstructionEncoder(nn.Module):
    """Embedding -> BiLSTM -> Conv1d attention; returns per-head embeddings and attention."""

    def __init__(self, c: LangUNetConfig):
        super().__init__()
        self.embed = nn.Embedding(c.vocab_size, c.embed_dim, padding_idx=0)
        self.drop = nn.Dropout(c.dropout)
        self.lstm = nn.LSTM(c.embed_dim, c.lstm_hidden, num_layers=c.lstm_layers, batch_first=True,
                            bidirectional=True, dropout=c.dropout if c.lstm_layers > 1 else 0.0)
        self.score = nn.Conv1d(2 * c.lstm_hidden, c.heads, c.attn_kernel, padding=c.attn_kernel // 2)
        k = c.relation_window
        if k < 0 or (k and k % 2 == 0):
            raise ValueError(f"relation_window must be 0 or an odd width, not {k}")
        self.first_relation = c.heads - c.n_relation_heads
        self.score_words = nn.Conv1d(c.embed_dim, c.n_relation_heads, k, padding=k // 2) if k else None

    def forward(self, tokens: torch.Tensor, token_mask: torch.Tensor, states: bool = False):
        """(heads (B, heads, D), context (B, heads, 2h), attention (B, heads, T)); with states, also
        the token embeddings (B, T, D) and BiLSTM outputs (B, T, 2h) (for the start relation)."""
        emb = self.drop(self.embed(tokens))  # (B, T, D)
        if bool(token_mask.all()):  # no padding (one sentence at inference): packing only costs time
            h, _ = self.lstm(emb)  # (B, T, 2h)
        else:
            lengths = token_mask.sum(1).clamp(min=1).cpu()  # (B,)
            packed = nn.utils.rnn.pack_padded_sequence(emb, lengths, batch_first=True, enforce_sorted=False)
            h, _ = self.lstm(packed)
            h, _ = nn.utils.rnn.pad_packed_sequence(h, batch_first=True, total_length=tokens.shape[1])  # (B, T, 2h)
        energy = self.score(h.transpose(1, 2))  # (B, heads, T)
        if self.score_words is not None:  # the relation heads from the words themselves
            energy = torch.cat([energy[:, :self.first_relation], self.score_words(emb.transpose(1, 2))], 1)
        energy = energy.masked_fill(~token_mask[:, None, :], float("-inf"))
        attn = torch.softmax(energy, dim=-1)  # (B, heads, T); padding gets exactly 0
        heads = attn @ emb  # (B, heads, D): weighted sums of token embeddings, as in the paper
        context = attn @ h  # (B, heads, 2h): the same weights over the BiLSTM outputs
        return (heads, context, attn, emb, h) if states else (heads, context, attn)


class UNet(nn.Module):
    """Stride-2 Conv5x5+ELU down `depth` times, transposed back up with skip concatenation."""

    def __init__(self, c_in: int, c: LangUNetConfig):
        super().__init__()
        k, ch, p = c.kernel, c.channels, c.kernel // 2
        self.down = nn.ModuleList(
            nn.Conv2d(c_in if i == 0 else ch, ch, k, stride=2, padding=p) for i in range(c.depth))
        self.up = nn.ModuleList(
            nn.ConvTranspose2d(ch if i == 0 else 2 * ch, ch, k, stride=2, padding=p) for i in range(c.depth))

    def forward(self, v: torch.Tensor, constant: torch.Tensor | None = None) -> torch.Tensor:
        """v (B, C_v, H, W); constant (B, C_c): channels that are the same at every cell (the tiled
        relation embeddings), the last C_c of the first convolution's inputs. Their part of that
        convolution is computed once per kernel tap (the same sum as on the tiled map, with the
        zero padding's effect at the border kept) instead of over a C_c-deep map."""
        sizes, skips, h = [], [], v
        for i, conv in enumerate(self.down):
            sizes.append(h.shape[-2:])
            if i == 0 and constant is not None:
                n_v = h.shape[1]
                b, o = constant.shape[0], conv.weight.shape[0]
                taps = conv.weight[:, n_v:].flatten(2)  # (C, C_c, k*k), a view (einsum copied it every call)
                w_const = (constant[:, None, None, :] @ taps).view(b, o, *conv.weight.shape[2:])  # (B, C, k, k)
                ones = h.new_ones(1, b, *h.shape[-2:])  # one plane per scene, convolved with its own taps
                tiled = F.conv2d(ones, w_const.reshape(b * o, 1, *w_const.shape[-2:]), stride=conv.stride,
                                 padding=conv.padding, groups=b).reshape(b, o, *(-(-n // 2) for n in h.shape[-2:]))
                h = F.elu(F.conv2d(h, conv.weight[:, :n_v], conv.bias, conv.stride, conv.padding) + tiled)
            else:
                h = F.elu(conv(h))  # (B, C, ceil(H/2), ceil(W/2))
            skips.append(h)
        skips.pop()  # the deepest map is h itself
        for i, conv in enumerate(self.up):
            h = F.elu(conv(h, output_size=sizes[-1 - i]))  # back to the size before that down step
            if skips:
                h = torch.cat([h, skips.pop()], 1)  # (B, 2C, ., .)
        return h  # (B, C, H, W)


class LangUNet(nn.Module):
    def __init__(self, config: LangUNetConfig):
        super().__init__()
        c = self.config = config
        if c.refine not in ("none", "exact", "learned"):
            raise ValueError(f"refine must be none, exact or learned, not {c.refine!r}")
        if c.heads < 4 or c.n_relation_heads < 2:
            raise ValueError("Lang-UNet needs at least 4 attention heads (5 with second_anchor)")
        if c.decode not in ("softargmax", "argmax"):
            raise ValueError(f"decode must be softargmax or argmax, not {c.decode!r}")
        if c.relation_source not in ("embeddings", "lstm"):
            raise ValueError(f"relation_source must be embeddings or lstm, not {c.relation_source!r}")
        self.encoder = InstructionEncoder(c)
        self.select_start = nn.Linear(c.embed_dim, c.n_identities)  # e_1 -> N_o
        self.select_anchor = nn.Linear(c.embed_dim, c.n_identities)  # e_2 -> N_o
        self.select_anchor2 = nn.Linear(c.embed_dim, c.n_identities) if c.second_anchor else None  # e_3 -> N_o
        n_anchors = 2 if c.second_anchor else 1
        n_offset = ((2 if c.offset_channels else 0) + c.gated_anchor * n_anchors + (n_anchors - 1)
                    + (2 * n_anchors if c.anchor_lines else 0))
        rel_dim = c.embed_dim if c.relation_source == "embeddings" else 2 * c.lstm_hidden
        n_rel = c.n_relation_heads * rel_dim  # e_3, e_4 (and any further heads) tiled
        self.unet = UNet(3 + n_offset + n_rel, c)
        n_local = 3 + n_offset  # U1, U2, S (, F, gated U2, U3, gated U3) skip straight to the head at full resolution
        self.gate = nn.Linear(n_rel, c.gated_anchor * n_anchors) if c.gated_anchor else None
        self.head_conv = (nn.Conv2d(c.channels + n_local, c.channels, c.kernel, padding=c.kernel // 2)
                          if c.full_res_head else None)
        n_out = 2 + (4 if c.refine == "learned" else 0) + (2 if c.end_offset else 0)
        n_feat = c.channels + (0 if c.full_res_head else n_local)
        self.out = nn.Conv2d(n_feat, n_out, 1)
        if (c.anchor_named or c.anchor_lattice or c.anchor_self) and not c.end_anchor:
            raise ValueError("anchor_named, anchor_lattice and anchor_self need end_anchor")
        if c.anchor_context and not c.anchor_named:
            raise ValueError("anchor_context needs anchor_named")
        named = (2 * c.lstm_hidden, c.embed_dim, c.n_identities) if c.anchor_named else None
        self.anchor_end = AnchorEnd(n_feat + 2, n_rel, c.grid_cell, named, c.anchor_lattice, c.anchor_self,
                                    c.anchor_context) if c.end_anchor else None
        self.start_relation = (StartRelation(n_feat + 2, 2 * c.lstm_hidden, c.embed_dim, c.n_identities, c.grid_cell)
                               if c.start_relation else None)
        grid = c.grid()
        cy, cx = torch.meshgrid(grid.centres_y(), grid.centres_x(), indexing="ij")  # (H, W) each
        self.register_buffer("centres", torch.stack([cx, cy]), persistent=False)  # (2, H, W)
        # token id -> id in the mirrored sentence ("left" <-> "right"); set by training from the
        # vocabulary, saved with the weights; identity until then
        self.register_buffer("swap_x", torch.arange(c.vocab_size))  # (V,)
        self.register_buffer("swap_y", torch.arange(c.vocab_size))  # (V,)

    def forward(self, tokens: torch.Tensor, token_mask: torch.Tensor, x: torch.Tensor,
                s: torch.Tensor, f: torch.Tensor) -> LangUNetOutput:
        """tokens (B, T) long, token_mask (B, T) bool, X (B, N_o, H, W), S (B, 1, H, W), F (B, 2, H, W)."""
        if self.anchor_end is None:
            logits, o, attn = self.score_maps(tokens, token_mask, x, s, f)
            return self.decode_maps(logits, o, attn, f)
        # with tta_mirror the heat maps are averaged over the mirrors; the anchor end reads the scene as
        # given (it chooses cards, not cells)
        if self.config.tta_mirror and not self.training:
            logits, o, attn, feat, rel, words = self._mirrored_mean(tokens, token_mask, x, s, f, features=True)
        else:
            o, attn, feat, rel, words = self._maps(tokens, token_mask, x, s, f, features=True)
            logits = o[:, :2]
        return self.with_anchor_end(logits, o, attn, feat, rel, words, token_mask, x, s, f)

    def with_anchor_end(self, logits, o, attn, feat, rel, words, token_mask, x, s, f) -> LangUNetOutput:
        """The maps decoded and the anchor end read, from what `_maps(..., features=True)` gives (or
        an ensemble's side-by-side pass, model/stacked.py, gives for each member)."""
        out = self.decode_maps(logits, o, attn, f)
        occupied, positions = cell_positions(self.centres, f, s, self.config.grid_cell)
        named = (words[0], words[1], token_mask, x) if self.config.anchor_named else None
        # (anchor_self reads the start map of the scene as given, as the anchors are chosen on it)
        a = self.anchor_end(feat, rel, occupied, positions, hard=not self.training, words=named, start_logits=o[:, 0])
        end = out.end if self.training else torch.where((a.gate_logit > self.config.anchor_gate)[:, None], a.end, out.end)
        return out._replace(end=end, anchor=a, raw=o)

    def score_maps(self, tokens, token_mask, x, s, f) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(logits (B, 2, H, W), raw head output (B, n_out, H, W), attention (B, heads, T))."""
        if not (self.config.tta_mirror and not self.training):
            o, attn = self._maps(tokens, token_mask, x, s, f)
            return o[:, :2], o, attn
        return self._mirrored_mean(tokens, token_mask, x, s, f)

    def decode_maps(self, logits, o, attn, f) -> LangUNetOutput:
        """Spatial softmax, then soft-argmax (training, or decode=softargmax) or the peak cell."""
        b, _, h, w = logits.shape
        prob = torch.softmax(logits.reshape(b, 2, h * w), -1)  # (B, 2, HW)
        coords = self._coords(f, o).reshape(b, 2, 2, h * w)  # (B, map, xy, HW)
        if self.training or self.config.decode == "softargmax":
            points = torch.einsum("bkp,bkcp->bkc", prob, coords)  # (B, 2, 2)
        else:
            peak = prob.argmax(-1)  # (B, 2)
            points = torch.gather(coords, 3, peak[:, :, None, None].expand(b, 2, 2, 1))[..., 0]  # (B, 2, 2)
        heat = prob.view(b, 2, h, w)
        return LangUNetOutput(points[:, 0], points[:, 1], attn, heat[:, 0], heat[:, 1], logits,
                              coords[:, 1].reshape(b, 2, h, w))

    def _maps(self, tokens, token_mask, x, s, f, features: bool = False):
        """(raw head output (B, n_out, H, W), attention); with features, also the last feature map
        with U1 and U2 (B, C' + 2, H, W), the relation heads (B, (heads-2) * D) and (BiLSTM outputs,
        token embeddings) (None, None unless a head needs them) for the anchor end."""
        c = self.config
        b, _, h, w = x.shape
        states = emb = None
        if self.start_relation is None and not c.anchor_named:
            heads, context, attn = self.encoder(tokens, token_mask)  # (B, heads, D), (B, heads, 2h), (B, heads, T)
        else:
            heads, context, attn, emb, states = self.encoder(tokens, token_mask, states=True)  # + (B, T, D), (B, T, 2h)
        sel1 = self.select_start(heads[:, 0])  # (B, N_o)
        sel2 = self.select_anchor(heads[:, 1])  # (B, N_o)
        u1 = torch.einsum("bnhw,bn->bhw", x, sel1)[:, None]  # (B, 1, H, W)
        u2 = torch.einsum("bnhw,bn->bhw", x, sel2)[:, None]  # (B, 1, H, W)
        local = [u1, u2, s] + ([f] if c.offset_channels else [])
        first_rel = 3 if c.second_anchor else 2
        rel = (heads if c.relation_source == "embeddings" else context)[:, first_rel:]  # (B, R, D or 2h)
        g = self.gate(rel.reshape(b, -1)) if self.gate is not None else None  # (B, K or 2K) from the relation heads
        if g is not None:
            local.append(u2 * g[:, :c.gated_anchor, None, None])  # (B, K, H, W)
        if self.select_anchor2 is not None:
            u3 = torch.einsum("bnhw,bn->bhw", x, self.select_anchor2(heads[:, 2]))[:, None]  # (B, 1, H, W)
            local.append(u3)
            if g is not None:
                local.append(u3 * g[:, c.gated_anchor:, None, None])  # (B, K, H, W)
        if c.anchor_lines:
            for u in [u2] + ([u3] if self.select_anchor2 is not None else []):
                local += [u.amax(-1, keepdim=True).expand(-1, -1, h, w), u.amax(-2, keepdim=True).expand(-1, -1, h, w)]
        rel_flat = rel.reshape(b, -1)  # (B, R*D): tiled over the grid as V's last channels (paper eq. 3)
        up = self.unet(torch.cat(local, 1), rel_flat)  # (B, C, H, W)
        feat = torch.cat([up] + local, 1)
        if self.head_conv is not None:
            feat = F.elu(self.head_conv(feat))  # (B, C, H, W)
        o = self.out(feat)  # (B, n_out, H, W)
        if not features and self.start_relation is None:
            return o, attn
        # the anchor end and the start relation see U1 and U2 as they are: who is named, not only what
        # the U-Net made of it
        named = torch.cat([feat, u1, u2], 1)  # (B, C' + 2, H, W)
        o = self.add_start_relation(o, named, states, emb, token_mask, x, s, f)
        return (o, attn, named, rel_flat, (states, emb)) if features else (o, attn)

    def add_start_relation(self, o, named, states, emb, token_mask, x, s, f, cards=None) -> torch.Tensor:
        """o (B, n_out, H, W) with the start relation's score per card added to the start logits at
        its cell (o itself without the head); `cards`: start_relation.table_cards of the scene, if made."""
        if self.start_relation is None:
            return o
        b, _, h, w = o.shape
        occupied, positions = cell_positions(self.centres, f, s, self.config.grid_cell)
        r = self.start_relation(states, emb, token_mask, named, x, occupied, positions, cards=cards)
        return torch.cat([o[:, :1] + r.scores.view(b, 1, h, w), o[:, 1:]], 1)

    _MIRRORS = ((), (-1,), (-2,), (-1, -2))  # as given, mirrored in x, in y, in both

    def _mirrored_mean(self, tokens, token_mask, x, s, f, features: bool = False) -> tuple:
        """Mean log-probabilities over the scene as given and mirrored (one batch of 4B), the raw
        output and attention of the scene as given (with features, also its features as `_maps`
        gives them); the grid is symmetric about the board centre, so a mirror is a flip of the raster."""
        b = x.shape[0]
        ts, xs, ss, fs = [], [], [], []
        for axes in self._MIRRORS:
            t, ff = tokens, f.flip(axes).clone() if axes else f  # (B, 2, H, W)
            if -1 in axes:
                t, ff[:, 0] = self.swap_x[t], -ff[:, 0]  # x offsets change sign
            if -2 in axes:
                t, ff[:, 1] = self.swap_y[t], -ff[:, 1]
            ts.append(t), xs.append(x.flip(axes) if axes else x), ss.append(s.flip(axes) if axes else s), fs.append(ff)
        maps = self._maps(torch.cat(ts), token_mask.repeat(4, 1), torch.cat(xs), torch.cat(ss), torch.cat(fs), features)
        o_all, attn_all = maps[:2]
        total = 0
        for k, axes in enumerate(self._MIRRORS):
            lg = o_all[k * b:(k + 1) * b, :2]  # (B, 2, H, W)
            lg = lg.flip(axes) if axes else lg
            total = total + torch.log_softmax(lg.flatten(2), -1).view_as(lg)
        if not features:
            return total / 4, o_all[:b], attn_all[:b]
        feat, rel, (states, emb) = maps[2][:b], maps[3][:b], maps[4]
        words = tuple(t[:b] if t is not None else None for t in (states, emb))
        return total / 4, o_all[:b], attn_all[:b], feat, rel, words

    def _coords(self, f: torch.Tensor, o: torch.Tensor) -> torch.Tensor:
        """Board (x, y) each cell stands for, per map: (B, 2, 2, H, W)."""
        b = f.shape[0]
        half = self.config.grid_cell / 2
        base = self.centres[None, None].expand(b, 2, -1, -1, -1)  # (B, 2, 2, H, W)
        if self.config.refine == "exact":
            coords = base + (f * half)[:, None]  # an occupied cell stands for its object's centre
        elif self.config.refine == "learned":
            coords = base + torch.tanh(o[:, 2:6]).view(b, 2, 2, *o.shape[-2:]) * half
        else:
            coords = base
        if self.config.end_offset:  # the last two maps: where in its cell the end point lies
            end = base[:, 1] + torch.tanh(o[:, -2:]) * half  # (B, 2, H, W)
            coords = torch.stack([coords[:, 0], end], 1)
        return coords


class LangUNetEnsemble(nn.Module):
    """Several Lang-UNets of one config (trained from different seeds or recipes): the mean of
    their log heat maps is decoded like one model's. Attention comes from the first member."""

    def __init__(self, config: LangUNetConfig, members: int):
        super().__init__()
        if members < 2:
            raise ValueError("an ensemble needs at least 2 members")
        self.config = config
        self.members = nn.ModuleList(LangUNet(config) for _ in range(members))
        self._stacked, self._stacked_key, self._params = None, None, None

    def _apply(self, fn, *args, **kwargs):  # .to(), .float(), ...: parameters may be new objects
        self._params = None
        return super()._apply(fn, *args, **kwargs)

    def forward(self, tokens, token_mask, x, s, f) -> LangUNetOutput:
        if self.config.end_anchor:
            return self._with_anchor_end(tokens, token_mask, x, s, f)
        if not self.training and stacked.supports(self.config):  # all members in one pass of grouped convolutions
            logp, o, attn = self._side_by_side().score_maps(tokens, token_mask, x, s, f)
            return self.members[0].decode_maps(logp, o, attn, f)
        total, first = None, None
        for m in self.members:
            logits, o, attn = m.score_maps(tokens, token_mask, x, s, f)
            logp = torch.log_softmax(logits.flatten(2), -1).view_as(logits)  # (B, 2, H, W)
            total = logp if total is None else total + logp
            first = first or (o, attn)
        return self.members[0].decode_maps(total / len(self.members), first[0], first[1], f)

    def _side_by_side(self) -> stacked.Stacked:
        """The members' weights stacked, made again when any of them changed."""
        if self._params is None:  # walking the modules each call cost ~1 ms of a ~10 ms forward
            self._params = list(self.parameters())
        key = tuple((p.data_ptr(), p._version) for p in self._params)
        if key != self._stacked_key:
            self._stacked, self._stacked_key = stacked.Stacked(self.members), key
        return self._stacked

    def member_outputs(self, tokens, token_mask, x, s, f, side_by_side: bool = True) -> list[LangUNetOutput]:
        """Each member's output (eval mode). Side by side (model/stacked.py) where the config allows:
        the U-Nets and encoders as one grouped pass, then each member's own start relation and anchor
        end, with the scene's card features made once (33 -> 22 ms a card-model forward here, the same
        numbers); else one member after another."""
        if not (side_by_side and stacked.supports(self.config, heads=True)):
            return [m(tokens, token_mask, x, s, f) for m in self.members]
        o, attn, feat, rel, states, emb = self._side_by_side().features(tokens, token_mask, x, s, f, named=True)
        cards = None
        if self.config.start_relation:
            occupied, positions = cell_positions(self.members[0].centres, f, s, self.config.grid_cell)
            cards = table_cards(occupied, positions, self.config.grid_cell)
        outs = []
        for k, m in enumerate(self.members):
            o_k = m.add_start_relation(o[:, k], feat[:, k], states[k], emb[k], token_mask, x, s, f, cards)
            outs.append(m.with_anchor_end(o_k[:, :2], o_k, attn[:, k], feat[:, k], rel[:, k], (states[k], emb[k]),
                                          token_mask, x, s, f))
        return outs

    def _with_anchor_end(self, tokens, token_mask, x, s, f) -> LangUNetOutput:
        """The mean of the members' log heat maps, and the anchor end most members agree on (a
        vote: the ends are exact, so members that mean the same card and step give the same point),
        its confidence the members' probability on that end over their number; the gate is the mean
        of theirs."""
        if self.training:
            raise ValueError("an ensemble with the anchor end is evaluated, never trained")
        outs = self.member_outputs(tokens, token_mask, x, s, f)
        logp = sum(torch.log_softmax(o.logits.flatten(2), -1).view_as(o.logits) for o in outs) / len(outs)
        first = self.members[0]
        out = first.decode_maps(logp, outs[0].raw, outs[0].attention, f)  # its end offsets decode the mean map
        ends = torch.stack([o.anchor.end for o in outs])  # (M, B, 2)
        conf = torch.stack([o.anchor.confidence for o in outs])  # (M, B)
        same = (ends[:, None] - ends[None]).abs().amax(-1) < VOTE_TOLERANCE  # (M, M, B)
        support = (same * conf[None]).sum(1)  # (M, B): the probability all members give to member m's end
        pick = (same.sum(1) + support / len(outs)).argmax(0)  # (B,) most members, then most probability
        rows = torch.arange(len(pick))
        fields_ = [torch.stack([getattr(o.anchor, k) for o in outs])[pick, rows] for k in AnchorEndOutput._fields]
        a = AnchorEndOutput(*fields_)._replace(
            gate_logit=torch.stack([o.anchor.gate_logit for o in outs]).mean(0),
            confidence=support[pick, rows] / len(outs))
        end = torch.where((a.gate_logit > self.config.anchor_gate)[:, None], a.end, out.end)
        return out._replace(end=end, anchor=a)
