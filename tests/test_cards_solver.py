"""The rule-based solver: agreement with the generator's labels, and hand-worked sentences."""

import pytest

from cardbot.data.cards_corpus import make_records, make_refusals
from cardbot.data.cards_solver import analyse, normalise, solve
from cardbot.data.scenes import PlacedCard

P = 1 / 6
TOL = 1e-6


def _agrees(record) -> bool:
    a = solve(record.instruction, record.cards)
    if a is None or max(abs(a.start[0] - record.start_board[0]), abs(a.start[1] - record.start_board[1])) > TOL:
        return False
    if record.end_board is None:
        return a.end is None
    return a.end is not None and max(abs(a.end[0] - record.end_board[0]), abs(a.end[1] - record.end_board[1])) <= TOL


@pytest.mark.parametrize("split, n", [("train", 1500), ("dev", 300), ("heldout", 1500)])
def test_solver_reproduces_every_generated_label(split, n):
    records = make_records(n, 23, split)
    wrong = [r.instruction for r in records if not _agrees(r)]
    assert wrong == []


def test_solver_refuses_every_refusal_example():
    for r in make_refusals(300, 23):
        a = analyse(r.instruction, r.cards)
        assert a.answer is None
        assert a.reason == ("ambiguous" if r.refuse.startswith("ambiguous") else "no_match"), r.instruction


SCENE = (PlacedCard("3h", 0.0, 0.0), PlacedCard("9s", 0.5, 0.0), PlacedCard("Qd", -0.5, 0.5),
         PlacedCard("Qc", 0.2, 0.5), PlacedCard("7d", -0.5, -0.5))


@pytest.mark.parametrize("text, start, end", [
    ("move card 3 two spaces left of the 9", (0.0, 0.0), (0.5 - 2 * P, 0.0)),
    ("Could you please put the three to the right of the 7 of diamonds?", (0.0, 0.0), (-0.5 + P, -0.5)),
    ("pick up the red queen", (-0.5, 0.5), None),
    ("Grab the black queen.", (0.2, 0.5), None),
    ("line up the 3 squarely above the nine of spades", (0.0, 0.0), (0.5, P)),
    ("put the 9 in the top left corner", (0.5, 0.0), (-0.75, 0.75)),
    ("slide the 3 one and a half cards down", (0.0, 0.0), (0.0, -0.25)),
    ("place the 7 halfway between the 3 and the 9", (-0.5, -0.5), (0.25, 0.0)),
    ("move the 7 diagonally above and to the right of the nine of spades", (-0.5, -0.5), (0.5 + P, P)),
    ("the leftmost queen should go in the middle of the table", (-0.5, 0.5), (0.0, 0.0)),
    ("mvoe the 3 two spaces to the lfet of the 9", (0.0, 0.0), (0.5 - 2 * P, 0.0)),
    ("take the 3h and put it next to the 9S on the right", (0.0, 0.0), (0.5 + P, 0.0)),
    ("move the card nearest the 9 one space below the Qc", (0.0, 0.0), (0.2, 0.5 - P)),
    ("select the rightmost card", (0.5, 0.0), None),
    ("move the 3 block to the middle of the right edge", (0.0, 0.0), (0.75, 0.0)),
])
def test_hand_worked_sentences(text, start, end):
    a = solve(text, SCENE)
    assert a is not None, text
    assert a.start == pytest.approx(start, abs=TOL)
    assert (a.end is None) if end is None else a.end == pytest.approx(end, abs=TOL)


@pytest.mark.parametrize("text, reason", [
    ("move the queen to the middle of the table", "ambiguous"),  # two queens, no colour or side
    ("pick up the 5 of clubs", "no_match"),
    ("put the 3 above the king", "no_match"),
    ("fly me to the moon", "unparsed"),
    ("move the 3", "unparsed"),  # where to?
    ("", "unparsed"),
    ("move the 3 to the left", "unparsed"),  # a step needs a distance
])
def test_what_it_will_not_answer(text, reason):
    a = analyse(text, SCENE)
    assert a.answer is None and a.reason == reason


def test_normalise_codes_hyphens_typos_and_blocks():
    assert normalise("Put the 10S on the left-hand side of block 4, thnaks") == [
        "put", "the", "#10s", "on", "the", "left", "hand", "side", "of", "card", "4", "thanks"]
    assert normalise("the left-most card") == ["the", "leftmost", "card"]
    assert normalise("the centre") == ["the", "center"]
