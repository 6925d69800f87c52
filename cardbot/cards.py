"""Playing-card identities: codes like "10h", "Qs", "As"; ranks, suits, colours."""

from __future__ import annotations

from dataclasses import dataclass

RANKS = ("A", "2", "3", "4", "5", "6", "7", "8", "9", "10", "J", "Q", "K")
SUITS = ("c", "d", "h", "s")
SUIT_NAMES = {"c": "clubs", "d": "diamonds", "h": "hearts", "s": "spades"}
RED_SUITS = frozenset("dh")
UNKNOWN = "unknown"

# Index 0..51, rank-major: the order of every per-card channel and classifier output.
ALL_CODES = tuple(r + s for r in RANKS for s in SUITS)


@dataclass(frozen=True)
class CardId:
    rank: str  # one of RANKS
    suit: str  # one of SUITS

    @property
    def code(self) -> str:
        return self.rank + self.suit

    @property
    def red(self) -> bool:
        return self.suit in RED_SUITS

    @property
    def index(self) -> int:
        return RANKS.index(self.rank) * len(SUITS) + SUITS.index(self.suit)

    def __str__(self) -> str:
        return self.code


def parse_code(code: str) -> CardId:
    """Parse "10h", "qs", "Tc" (T for ten); raise ValueError with the accepted form."""
    text = code.strip()
    if len(text) >= 2:
        rank, suit = text[:-1].upper(), text[-1].lower()
        rank = "10" if rank == "T" else rank
        if rank in RANKS and suit in SUITS:
            return CardId(rank, suit)
    raise ValueError(f"bad card code {code!r}: use a rank (A 2-10 J Q K) and a suit (c d h s), e.g. 10h or Qs")
