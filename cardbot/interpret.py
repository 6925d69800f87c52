"""From the language model's heat maps to one card to pick and one spot to put it, or a refusal.

Pure functions (no I/O). The model chooses; this module only reads its output and checks it:

- `identity_encoding(meta)`: how a checkpoint's identity channels describe a card. A Blocks
  model knows 20 block numbers, so a card is its rank number (A=1 .. K=13), as the paper's demo
  did; a checkpoint may name another encoding in its metadata ("identity_encoding").
- `check_instruction(text)`: empty, too long or non-text input is refused before anything runs.
- `adapt_instruction(text, encoding, vocab)`: card words the model never saw ("card", "ace",
  "king") read as the words it knows ("block", "1", "13"); the user is shown the result.
- `check_named_cards(text, cards)`: a rank or card the instruction names must be on the table
  ("I don't see card 7: the table has A, 3, 5, 9").
- `choose_pick(heat_start, grid, objects)`: the start map's mass must sit on one card.
- `place_point(...)`: the end point in table mm, with how concentrated the end map is.
- `place_on_task_area(...)`: a place on the table ("the top left corner") in the arm's task area.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .cards import RANKS, SUIT_NAMES, UNKNOWN, parse_code
from .errors import BadInput, CardbotError
from .geometry import table_to_board
from .model import card_identity

MAX_CHARS = 400  # an instruction longer than this is not an instruction
DEFAULT_MAX_TOKENS = 60  # the Blocks corpus's longest sentences are about this long
MIN_PICK_MASS = 0.5  # share of the start map that must lie on the chosen card
# the end map's share within one cell of its point (the end when the anchor end is not used: sentences that
# read like Blocks ones, questions, two moves at once) below which the place is refused. Chosen on Blocks dev
# (session 15: nearly all its ends come from the end map; cards dev has 3), by the same cost as below: wrong
# places kept x 2 + right ones refused, at 0.05 / 0.5 / 0.7 / 0.8 / 0.85 / 0.9 / 0.93 / 0.95 / 0.97: card model
# 404 / 271 / 202 / 183 / 175 / 170 / 163 / 171 / 184, Blocks model 444 / 274 / 204 / 171 / 169 / 163 / 156 /
# 161 / 173.
# Flat from 0.85 to 0.95 for both; 0.9 keeps 377 of the card model's 487 right ends and 30 of its 202 wrong.
MIN_PLACE_MASS = 0.9
# an anchor end's own probability (for an ensemble: the members' support for the end they vote for) below
# which the place is refused. Chosen on cards dev (session 12), counting a card put in the wrong place as two
# refusals (the user has to put it back and say it again): 0.05 / 0.3 / 0.4 / 0.5 cost 44 / 37 / 36 / 40.
MIN_ANCHOR_END_CONFIDENCE = 0.4
CELL_RADIUS = 1.0  # cells within this many cell sides of a card count as the card's

_RANK_WORDS = {"ace": "A", "aces": "A", "jack": "J", "jacks": "J", "queen": "Q", "queens": "Q",
               "king": "K", "kings": "K"}
_NUMBER_WORDS = {"one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7, "eight": 8,
                 "nine": 9, "ten": 10}
_SUIT_WORDS = {"club": "c", "clubs": "c", "diamond": "d", "diamonds": "d", "heart": "h", "hearts": "h",
               "spade": "s", "spades": "s"}
_COUNTED = frozenset({"space", "spaces", "card", "cards", "row", "rows", "column", "columns", "inch", "inches",
                      "cm", "mm", "times", "place", "places", "step", "steps", "spot", "spots", "slot", "slots",
                      "position", "positions", "width", "widths", "length", "lengths", "more", "half"})
_CARD_UNITS = frozenset({"width", "widths", "length", "lengths", "height", "heights"})  # "2 card widths"
_PLURAL_RANKS = frozenset({"aces", "jacks", "queens", "kings", "twos", "threes", "fours", "fives", "sixes", "sevens",
                           "eights", "nines", "tens", "2s", "3s", "4s", "5s", "6s", "7s", "8s", "9s", "10s"})
_CARD_CODE = re.compile(r"^(10|[2-9]|[ajqk])([cdhs])$")  # a card written as its code, lower case
_STACK_WORDS = re.compile(r"\b(on top of|onto|on to|stack|pile|cover|covering)\b", re.IGNORECASE)


class InterpretRefusal(CardbotError):
    """The instruction cannot be read as one pick and one place; the message says why, `kind`
    names the check in a word for logs and benchmarks ("card_not_seen", "pick_unsure", ...)."""

    exit_code = 2

    def __init__(self, message: str, *, kind: str = "interpret"):
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class IdentityEncoding:
    name: str  # "block-rank": a card is block number = its rank number (A=1 .. K=13);
    #           card_identity.NAME: number, suit and colour channels (a model trained on cards)
    n_identities: int  # channels the model expects

    def vector(self, code: str) -> tuple[float, ...]:
        """The identity channels of a card; an unreadable card gets none (it is only an obstacle)."""
        v = [0.0] * self.n_identities
        if code == UNKNOWN:
            return tuple(v)
        if self.name == "block-rank":
            v[RANKS.index(parse_code(code).rank)] = 1.0  # block n = channel n - 1; A is rank index 0
            return tuple(v)
        if self.name == card_identity.NAME:
            return card_identity.card_vector(code)  # number, suit and colour channels
        raise InterpretRefusal(f"the model's identity encoding {self.name!r} is not known to this cardbot; "
                               "update cardbot or use other weights")

    @property
    def rank_only(self) -> bool:
        return self.name == "block-rank"


def identity_encoding(meta: dict, n_identities: int) -> IdentityEncoding:
    """The encoding a checkpoint describes (meta "identity_encoding"), default: Blocks numbers."""
    name = str(meta.get("identity_encoding", "block-rank"))
    if name == "block-rank" and n_identities < len(RANKS):
        raise InterpretRefusal(f"the model has {n_identities} identity channels, too few for 13 ranks; "
                               "use weights trained on Blocks (20 channels) or on cards")
    if name == card_identity.NAME and n_identities != card_identity.N_IDENTITIES:
        raise InterpretRefusal(f"the model says {name!r} but has {n_identities} identity channels, not "
                               f"{card_identity.N_IDENTITIES}; the weights file is inconsistent: retrain it")
    return IdentityEncoding(name, int(n_identities))


def check_instruction(text: str, max_tokens: int = DEFAULT_MAX_TOKENS) -> str:
    """The instruction, stripped; BadInput when it is empty, too long or not text."""
    if any(0xDC80 <= ord(ch) <= 0xDCFF for ch in text) or "\ufffd" in text:
        raise BadInput("the instruction contains bytes that are not text (not UTF-8); type it again in plain words")
    if any(ord(ch) < 32 and ch not in "\t\n\r" or ord(ch) == 127 for ch in text):
        raise BadInput("the instruction contains control characters; type it again in plain words")
    stripped = " ".join(text.split())
    if not stripped:
        raise BadInput('the instruction is empty; say what to do, e.g. cardbot say "move the 7 left of the 3"')
    words = stripped.split()
    if len(stripped) > MAX_CHARS or len(words) > max_tokens:
        raise BadInput(f"the instruction is too long ({len(words)} words, {len(stripped)} characters); the model "
                       f"takes at most {max_tokens} words and {MAX_CHARS} characters: say it in one short sentence")
    return stripped


def adapt_instruction(text: str, encoding: IdentityEncoding, vocabulary) -> str:
    """For a Blocks model: card words it never saw become the words it knows (card 7 -> block 7,
    king -> 13). Other text is kept as it is (the tokeniser handles case and punctuation)."""
    if not encoding.rank_only:
        return text

    def swap(m: re.Match) -> str:
        w = m.group(0)
        low = w.lower()
        if low in ("card", "cards") and low not in vocabulary:
            return "block" if low == "card" else "blocks"
        if low in _RANK_WORDS and low not in vocabulary:
            return str(RANKS.index(_RANK_WORDS[low]) + 1)
        return w

    return re.sub(r"[A-Za-z]+", swap, text)


def _rank_of_token(word: str) -> str | None:
    if word in _RANK_WORDS:
        return _RANK_WORDS[word]
    if word.isdigit() and 1 <= int(word) <= 13:
        return RANKS[int(word) - 1]
    if word in _NUMBER_WORDS:
        return RANKS[_NUMBER_WORDS[word] - 1]
    return None


def named_cards(text: str) -> list[tuple[str, str | None]]:
    """The (rank, suit or None) of each card the instruction names: "card 7", "the king", "7 of
    hearts", "the 10". Numbers that count ("two spaces") are not names."""
    words = re.sub(r"[^a-z0-9]+", " ", text.lower()).split()
    found: list[tuple[str, str | None]] = []
    for i, w in enumerate(words):
        after = words[i + 1] if i + 1 < len(words) else ""
        before = words[i - 1] if i > 0 else ""
        code = _CARD_CODE.match(w)
        # "the 4c", "10h", "qs"; an ace only after "the"/"card" ("as", "ah" are words too)
        plural = before in _NUMBER_WORDS or before.isdigit() or before in ("both", "all")  # "the two 3s"
        if code and not plural and (code.group(1) != "a" or before in ("the", "card", "number")):
            found.append((code.group(1).upper() if code.group(1).isalpha() else code.group(1), code.group(2)))
            continue
        rank = _rank_of_token(w)
        if rank is None:
            if w.isdigit() and before in ("card", "cards", "block", "number"):
                found.append((w, None))  # "card 20": a number no card has
            continue
        # "two spaces", "1 slot", "by 1 place", "1 and a half cards", "the two threes" count, not name;
        # "the 4 card" names (a count of one card is "one card" / "a card", and "the 2 card widths" measures)
        card_named = (after == "card" and before == "the" and w not in ("one", "1")
                      and (words[i + 2] if i + 2 < len(words) else "") not in _CARD_UNITS)
        counts = not card_named and (after in _COUNTED or after in _PLURAL_RANKS
                                     or (after == "and" and words[i + 2:i + 4] == ["a", "half"]))
        named_by = before in ("card", "cards", "block", "number")
        if w == "one" and not named_by:
            continue  # "the one on the left" is a pronoun, not the ace
        is_name = (w in _RANK_WORDS or w.isdigit() or named_by or before in ("the", "a", "an")
                   or after == "of") and not counts
        if not is_name:
            continue
        suit = None
        if after == "of" and i + 2 < len(words) and words[i + 2] in _SUIT_WORDS:
            suit = _SUIT_WORDS[words[i + 2]]
        found.append((rank, suit))
    return found


