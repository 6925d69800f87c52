"""Identity channels for playing cards, shared with the Blocks corpus's block numbers.

Lang-UNet selects objects with a linear map from an attention head to the identity channels
(paper eq. 2: U = sum_l X^l e^l), so a card's channels must make every way a person names it
one linear selection:

  channels 0..19   number: block n / card rank n (A=1, 2..10, J=11, Q=12, K=13); 14..20 are
                   only ever blocks, so Blocks sentences keep their 20 numbers
  channels 20..23  suit: clubs, diamonds, hearts, spades (cardbot.cards.SUITS order)
  channels 24..25  colour: red, black

"the 7" weights channel 6; "the heart" channel 22; "the red seven" channels 6 and 24; "the 7
of hearts" channels 6 and 22 (only that card has both, so its cell scores highest); "the
leftmost card" any channel every card has (a colour). A Blocks block gets only its number
channel, which is what lets one network train on both corpora and read "card 7" either way.
"""

from __future__ import annotations

from ..cards import RANKS, RED_SUITS, SUITS, UNKNOWN, parse_code

NAME = "card-number-suit-colour"  # checkpoint meta "identity_encoding"
N_NUMBERS = 20  # number channels (the Blocks corpus's 20 blocks; cards use 1..13)
SUIT_BASE = N_NUMBERS
COLOUR_BASE = SUIT_BASE + len(SUITS)
N_IDENTITIES = COLOUR_BASE + 2  # 26
RED, BLACK = 0, 1  # offsets from COLOUR_BASE


def channel_names() -> tuple[str, ...]:
    """A name per channel, for people ("number 7", "suit h", "colour red")."""
    return (*[f"number {n}" for n in range(1, N_NUMBERS + 1)], *[f"suit {s}" for s in SUITS],
            "colour red", "colour black")


def rank_number(rank: str) -> int:
    """A=1, 2..10, J=11, Q=12, K=13."""
    return RANKS.index(rank) + 1


def card_vector(code: str) -> tuple[float, ...]:
    """The 26 identity channels of a card code ("7h", "Qs"); an unreadable card gets none
    (the network then sees it only as an obstacle in the size channel)."""
    v = [0.0] * N_IDENTITIES
    if code == UNKNOWN:
        return tuple(v)
    card = parse_code(code)
    v[rank_number(card.rank) - 1] = 1.0
    v[SUIT_BASE + SUITS.index(card.suit)] = 1.0
    v[COLOUR_BASE + (RED if card.suit in RED_SUITS else BLACK)] = 1.0
    return tuple(v)


def block_vector(number: int) -> tuple[float, ...]:
    """A Blocks block: only its number channel (1-based number)."""
    if not 1 <= number <= N_NUMBERS:
        raise ValueError(f"block number {number} is outside 1..{N_NUMBERS}")
    v = [0.0] * N_IDENTITIES
    v[number - 1] = 1.0
    return tuple(v)


def widen_block_identity(identity: tuple[float, ...]) -> tuple[float, ...]:
    """A Blocks one-hot over 20 numbers -> the same block in the 26 card channels."""
    if len(identity) != N_NUMBERS:
        raise ValueError(f"a Blocks identity has {N_NUMBERS} channels, not {len(identity)}")
    return tuple(identity) + (0.0,) * (N_IDENTITIES - N_NUMBERS)
