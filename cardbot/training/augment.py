"""Augmentation that keeps labels exact.

- renumber: a random permutation of the object numbers, applied to the identity channels of
  the scene and to the number tokens that name objects (counts like "two spaces" stay).
- mirror_x / mirror_y: reflect the scene and both labels about the board's axis, swapping the
  direction words to match ("left" <-> "right"; "above" <-> "below").
- translate: shift the scene and both labels by whole board pitches (1/6), keeping everything
  on the board, for sentences that name no absolute place (edge, centre, table, ...).
- word_dropout: replace tokens by <unk> (a regulariser, not label-exact but label-neutral).

Examples a batch marks not `augmentable` (generated card scenes, whose many phrasings the mirror
tables do not cover) pass through renumber, mirror and translate unchanged; the random draws are
the same either way, so a run's other examples see the same augmentation.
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
    translate: bool = True
    translate_step: float = 1.0 / 6.0  # shifts are whole multiples of this (the board pitch)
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


# sentences with these words refer to the board itself, so the scene may not be shifted
_ABSOLUTE = ["edge", "edges", "center", "centre", "centered", "centred", "middle", "table", "tables",
             "board", "boards", "border", "grid", "corner", "corners", "halfway", "side", "sides", "screen"]


class Augmenter:
    def __init__(self, vocab: Vocabulary, n_identities: int, config: AugmentConfig, n_numbers: int | None = None):
        """n_numbers: the leading identity channels that are object numbers (renumbered); the
        rest (a card model's suit and colour channels) are never permuted. Default: all."""
        self.config = config
        self.n = n_identities if n_numbers is None else n_numbers
        if not 1 <= self.n <= n_identities:
            raise ValueError(f"n_numbers must be in 1..{n_identities}, not {n_numbers}")
        self.n_identities = n_identities
        self.swap_x = swap_table(vocab, _SWAP_X)
        self.swap_y = swap_table(vocab, _SWAP_Y)
        self.absolute = torch.zeros(len(vocab), dtype=torch.bool)  # (V,)
        for w in _ABSOLUTE:
            if w in vocab:
                self.absolute[vocab.id(w)] = True
        # token id <-> object number (1..N_o); -1 where the token is not such a number
        self.number_of = torch.full((len(vocab),), -1, dtype=torch.long)
        self.id_of = torch.ones(self.n + 1, dtype=torch.long)
        for k in range(1, self.n + 1):
            if str(k) in vocab:
                self.number_of[vocab.id(str(k))] = k
                self.id_of[k] = vocab.id(str(k))

    def __call__(self, batch: EncodedSet, gen: torch.Generator) -> EncodedSet:
        c, b = self.config, len(batch)
        tokens, scene = batch.tokens.clone(), batch.scene
        pos, ident = scene.positions.clone(), scene.identities
        start, end = batch.start.clone(), batch.end.clone()
        may = torch.ones(b, dtype=torch.bool) if batch.augmentable is None else batch.augmentable  # (B,)
        if c.renumber:
            perm = torch.argsort(torch.rand(b, self.n, generator=gen), 1)  # (B, n): number k+1 -> perm[k]+1
            perm = torch.where(may[:, None], perm, torch.arange(self.n).expand(b, -1))  # others keep numbers
            inv = torch.argsort(perm, 1)
            if self.n < self.n_identities:  # channels past the numbers stay where they are
                rest = torch.arange(self.n, self.n_identities).expand(b, -1)
                inv = torch.cat([inv, rest], 1)  # (B, N_o)
            ident = torch.gather(ident, 2, inv[:, None, :].expand_as(ident))  # new channel j <- old inv[j]
            num = self.number_of[tokens]  # (B, T)
            hit = batch.refs & (num > 0) & may[:, None]
            new_num = torch.gather(perm, 1, (num - 1).clamp(min=0)) + 1  # (B, T)
            tokens = torch.where(hit, self.id_of[new_num], tokens)
        for axis, enabled, table in ((0, c.mirror_x, self.swap_x), (1, c.mirror_y, self.swap_y)):
            if not enabled:
                continue
            flip = (torch.rand(b, generator=gen) < 0.5) & may  # (B,)
            sign = 1.0 - 2.0 * flip.float()  # (B,)
            pos[..., axis] *= sign[:, None]
            start[:, axis] *= sign
            end[:, axis] *= sign
            tokens = torch.where(flip[:, None], table[tokens], tokens)
        if c.translate:
            shift = self._shifts(pos, scene.mask, start, end, batch.has_end, gen)  # (B, 2)
            shift = shift * ((~self.absolute[tokens].any(1)) & may)[:, None]  # absolute sentences stay put
            pos = pos + shift[:, None, :]
            start, end = start + shift, end + shift * batch.has_end[:, None]
        if c.word_dropout > 0:
            drop = (torch.rand(tokens.shape, generator=gen) < c.word_dropout) & batch.token_mask
            tokens = torch.where(drop, torch.ones_like(tokens), tokens)
        return EncodedSet(tokens, batch.token_mask, batch.refs,
                          SceneTensors(pos, ident, scene.sizes, scene.mask), start, end, batch.has_end,
                          batch.augmentable)

    def _shifts(self, pos, mask, start, end, has_end, gen) -> torch.Tensor:
        """A random whole-step shift per scene keeping objects and labels inside [-1, 1]: (B, 2)."""
        big = torch.tensor(1e9)
        pts_hi = torch.where(mask[..., None], pos, -big).amax(1)  # (B, 2)
        pts_lo = torch.where(mask[..., None], pos, big).amin(1)  # (B, 2)
        end_hi = torch.where(has_end[:, None], end, -big)
        end_lo = torch.where(has_end[:, None], end, big)
        hi = torch.maximum(torch.maximum(pts_hi, start), end_hi)  # (B, 2)
        lo = torch.minimum(torch.minimum(pts_lo, start), end_lo)
        step = self.config.translate_step
        k_min = torch.ceil((-1.0 - lo) / step - 1e-6)  # (B, 2) most negative whole step allowed
        k_max = torch.floor((1.0 - hi) / step + 1e-6)
        k_max = torch.maximum(k_max, k_min)  # a scene that already spans the board gets 0
        u = torch.rand(k_min.shape, generator=gen)
        k = torch.floor(k_min + u * (k_max - k_min + 1)).clamp(max=k_max)
        k = torch.where(k_min > 0, torch.zeros_like(k), torch.where(k_max < 0, torch.zeros_like(k), k))
        return k * step