def table_summary(codes: Sequence[str]) -> str:
    """"5d, 9c, 9s, Qc" in rank order: what the user is told the table has."""
    readable = [c for c in codes if c != UNKNOWN]
    order = sorted(readable, key=lambda c: (RANKS.index(parse_code(c).rank), parse_code(c).suit))
    text = ", ".join(order) if order else "no readable card"
    n_unknown = len(codes) - len(readable)
    return text + (f" and {n_unknown} unreadable" if n_unknown else "")


def check_named_cards(text: str, codes: Sequence[str]) -> None:
    """InterpretRefusal when the instruction names a card that is not on the table."""
    present = [parse_code(c) for c in codes if c != UNKNOWN]
    for rank, suit in named_cards(text):
        if rank not in RANKS:
            raise InterpretRefusal(f"there is no card {rank}: cards go A, 2-10, J, Q, K; "
                                   f"the table has {table_summary(codes)}", kind="card_not_seen")
        if not any(c.rank == rank and (suit is None or c.suit == suit) for c in present):
            what = f"the {rank} of {SUIT_NAMES[suit]}" if suit else f"card {rank}"
            raise InterpretRefusal(f"I don't see {what}: the table has {table_summary(codes)}", kind="card_not_seen")


_QUESTION_WORDS = frozenset({"what", "which", "where", "who", "whose", "why", "how", "when"})
_LEAD_FILLERS = frozenset({"ok", "okay", "so", "um", "uh", "hey", "now", "then", "and", "robot", "cardbot"})
_SWAP_WORDS = re.compile(r"\b(swap|swaps|swapping|exchange|exchanging|trade places)\b", re.IGNORECASE)


