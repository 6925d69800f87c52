"""The vocabulary: token text <-> id, built from the training sentences, stored in checkpoints."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Sequence

from ..errors import BadInput

PAD, UNK = "<pad>", "<unk>"


@dataclass(frozen=True)
class Vocabulary:
    words: tuple[str, ...]  # id -> word; words[0] is PAD, words[1] is UNK
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.words[:2] != (PAD, UNK):
            raise BadInput("a vocabulary must start with <pad>, <unk>; the file is damaged")
        object.__setattr__(self, "_index", {w: i for i, w in enumerate(self.words)})

    @classmethod
    def build(cls, sentences: Iterable[Sequence[str]], min_count: int = 1,
              always: Iterable[str] = ()) -> "Vocabulary":
        """Words seen at least min_count times, plus `always` (e.g. every object number)."""
        counts = Counter(w for s in sentences for w in s)
        kept = sorted({w for w, c in counts.items() if c >= min_count} | set(always))
        return cls((PAD, UNK, *[w for w in kept if w not in (PAD, UNK)]))

    def __len__(self) -> int:
        return len(self.words)

    def __contains__(self, word: str) -> bool:
        return word in self._index

    def id(self, word: str) -> int:
        return self._index.get(word, 1)

    def encode(self, words: Sequence[str], repair: bool = False) -> tuple[list[int], list[str]]:
        """Ids for the words, and the words that were not known (they become <unk>). `repair`:
        a typo one edit from a known word reads as that word (see spelling.py)."""
        if repair:
            from .spelling import repair as fix

            words = fix(words, self)[0]
        ids = [self._index.get(w, 1) for w in words]
        unknown = [w for w, i in zip(words, ids) if i == 1]
        return ids, unknown
