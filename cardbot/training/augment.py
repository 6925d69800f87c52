"""Augmentation that keeps labels exact.

- renumber: a random permutation of the object numbers, applied to the identity channels of
  the scene and to the number tokens that name objects (counts like "two spaces" stay).
- mirror_x / mirror_y: reflect the scene and both labels about the board's axis, swapping the
  direction words to match ("left" <-> "right"; "above" <-> "below").
- word_dropout: replace tokens by <unk> (a regulariser, not label-exact but label-neutral).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..language import Vocabulary
from ..model.grid import SceneTensors
from .encode import EncodedSet

_SWAP_X = [("left", "right"), ("leftmost", "rightmost"), ("east", "west"), ("eastern", "western"),
           ("lefthand", "righthand"), ("leftward", "rightward"), ("leftwards", "rightwards"),
           ("northeast", "northwest"), ("southeast", "southwest"), ("lefts", "rights")]
_SWAP_Y = [("top", "bottom"), ("above", "below"), ("north", "south"), ("upper", "lower"),
           ("topmost", "bottommost"), ("northern", "southern"), ("northeast", "southeast"),
           ("northwest", "southwest"), ("over", "under"), ("up", "down"), ("higher", "lower"),
           ("uppermost", "lowermost"), ("beneath", "above"), ("underneath", "above"),
           ("down", "up"), ("lower", "upper")]


@dataclass(frozen=True)
class AugmentConfig:
    renumber: bool = True
    mirror_x: bool = True
    mirror_y: bool = True
    word_dropout: float = 0.0  # probability a token becomes <unk>

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def swap_table(vocab: Vocabulary, pairs: list[tuple[str, str]]) -> torch.Tensor:
    """(V,) long: token id -> id after mirroring. A pair (a, b) maps a to b and, if b has no
    entry of its own yet, b to a."""
    table = torch.arange(len(vocab))
    seen: set[str] = set()
    for a, b in pairs:
        if a in vocab and b in vocab:
            if a not in seen:
                table[vocab.id(a)] = vocab.id(b)
                seen.add(a)
            if b not in seen:
                table[vocab.id(b)] = vocab.id(a)
                seen.add(b)
    return table


class Augmenter:
    def __init__(self, vocab: Vocabulary, n_identities: int, config: AugmentConfig):
        self.config = config
        self.n = n_identities
        self.swap_x = swap_table(vocab, _SWAP_X)
        self.swap_y = swap_table(vocab, _SWAP_Y)
        # token id <-> object number (1..N_o); -1 where the token is not such a number
        self.number_of = torch.full((len(vocab),), -1, dtype=torch.long)
        self.id_of = torch.ones(n_identities + 1, dtype=torch.long)
        for k in range(1, n_identities + 1):
            if str(k) in vocab:
                self.number_of[vocab.id(str(k))] = k
                self.id_of[k] = vocab.id(str(k))

    def __call__(self, batch: EncodedSet, gen: torch.Generator) -> EncodedSet:
        c, b = self.config, len(batch)
        tokens, scene = batch.tokens.clone(), batch.scene
        pos, ident = scene.positions.clone(), scene.identities
        start, end = batch.start.clone(), batch.end.clone()
        if c.renumber:
            perm = torch.argsort(torch.rand(b, self.n, generator=gen), 1)  # (B, N_o): number k+1 -> perm[k]+1
            inv = torch.argsort(perm, 1)
            ident = torch.gather(ident, 2, inv[:, None, :].expand_as(ident))  # new channel j <- old inv[j]
            num = self.number_of[tokens]  # (B, T)
            hit = batch.refs & (num > 0)
            new_num = torch.gather(perm, 1, (num - 1).clamp(min=0)) + 1  # (B, T)
            tokens = torch.where(hit, self.id_of[new_num], tokens)
        for axis, enabled, table in ((0, c.mirror_x, self.swap_x), (1, c.mirror_y, self.swap_y)):
            if not enabled:
                continue
            flip = torch.rand(b, generator=gen) < 0.5  # (B,)
            sign = 1.0 - 2.0 * flip.float()  # (B,)
            pos[..., axis] *= sign[:, None]
            start[:, axis] *= sign
            end[:, axis] *= sign
            tokens = torch.where(flip[:, None], table[tokens], tokens)
        if c.word_dropout > 0:
            drop = (torch.rand(tokens.shape, generator=gen) < c.word_dropout) & batch.token_mask
            tokens = torch.where(drop, torch.ones_like(tokens), tokens)
        return EncodedSet(tokens, batch.token_mask, batch.refs,
                          SceneTensors(pos, ident, scene.sizes, scene.mask), start, end, batch.has_end)
