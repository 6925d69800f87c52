"""Examples -> padded tensors once, so every epoch only indexes, augments and rasterises."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from ..data import Example
from ..language import Token, Vocabulary, referenced_numbers, tokenize
from ..model.grid import SceneTensors, scene_tensors


@dataclass(frozen=True)
class EncodedSet:
    tokens: torch.Tensor  # (N, T) long, 0 = padding
    token_mask: torch.Tensor  # (N, T) bool
    refs: torch.Tensor  # (N, T) bool: the token names an object by number (renumbered together)
    scene: SceneTensors  # (N, M, ...) objects
    start: torch.Tensor  # (N, 2) board units
    end: torch.Tensor  # (N, 2) board units (0 where has_end is False)
    has_end: torch.Tensor  # (N,) bool
    augmentable: torch.Tensor | None = None  # (N,) bool: renumber/mirror/translate may touch it (None: all)
    anchors: torch.Tensor | None = None  # (N, 2, 2) Example.anchors_board, NaN where unknown (None: none known)
    named: torch.Tensor | None = None  # (N, M) bool: the objects the sentence names by number ("block 6"; None: none)

    def __len__(self) -> int:
        return self.tokens.shape[0]

    def take(self, idx: torch.Tensor) -> "EncodedSet":
        s = self.scene
        return EncodedSet(self.tokens[idx], self.token_mask[idx], self.refs[idx],
                          SceneTensors(s.positions[idx], s.identities[idx], s.sizes[idx], s.mask[idx]),
                          self.start[idx], self.end[idx], self.has_end[idx],
                          None if self.augmentable is None else self.augmentable[idx],
                          None if self.anchors is None else self.anchors[idx],
                          None if self.named is None else self.named[idx])


def encode_tokens(texts: Sequence[str], vocab: Vocabulary,
                  repair: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, list[str]]:
    """(tokens (N, T), mask (N, T), refs (N, T), unknown words) for sentences; `repair`: typos
    one edit from a known word are read as that word (language/spelling.py), as `say` reads them."""
    return _token_ids([tokenize(t) for t in texts], vocab, repair)


def _token_ids(toks: list[list[Token]], vocab: Vocabulary,
               repair: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, list[str]]:
    t_max = max(1, max(len(t) for t in toks))
    ids = torch.zeros(len(toks), t_max, dtype=torch.long)
    refs = torch.zeros(len(toks), t_max, dtype=torch.bool)
    unknown: list[str] = []
    for i, sent in enumerate(toks):
        row, unk = vocab.encode([t.text for t in sent], repair=repair)
        unknown += unk
        ids[i, : len(row)] = torch.tensor(row, dtype=torch.long)
        refs[i, : len(row)] = torch.tensor([t.is_reference for t in sent], dtype=torch.bool)
    mask = ids != 0
    mask[:, 0] = True  # an empty sentence still has one (unknown) token to attend to
    ids[:, 0] = torch.where(ids[:, 0] == 0, torch.ones_like(ids[:, 0]), ids[:, 0])
    return ids, mask, refs, unknown


def encode(examples: Sequence[Example], vocab: Vocabulary, n_identities: int,
           augmentable: Sequence[bool] | None = None, repair: bool = False) -> tuple[EncodedSet, list[str]]:
    """`augmentable` (one per example, default all): which examples the augmenter may change;
    generated card scenes are not (their sentences use words the mirror tables do not know)."""
    toks = [tokenize(e.instruction) for e in examples]  # once: the ids and the named objects read them
    tokens, mask, refs, unknown = _token_ids(toks, vocab, repair)
    scene = scene_tensors([e.objects for e in examples], n_identities)
    start = torch.tensor([e.start_board for e in examples], dtype=torch.float32)
    has_end = torch.tensor([e.end_board is not None for e in examples])
    end = torch.tensor([e.end_board or (0.0, 0.0) for e in examples], dtype=torch.float32)
    aug = None
    if augmentable is not None:
        if len(augmentable) != len(examples):
            raise ValueError(f"augmentable has {len(augmentable)} flags for {len(examples)} examples")
        aug = torch.tensor(list(augmentable), dtype=torch.bool)
    anchors = None
    if any(e.anchors_board is not None for e in examples):
        if aug is not None and any(e.anchors_board is not None and aug[k] for k, e in enumerate(examples)):
            raise ValueError("an example with anchors must not be augmentable (the augmenter leaves anchors as they are)")
        nan = ((float("nan"),) * 2,) * 2
        anchors = torch.tensor([e.anchors_board or nan for e in examples], dtype=torch.float32)  # (N, 2, 2)
    named = None
    rows = [named_objects(e, t) for e, t in zip(examples, toks)]
    if any(any(r) for r in rows):
        named = torch.zeros(scene.mask.shape, dtype=torch.bool)  # (N, M), M as the scene's padding
        for k, r in enumerate(rows):
            named[k, : len(r)] = torch.tensor(r, dtype=torch.bool)
    return EncodedSet(tokens, mask, refs, scene, start, end, has_end, aug, anchors, named), unknown


def named_objects(example: Example, tokens: list[Token] | None = None) -> list[bool]:
    """Per object: the sentence names it by its number (an object labelled "block 6" and the token 6
    used as a reference). The moved object counts only when no other is named: in "move 5 left of 7"
    the end is read from the 7, in "move 5 two spaces left" from the 5. All False for objects
    without a number label (card scenes state their anchors instead). tokens: the sentence's, if at hand."""
    numbers = referenced_numbers(tokenize(example.instruction) if tokens is None else tokens)
    named = [o.label.startswith("block ") and o.label[6:].isdigit() and int(o.label[6:]) in numbers
             for o in example.objects]
    others = [n and o.position_board != tuple(example.start_board) for n, o in zip(named, example.objects)]
    return others if any(others) else named
