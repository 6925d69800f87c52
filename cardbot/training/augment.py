"""Augmentation that keeps labels exact.

- renumber: a random permutation of the object numbers, applied to the identity channels of
  the scene and to the number tokens that name objects (counts like "two spaces" stay).
- mirror_x / mirror_y: reflect the scene and both labels about the board's axis, swapping the
  direction words to match ("left" <-> "right"; "above" <-> "below").
- translate: shift the scene and both labels by whole board pitches (1/6), keeping everything
  on the board, for sentences that name no absolute place (edge, centre, table, ...).
- transpose: reflect the scene and both labels about the diagonal x = y (x <-> y), mapping the
  direction words to match ("right" -> "top", "above" -> "right", "row" <-> "column", "east" ->
  "north", "northwest" <-> "southeast"). With the two mirrors this gives all 8 symmetries of the
  square board, the 90-degree rotations included. Sentences with a direction word that has no
  transposed counterpart in the vocabulary ("highest", "front") are left as they are.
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

# transposition (x <-> y) as a one-way map per word: +x -> +y, -x -> -y, +y -> +x, -y -> -x. The
# y-words outnumber the x-words, so several map onto one ("above", "top", "up" -> "right");
# "right of" / "top of" / "above" are all used the same way in the corpus
_TRANSPOSE = [("right", "top"), ("left", "bottom"), ("righthand", "top"), ("lefthand", "bottom"),
              ("rightward", "upward"), ("rightwards", "upwards"), ("leftward", "downward"),
              ("leftwards", "downwards"), ("upward", "right"), ("upwards", "right"), ("downward", "left"),
              ("downwards", "left"),
              ("top", "right"), ("above", "right"), ("up", "right"), ("upper", "right"), ("over", "right"),
              ("atop", "right"), ("ontop", "right"),
              ("bottom", "left"), ("below", "left"), ("down", "left"), ("lower", "left"), ("under", "left"),
              ("beneath", "left"), ("underneath", "left"),
              ("east", "north"), ("west", "south"), ("north", "east"), ("south", "west"),
              ("eastern", "northern"), ("western", "southern"), ("northern", "eastern"), ("southern", "western"),
              ("northwest", "southeast"), ("southeast", "northwest"),
              ("row", "column"), ("column", "row"), ("rows", "columns"), ("columns", "rows"),
              ("horizontal", "vertical"), ("vertical", "horizontal"),
              ("horizontally", "vertically"), ("vertically", "horizontally")]
# "up" after these is a particle ("pick up", "lined up", "pick it up"), not a direction
_UP_PARTICLE_AFTER = ["pick", "picks", "picked", "picking", "lined", "line", "lines", "lining", "match", "matches"]
# "right" before these is an adverb ("right next to", "right above"): it becomes "directly"
_RIGHT_ADVERB_BEFORE = ["next", "above", "below", "under", "underneath", "beneath", "beside", "on", "over",
                        "against", "by", "at", "in"]
# direction words the table above cannot carry over: a sentence with one is not transposed
_NO_TRANSPOSE = ["highest", "lowest", "higher", "leftmost", "rightmost", "topmost", "bottommost", "uppermost",
                 "lowermost", "tops", "bottoms", "front", "infront", "behind", "back", "sideways", "tright"]


@dataclass(frozen=True)
class AugmentConfig:
    renumber: bool = True
    mirror_x: bool = True
    mirror_y: bool = True
    translate: bool = True
    translate_step: float = 1.0 / 6.0  # shifts are whole multiples of this (the board pitch)
    transpose: bool = False  # swap x and y with the direction words mapped (see _TRANSPOSE)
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


def map_table(vocab: Vocabulary, pairs: list[tuple[str, str]]) -> torch.Tensor:
    """(V,) long: token id -> id after the map; a pair (a, b) maps a to b only, and only when
    both words are in the vocabulary (the first pair for a word wins)."""
    table = torch.arange(len(vocab))
    done: set[str] = set()
    for a, b in pairs:
        if a in vocab and b in vocab and a not in done:
            table[vocab.id(a)] = vocab.id(b)
            done.add(a)
    return table


# sentences with these words refer to the board itself, so the scene may not be shifted
ABSOLUTE_WORDS = ["edge", "edges", "center", "centre", "centered", "centred", "middle", "table", "tables",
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
        self.transpose_table = map_table(vocab, _TRANSPOSE)  # (V,)
        # a word whose transposed form the vocabulary lacks blocks the transposition
        mapped = {a for a, b in _TRANSPOSE if b in vocab}
        self.no_transpose = torch.zeros(len(vocab), dtype=torch.bool)  # (V,)
        for w in _NO_TRANSPOSE + [a for a, _ in _TRANSPOSE if a not in mapped]:
            if w in vocab:
                self.no_transpose[vocab.id(w)] = True
        self._context = None
        if all(w in vocab for w in ("up", "right", "it", "directly")):
            def flags(words):
                t = torch.zeros(len(vocab), dtype=torch.bool)  # (V,)
                for w in words:
                    if w in vocab:
                        t[vocab.id(w)] = True
                return t
            self._context = (vocab.id("up"), vocab.id("right"), vocab.id("it"), vocab.id("directly"),
                             flags(_UP_PARTICLE_AFTER), flags(_RIGHT_ADVERB_BEFORE))
        self.absolute = torch.zeros(len(vocab), dtype=torch.bool)  # (V,)
        for w in ABSOLUTE_WORDS:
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
        if c.transpose:
            # drawn for every example so the other draws do not depend on the sentences
            flip = (torch.rand(b, generator=gen) < 0.5) & may & ~(self.no_transpose[tokens] & batch.token_mask).any(1)
            pos = torch.where(flip[:, None, None], pos.flip(-1), pos)  # (B, M, 2): (x, y) -> (y, x)
            start = torch.where(flip[:, None], start.flip(-1), start)
            end = torch.where(flip[:, None], end.flip(-1), end)
            tokens = torch.where(flip[:, None], self.transposed_tokens(tokens), tokens)
        if c.translate:
            shift = self._shifts(pos, scene.mask, start, end, batch.has_end, gen)  # (B, 2)
            shift = shift * ((~self.absolute[tokens].any(1)) & may)[:, None]  # absolute sentences stay put
            pos = pos + shift[:, None, :]
            start, end = start + shift, end + shift * batch.has_end[:, None]
        if c.word_dropout > 0:
            drop = (torch.rand(tokens.shape, generator=gen) < c.word_dropout) & batch.token_mask
            tokens = torch.where(drop, torch.ones_like(tokens), tokens)
        # anchors are only on rows it may not change; named marks objects, which keep their order here
        return EncodedSet(tokens, batch.token_mask, batch.refs,
                          SceneTensors(pos, ident, scene.sizes, scene.mask), start, end, batch.has_end,
                          batch.augmentable, batch.anchors, batch.named)

    def transposed_tokens(self, tokens: torch.Tensor) -> torch.Tensor:
        """(B, T) token ids after x <-> y, with "up" as a particle and "right" as an adverb kept apart."""
        out = self.transpose_table[tokens]  # (B, T)
        if self._context is None:
            return out
        up, right, it, directly, particle, adverb = self._context
        pad = torch.zeros_like(tokens[:, :1])
        prev = torch.cat([pad, tokens[:, :-1]], 1)  # (B, T) the token before
        prev2 = torch.cat([pad, pad, tokens[:, :-2]], 1)[:, : tokens.shape[1]]
        nxt = torch.cat([tokens[:, 1:], pad], 1)  # (B, T) the token after
        keep_up = (tokens == up) & (particle[prev] | ((prev == it) & particle[prev2]))
        out = torch.where(keep_up, tokens, out)
        return torch.where((tokens == right) & adverb[nxt], torch.full_like(tokens, directly), out)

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