def check_one_move(text: str) -> None:
    """InterpretRefusal for what is not one move of one card, before the model is asked (it would
    give a pick and a place for any sentence): a question, or a swap of two cards."""
    words = re.findall(r"[a-z']+", text.lower())
    while words and words[0] in _LEAD_FILLERS:
        words.pop(0)
    if words and words[0] in _QUESTION_WORDS and words[:2] != ["how", "about"]:  # "how about moving ..." asks
        raise InterpretRefusal("that reads as a question; I only move cards: say which card goes where (e.g. "
                               "\"put the 7 left of the 3\"); `cardbot detect` (or :look in the REPL) shows what "
                               "I see", kind="question")
    if _SWAP_WORDS.search(text):
        raise InterpretRefusal("I move one card per instruction, so I cannot swap two: move one to a free spot, "
                               "then the other", kind="two_moves")


def wants_stack(text: str) -> bool:
    """Did the user ask to put the card on top of another?"""
    return bool(_STACK_WORDS.search(text))


@dataclass(frozen=True)
class PickChoice:
    index: int  # into the objects / cards given
    mass: float  # share of the start map on this card
    masses: tuple[float, ...]  # per card


def object_masses(heat: np.ndarray, centres_x: np.ndarray, centres_y: np.ndarray, cell: float,
                  positions_board: np.ndarray) -> np.ndarray:
    """Share of a heat map (H, W) on each object: each cell counts for the nearest object within
    CELL_RADIUS cells. positions_board (N, 2) -> (N,)."""
    if len(positions_board) == 0:
        return np.zeros(0)
    gx, gy = np.meshgrid(centres_x, centres_y)  # (H, W) each, row 0 on top
    cells = np.stack([gx.ravel(), gy.ravel()], axis=1)  # (H*W, 2)
    d = np.linalg.norm(cells[:, None, :] - positions_board[None, :, :], axis=2)  # (H*W, N)
    nearest = d.argmin(axis=1)  # (H*W,)
    near = d[np.arange(len(cells)), nearest] <= CELL_RADIUS * cell  # (H*W,)
    flat = np.asarray(heat, dtype=np.float64).ravel()  # (H*W,)
    return np.bincount(nearest[near], weights=flat[near], minlength=len(positions_board))  # (N,)


