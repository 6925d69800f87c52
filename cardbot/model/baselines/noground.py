"""The ungrounded models of Bisk et al. (2016): from the instruction alone, classify the start
object's identity, the anchor's identity and one of 8 offsets (OFFSETS x 0.166 board units).

start = the position of the object with the predicted identity; end = the predicted anchor's
position + the offset. Identities are scored only among those present in the scene (the scene's
inventory, not its positions); with several objects of one identity (the synthetic kinds) the
first listed is taken: the model cannot tell instances apart, as the paper says.

RNN-NoAttn-NoGround: embedding 32, single-layer RNN 64, last state -> three linear heads.
LSTM-Attn-NoGround: embedding 32, 2-layer BiLSTM 64, three attention heads (Conv1d scores,
softmax over tokens), each head's weighted BiLSTM output -> its own linear classifier.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .common import OFFSETS, STEP_BOARD, BaselineOutput, Batch, ModelSpec, TextLSTM


def decode_noground(start_logits: torch.Tensor, anchor_logits: torch.Tensor, offset_logits: torch.Tensor,
                    batch: Batch, predicts_end: bool) -> BaselineOutput:
    """Identity logits (B, N_o) and offset logits (B, 8) -> start, end (B, 2) board units."""
    present = (batch.identities * batch.obj_mask[..., None].float()).sum(1) > 0  # (B, N_o)
    start_obj = _object_of(start_logits.masked_fill(~present, float("-inf")).argmax(1), batch)  # (B,)
    anchor_obj = _object_of(anchor_logits.masked_fill(~present, float("-inf")).argmax(1), batch)  # (B,)
    rows = torch.arange(len(batch), device=batch.positions.device)
    start = batch.positions[rows, start_obj]  # (B, 2)
    offsets = torch.tensor(OFFSETS, dtype=start.dtype, device=start.device) * STEP_BOARD  # (8, 2)
    end = batch.positions[rows, anchor_obj] + offsets[offset_logits.argmax(1)] if predicts_end else start
    aux = {"start_logits": start_logits, "anchor_logits": anchor_logits, "offset_logits": offset_logits}
    return BaselineOutput(start, end, aux)


def _object_of(identity: torch.Tensor, batch: Batch) -> torch.Tensor:
    """(B,) identity index -> (B,) index of the first object carrying it."""
    has = batch.identities.argmax(-1) == identity[:, None]  # (B, N)
    has = has & batch.obj_mask
    return has.float().argmax(1)  # first True (0 if none: never, identities are restricted to present ones)


def noground_loss(out: BaselineOutput, batch: Batch) -> torch.Tensor:
    """Cross-entropy on the start identity, and on the anchor identity and offset where there is an end."""
    rows = torch.arange(len(batch), device=batch.tokens.device)
    start_id = batch.identities[rows, batch.start_obj].argmax(-1)  # (B,)
    loss = F.cross_entropy(out.aux["start_logits"], start_id)
    if bool(batch.has_end.any()):
        anchor_id = batch.identities[rows, batch.anchor_obj].argmax(-1)  # (B,)
        w = batch.has_end.float()
        loss = loss + (F.cross_entropy(out.aux["anchor_logits"], anchor_id, reduction="none") * w).mean()
        loss = loss + (F.cross_entropy(out.aux["offset_logits"], batch.offset, reduction="none") * w).mean()
    return loss


class RNNNoAttnNoGround(nn.Module):
    trainable = True

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec
        self.text = TextLSTM(spec, layers=1, cell="rnn")
        self.start = nn.Linear(self.text.out_dim, spec.n_identities)
        self.anchor = nn.Linear(self.text.out_dim, spec.n_identities)
        self.offset = nn.Linear(self.text.out_dim, len(OFFSETS))

    def forward(self, batch: Batch) -> BaselineOutput:
        _, q = self.text(batch.tokens, batch.token_mask)  # (B, H)
        return decode_noground(self.start(q), self.anchor(q), self.offset(q), batch, self.spec.predicts_end)

    loss = staticmethod(noground_loss)


class LSTMAttnNoGround(nn.Module):
    trainable = True

    def __init__(self, spec: ModelSpec):
        super().__init__()
        self.spec = spec
        self.text = TextLSTM(spec, layers=2, bidirectional=True)
        d = self.text.out_dim
        self.score = nn.Conv1d(d, 3, 3, padding=1)  # one attention head per output
        self.start = nn.Linear(d, spec.n_identities)
        self.anchor = nn.Linear(d, spec.n_identities)
        self.offset = nn.Linear(d, len(OFFSETS))

    def forward(self, batch: Batch) -> BaselineOutput:
        h, _ = self.text(batch.tokens, batch.token_mask)  # (B, T, d)
        energy = self.score(h.transpose(1, 2)).masked_fill(~batch.token_mask[:, None], float("-inf"))  # (B, 3, T)
        attn = F.softmax(energy, -1)  # (B, 3, T)
        ctx = attn @ h  # (B, 3, d)
        out = decode_noground(self.start(ctx[:, 0]), self.anchor(ctx[:, 1]), self.offset(ctx[:, 2]),
                              batch, self.spec.predicts_end)
        out.aux["attention"] = attn
        return out

    loss = staticmethod(noground_loss)
