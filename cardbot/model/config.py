"""Lang-UNet's configuration: what a checkpoint says the network is (no torch needed to read it).

The network itself is model/lang_unet.py (torch, for training and evaluation) and
model/np_lang_unet.py (numpy, for the assistant's inference).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from .grid import Grid


@dataclass(frozen=True)
class LangUNetConfig:
    vocab_size: int = 1000  # token ids 0 (pad) .. vocab_size-1
    n_identities: int = 20  # N_o: identity channels in X (20 block numbers)
    grid_width: int = 13  # grid the scene is rasterised on (see model/grid.py)
    grid_height: int = 13
    grid_cell: float = 1.0 / 6.0  # board units per cell
    embed_dim: int = 64  # D, token embedding size
    lstm_hidden: int = 64  # per direction
    lstm_layers: int = 2
    heads: int = 6  # attention heads: start object, anchor object, the rest for the relation (paper: 4)
    attn_kernel: int = 3  # width of the Conv1d that scores tokens
    channels: int = 32  # U-Net width (the paper: 128; 32 keeps an epoch ~20 s on one CPU core)
    depth: int = 4  # down (and up) steps
    kernel: int = 5
    dropout: float = 0.2  # on token embeddings and between LSTM layers
    # --- differences from the paper (each measured; see weights/README.md) ---
    offset_channels: bool = True  # add the sub-cell offset (2 channels) to V
    refine: str = "exact"  # soft-argmax over: "none" cell centres (paper) | "exact" centres
    #                        moved by each object's sub-cell offset | "learned" predicted offsets
    full_res_head: bool = True  # a Conv5x5 at full resolution on [up; U1; U2; S; F] before Conv1x1
    decode: str = "argmax"  # points at inference: "softargmax" (paper) | "argmax": the peak cell's
    #                         point, which does not average two candidate places (training always
    #                         uses the soft-argmax, it is differentiable)
    tta_mirror: bool = False  # at inference, average the log heat maps over the scene mirrored in
    #                           x, y and both (direction words swapped by the swap_x/swap_y tables)
    gated_anchor: int = 16  # K extra channels U2 * g_k, g = Linear([e_3; e_4; ...]) (0 = the paper): the
    #                        anchor map weighted by the relation, so a convolution can shift it
    #                        "one pitch left" directly instead of learning that gating itself
    relation_source: str = "embeddings"  # heads 3, 4 sum token "embeddings" (paper) or BiLSTM
    #                                      outputs ("lstm": context, e.g. "two" in "two spaces left")
    relation_window: int = 0  # 0: every head is scored from the BiLSTM states (paper); k > 0: the relation heads
    #                          are scored by a width-k Conv1d over the token embeddings instead, so a direction
    #                          word is attended to by what it is and its neighbours, wherever it stands in the
    #                          sentence ("to the right of and below X" as well as "below and to the right of X")
    end_offset: bool = False  # the end map predicts a sub-cell offset per cell (2 more output maps):
    #                          a card world's ends (anchor + one pitch) lie off the cell lattice, up to
    #                          half a cell (0.083) from a cell centre, more than the TA tolerance (0.05)
    second_anchor: bool = False  # head 3 selects a second anchor object (U3, and its own K gated channels);
    #                             the relation heads are then heads 4.. ("right of 11 and above 20",
    #                             "between 5 and 9": 28 % of Blocks dev names 3 or more blocks)
    anchor_lines: bool = False  # V also gets each anchor map's row and column maxima, spread along the row and
    #                            the column: "in the column of 17 and the row of 13" is then a local AND of two
    #                            lines instead of a reach across the whole board
    end_anchor: bool = False  # a second end, exact by construction: the mean of one or two cards' positions
    #                          (or the table centre) plus a step in half pitches, with a gate choosing it
    #                          or the heat map's end (model/anchor_end.py)
    anchor_named: bool = False  # the anchor end's two cards are also chosen by the words that name them (an
    #                            attention per slot over the sentence, selecting identity channels), not only
    #                            from the U-Net's features, which see the start and one anchor card
    #                            ("between the 5 and the 9": the 9 is in no input map); needs end_anchor
    anchor_context: bool = False  # the named anchors' slots also select by the BiLSTM states they attend to, not
    #                              only by the words' embeddings: the state at "clubs" in "the queen of clubs" also
    #                              carries "queen", so one slot binds a rank to its own suit; needs anchor_named
    anchor_self: bool = False  # the anchor end may anchor on the card being moved: each slot's cell logits get
    #                           w * log p_start(cell), w from the relation heads (zero at first), so "move it two
    #                           spaces right" anchors on whatever card the start map found, however it was named
    #                           ("the second card from the left"); needs end_anchor
    anchor_gate: float = 0.0  # the anchor end is used where its gate's logit exceeds this (an inference setting,
    #                          chosen on dev: a higher bar keeps the heat map's end for sentences the gate is unsure of)
    anchor_lattice: bool = False  # the anchor end is snapped to the board's lattice (grid_cell): Blocks ends lie
    #                              on it while the blocks they are placed beside need not; needs end_anchor
    start_relation: bool = False  # a score per card added to the start logits, from the card layout relative to a
    #                              chosen reference card ("nearest the 7", "second from the left in the top row",
    #                              "just above the king"), weighed by the sentence (model/start_relation.py)

    @property
    def n_relation_heads(self) -> int:
        """Heads after the start and anchor selections (their embeddings are tiled into V)."""
        return self.heads - (3 if self.second_anchor else 2)

    def grid(self) -> Grid:
        return Grid(self.grid_width, self.grid_height, self.grid_cell)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "LangUNetConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown model config field(s): {', '.join(sorted(unknown))}")
        return cls(**d)