def choose_pick(heat_start: np.ndarray, grid, positions_board: np.ndarray, codes: Sequence[str],
                encoding: IdentityEncoding, min_mass: float = MIN_PICK_MASS) -> PickChoice:
    """The card the start map points at, or InterpretRefusal saying why there is none."""
    masses = object_masses(heat_start, grid.centres_x_np(), grid.centres_y_np(), grid.cell,
                           np.asarray(positions_board, dtype=np.float64).reshape(-1, 2))
    if len(masses) == 0:
        raise InterpretRefusal("I don't see any cards on the table; put some in the camera's view", kind="no_cards")
    best = int(np.argmax(masses))
    mass = float(masses[best])
    if mass < min_mass:
        second = np.argsort(masses)[::-1][:2]
        guesses = " or ".join(_label(codes[i]) for i in second if masses[i] > 0.05) or "no card"
        raise InterpretRefusal(f"I am not sure which card you mean: the model's pick is spread out "
                               f"({mass:.0%} on the likeliest card, {guesses}; {min_mass:.0%} needed); "
                               "name the card more clearly", kind="pick_unsure")
    code = codes[best]
    if code == UNKNOWN:
        raise InterpretRefusal("the card you mean is one I cannot read (its index is hidden or blurred); "
                               "turn it face up and fully into view", kind="pick_unreadable")
    twins = [c for i, c in enumerate(codes) if i != best and c != UNKNOWN and _same_identity(c, code, encoding)]
    if twins:
        names = " and ".join(_label(c) for c in [code, *twins])
        why = " (this model tells cards apart by rank only)" if encoding.rank_only else ""
        raise InterpretRefusal(f"two cards match: {names}; say which{why}, or take one away", kind="ambiguous")
    return PickChoice(best, mass, tuple(float(m) for m in masses))


def _same_identity(a: str, b: str, encoding: IdentityEncoding) -> bool:
    return encoding.vector(a) == encoding.vector(b)


def _label(code: str) -> str:
    from .planner import card_name

    return "the " + card_name(code)


@dataclass(frozen=True)
class PlaceChoice:
    target_board: tuple[float, float]
    target_mm: tuple[float, float]
    mass: float  # share of the end map within one cell of the target


def place_point(end_board: Sequence[float], heat_end: np.ndarray, grid, pitch_mm: tuple[float, float],
                min_mass: float = MIN_PLACE_MASS, mass: float | None = None,
                min_confidence: float = MIN_ANCHOR_END_CONFIDENCE) -> PlaceChoice:
    """The model's end point in table mm; InterpretRefusal when the model is unsure of it.

    mass: how sure the model is of the point when it did not come from the end map (an anchor
    end: model/anchor_end.py), refused below min_confidence; otherwise the end map's share near
    the point, refused below min_mass."""
    from .geometry import board_to_table

    point = np.asarray(end_board, dtype=np.float64).reshape(1, 2)  # (1, 2)
    if not np.all(np.isfinite(point)):
        raise InterpretRefusal("the model gave no usable place (not a number); try rephrasing", kind="place_unsure")
    if mass is not None and mass < min_confidence:
        raise InterpretRefusal(f"I am not sure where to put it: the model is {mass:.0%} sure of its best spot "
                               f"({min_confidence:.0%} needed); say where more plainly, e.g. \"one space left of "
                               "the 3\"", kind="place_unsure")
    if mass is None:  # the end map's point: its own threshold
        mass = float(object_masses(heat_end, grid.centres_x_np(), grid.centres_y_np(), grid.cell, point)[0])
        if mass < min_mass:
            raise InterpretRefusal(f"I am not sure where to put it: the model's place is spread out ({mass:.0%} "
                                   f"near its best spot, {min_mass:.0%} needed); say where more plainly, e.g. "
                                   "\"one space left of the 3\"", kind="place_unsure")
    target_mm = board_to_table(point, pitch_mm)[0]
    return PlaceChoice((float(point[0, 0]), float(point[0, 1])), (float(target_mm[0]), float(target_mm[1])), mass)


TABLE_PLACE_BOARD = 0.75  # board units: where the model's table places lie (corners at +-0.75, data/cards_world.py)
PLACE_MARGIN_MM = 10.0  # a table place's card centre stays this far inside the task area's edge


def place_on_task_area(end_board: Sequence[float], task_area_mm,
                       margin_mm: float = PLACE_MARGIN_MM) -> tuple[float, float]:
    """A place on the table, as the model gives it (board units: the centre at 0, the corners at
    +-TABLE_PLACE_BOARD), in the part of the table the arm works on (table mm).

    The model learned "the top left corner" and "the middle" on a board of 12 card pitches a
    side; the arm reaches far less than that (a Dobot on a card table: about 3 x 2 cards), so the
    board's corner is half a metre outside it. People mean the corner of the table they and the
    arm share: the board's places are scaled onto the task area's bounding box, less margin_mm."""
    area = np.asarray(task_area_mm, dtype=np.float64).reshape(-1, 2)  # (K, 2) table mm
    lo, hi = area.min(axis=0), area.max(axis=0)
    half = np.maximum((hi - lo) / 2 - margin_mm, 0.0)  # (2,)
    u = np.clip(np.asarray(end_board, dtype=np.float64).reshape(2) / TABLE_PLACE_BOARD, -1.0, 1.0)
    target = (lo + hi) / 2 + u * half
    return float(target[0]), float(target[1])


ALIGN_STEPS = (0.5, 1.0, 1.5, 2.0)  # card pitches: "half a card", "one space", "one and a half", "two spaces"
ALIGN_RADIUS = 0.25  # pitches: a model point this close to a layout spot means that spot


def align_place(target_mm: Sequence[float], centers_mm: np.ndarray, moved: int,
                pitch_mm: tuple[float, float], radius: float = ALIGN_RADIUS) -> tuple[tuple[float, float], float]:
    """The layout spot the model's place stands for, and how far the model's point was from it (mm).

    People place cards square to each other: "left of the 5" means one pitch left of the 5 and level
    with it, "between" the middle of two cards. The model finds the relation but its point can be
    a centimetre or two off (its grid has one cell per pitch); a spot at whole or half pitches in
    the eight directions from a card (the moved card included: "one space left"), or midway between
    two other cards, within `radius` pitches of the model's point replaces it. Otherwise the
    model's point stands, unchanged (distance 0)."""
    p = np.asarray(target_mm, dtype=np.float64)
    pitch = np.asarray(pitch_mm, dtype=np.float64)
    centres = np.asarray(centers_mm, dtype=np.float64).reshape(-1, 2)  # (N, 2)
    dirs = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy], dtype=np.float64)  # (8, 2)
    steps = dirs[None, :, None, :] * np.asarray(ALIGN_STEPS)[None, None, :, None] * pitch  # (1, 8, S, 2)
    spots = (centres[:, None, None, :] + steps).reshape(-1, 2)  # (N*8*S, 2)
    others = [i for i in range(len(centres)) if i != moved]
    mids = [(centres[i] + centres[j]) / 2 for k, i in enumerate(others) for j in others[k + 1:]]
    if mids:
        spots = np.concatenate([spots, np.array(mids)])
    d = np.linalg.norm((spots - p) / pitch, axis=1)  # in pitches
    best = int(np.argmin(d))
    if d[best] > radius:
        return (float(p[0]), float(p[1])), 0.0
    spot = spots[best]
    return (float(spot[0]), float(spot[1])), float(np.hypot(*(spot - p)))


def board_positions(centers_mm: np.ndarray, pitch_mm: tuple[float, float]) -> np.ndarray:
    """(N, 2) table mm -> (N, 2) board units."""
    if len(centers_mm) == 0:
        return np.zeros((0, 2))
    return table_to_board(centers_mm, pitch_mm)


def card_size_board(card_size_mm: tuple[float, float], pitch_mm: tuple[float, float]) -> float:
    """A card's side in board units (a Blocks block is 0.1524 on a pitch of 1/6)."""
    return float(np.mean(np.asarray(card_size_mm) / np.asarray(pitch_mm)) / 6.0)
