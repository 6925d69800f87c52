"""interpret: instruction checks, card words, named cards, heat-map mass -> one card or a refusal."""

import numpy as np
import pytest

from cardbot import interpret as ip
from cardbot.errors import BadInput
from cardbot.language import Vocabulary
from cardbot.model.grid import Grid

GRID = Grid()  # 13 x 13, cell 1/6
ENC = ip.IdentityEncoding("block-rank", 20)


def heat_at(points_and_mass):
    """A (13, 13) heat map with the given mass at the cells of the given board points."""
    heat = np.zeros((13, 13))
    for (x, y), m in points_and_mass:
        row, col = (int(v) for v in GRID.cell_of(__import__("torch").tensor([x, y])))
        heat[row, col] += m
    return heat


@pytest.mark.parametrize("text", ["", "   ", "\t\n"])
def test_empty_instruction_is_bad_input(text):
    with pytest.raises(BadInput, match="empty"):
        ip.check_instruction(text)


def test_too_long_instruction_is_bad_input():
    with pytest.raises(BadInput, match="too long"):
        ip.check_instruction("move " * (ip.DEFAULT_MAX_TOKENS + 1))


def test_non_text_bytes_are_bad_input():
    raw = b"move the \xff\xfe 7".decode("utf-8", errors="surrogateescape")
    with pytest.raises(BadInput, match="not text"):
        ip.check_instruction(raw)
    with pytest.raises(BadInput, match="control"):
        ip.check_instruction("move\x00 the 7")


def test_check_instruction_tidies_whitespace():
    assert ip.check_instruction("  move   the 7\tleft ") == "move the 7 left"


def test_card_words_become_block_words_for_a_blocks_model():
    vocab = Vocabulary(("<pad>", "<unk>", "block", "move", "the", "left", "of"))
    assert ip.adapt_instruction("Move card 7 left of the King", ENC, vocab) == "Move block 7 left of the 13"
    assert ip.adapt_instruction("move the ace", ENC, vocab) == "move the 1"
    # a vocabulary that knows "card" keeps it
    vocab2 = Vocabulary(("<pad>", "<unk>", "card", "move"))
    assert ip.adapt_instruction("move card 7", ENC, vocab2) == "move card 7"


def test_named_cards_skip_counts():
    assert ip.named_cards("move card 7 two spaces left of the 3") == [("7", None), ("3", None)]
    assert ip.named_cards("put the queen of hearts on the king") == [("Q", "h"), ("K", None)]
    assert ip.named_cards("move the one on the left one space up") == []
    # "the 4 card" names the 4; "one card", "2 card widths" measure
    assert ip.named_cards("Pick up the 4 card and place it above the six.") == [("4", None), ("6", None)]
    assert ip.named_cards("move the ten card one card to the left") == [("10", None)]
    assert ip.named_cards("slide the 5 the 2 card widths to the right") == [("5", None)]
    with pytest.raises(ip.InterpretRefusal, match="I don't see card 4"):
        ip.check_named_cards("Pick up the 4 card and place it above the six.", ["6h", "9c", "Kd"])
    for text in ("move the 5 1 slot left", "push it 1 position up", "the jack right by 1 place",
                 "the 10 1 and a half cards to the right", "the left one of the two threes", "the lower of the two 3s",
                 "shift it 1 spot towards the bottom"):
        assert all(rank not in ("A", "2") for rank, _ in ip.named_cards(text)), text


def test_named_cards_read_card_codes():
    assert ip.named_cards("take the 4c and set it left of the black 7.") == [("4", "c"), ("7", None)]
    assert ip.named_cards("move 10H next to the qs") == [("10", "h"), ("Q", "s")]
    assert ip.named_cards("put the As above card ah") == [("A", "s"), ("A", "h")]
    assert ip.named_cards("slide it as far as the jack goes") == [("J", None)]  # "as" is a word here
    with pytest.raises(ip.InterpretRefusal, match="I don't see the 4 of clubs") as info:
        ip.check_named_cards("take the 4c and set it left of the black 7", ["7s", "4d", "9h"])
    assert info.value.kind == "card_not_seen"


def test_missing_named_card_is_refused_with_the_table():
    with pytest.raises(ip.InterpretRefusal, match=r"I don't see card 7: the table has A[a-z], 3s, 5d, 9c"):
        ip.check_named_cards("move card 7 left of the 3", ["9c", "3s", "Ah", "5d"])
    with pytest.raises(ip.InterpretRefusal, match="the 7 of hearts"):
        ip.check_named_cards("move the 7 of hearts up", ["7c", "3s"])
    with pytest.raises(ip.InterpretRefusal, match="no card 20"):
        ip.check_named_cards("move block 20 up", ["7c"])
    ip.check_named_cards("move the 7 of clubs two spaces up", ["7c", "3s"])  # present: no error


def test_pick_is_the_card_holding_the_mass():
    pos = np.array([[0.0, 0.0], [0.5, 0.5], [-0.5, 0.0]])
    heat = heat_at([((0.5, 0.5), 0.9), ((0.0, 0.0), 0.1)])
    choice = ip.choose_pick(heat, GRID, pos, ["7c", "3s", "Ah"], ENC)
    assert choice.index == 1 and choice.mass == pytest.approx(0.9)
    assert choice.masses[0] == pytest.approx(0.1) and choice.masses[2] == 0.0


def test_spread_mass_is_refused():
    pos = np.array([[0.0, 0.0], [0.5, 0.5]])
    heat = heat_at([((0.5, 0.5), 0.4), ((0.0, 0.0), 0.3), ((-0.8, -0.8), 0.3)])
    with pytest.raises(ip.InterpretRefusal, match="not sure which card"):
        ip.choose_pick(heat, GRID, pos, ["7c", "3s"], ENC)


def test_two_cards_of_one_rank_are_refused_for_a_rank_only_model():
    pos = np.array([[0.0, 0.0], [0.5, 0.5]])
    heat = heat_at([((0.0, 0.0), 0.95)])
    with pytest.raises(ip.InterpretRefusal, match="two cards match: the 7 of hearts and the 7 of clubs; say which"):
        ip.choose_pick(heat, GRID, pos, ["7h", "7c"], ENC)


def test_unreadable_card_cannot_be_picked():
    pos = np.array([[0.0, 0.0]])
    with pytest.raises(ip.InterpretRefusal, match="cannot read"):
        ip.choose_pick(heat_at([((0.0, 0.0), 1.0)]), GRID, pos, ["unknown"], ENC)


def test_no_cards_is_refused():
    with pytest.raises(ip.InterpretRefusal, match="don't see any cards"):
        ip.choose_pick(np.zeros((13, 13)), GRID, np.zeros((0, 2)), [], ENC)


def test_identity_vector_is_rank_number():
    v = ENC.vector("Kh")
    assert len(v) == 20 and v[12] == 1.0 and sum(v) == 1.0
    assert ENC.vector("As")[0] == 1.0
    assert sum(ENC.vector("unknown")) == 0.0
    with pytest.raises(ip.InterpretRefusal, match="too few"):
        ip.identity_encoding({}, 10)
    with pytest.raises(ip.InterpretRefusal, match="not known"):
        ip.identity_encoding({"identity_encoding": "colour-wheel"}, 20).vector("7h")


def test_place_point_maps_board_to_table_mm():
    pitch = (73.0, 98.0)
    spot = ip.place_point((1 / 6, -1 / 6), heat_at([((1 / 6, -1 / 6), 0.95)]), GRID, pitch)
    assert spot.target_mm == pytest.approx((73.0, -98.0))
    assert spot.mass == pytest.approx(0.95)
    with pytest.raises(ip.InterpretRefusal, match="where to put it"):
        ip.place_point((0.0, 0.0), np.full((13, 13), 1 / 169), GRID, pitch)
    # an end map with a fifth of its mass elsewhere is a guess (MIN_PLACE_MASS, chosen on Blocks dev)
    with pytest.raises(ip.InterpretRefusal, match=r"\(80% near its best spot, 90% needed\)") as info:
        ip.place_point((1 / 6, -1 / 6), heat_at([((1 / 6, -1 / 6), 0.8)]), GRID, pitch)
    assert info.value.kind == "place_unsure"
    # an anchor end brings its own probability: the end map is not asked
    flat = np.full((13, 13), 1 / 169)
    assert ip.place_point((0.0, 0.0), flat, GRID, pitch, mass=0.7).mass == pytest.approx(0.7)
    with pytest.raises(ip.InterpretRefusal, match="where to put it") as info:
        ip.place_point((1 / 6, -1 / 6), heat_at([((1 / 6, -1 / 6), 0.8)]), GRID, pitch, mass=0.01)
    assert info.value.kind == "place_unsure"
    # the anchor end's threshold is its own: a clear end map does not save an unsure anchor end
    with pytest.raises(ip.InterpretRefusal, match="35% sure") as info:
        ip.place_point((1 / 6, -1 / 6), heat_at([((1 / 6, -1 / 6), 0.8)]), GRID, pitch, mass=0.35)
    assert info.value.kind == "place_unsure"
    assert ip.place_point((0.0, 0.0), flat, GRID, pitch, mass=0.35, min_confidence=0.3).mass == pytest.approx(0.35)
    assert ip.place_point((0.0, 0.0), flat, GRID, pitch, mass=ip.MIN_ANCHOR_END_CONFIDENCE).target_mm == (0.0, 0.0)


def test_stack_words():
    assert ip.wants_stack("put the 7 on top of the 3")
    assert not ip.wants_stack("put the 7 above the 3")


def test_align_place_squares_a_near_miss_and_leaves_a_far_one():
    from cardbot.interpret import align_place

    pitch = (73.0, 98.0)
    cards = np.array([[0.0, 0.0], [200.0, 0.0], [0.0, -98.0]])  # the moved card is index 2
    # 9 mm and 6 mm off "one pitch left of card 0": that spot
    (x, y), off = align_place((-64.0, 6.0), cards, 2, pitch)
    assert (x, y) == (-73.0, 0.0) and off == pytest.approx(np.hypot(9, 6))
    # midway between the two other cards
    (x, y), _ = align_place((101.0, 4.0), cards, 2, pitch)
    assert (x, y) == (100.0, 0.0)
    # nowhere near a layout spot (0.3 pitch from the nearest): the model's point stands
    (x, y), off = align_place((-20.0, 30.0), cards, 2, pitch)
    assert (x, y) == (-20.0, 30.0) and off == 0.0
    # the moved card's own spot is not a target, but steps from it are ("one space left")
    (x, y), _ = align_place((-70.0, -95.0), cards, 2, pitch)
    assert (x, y) == (-73.0, -98.0)


def test_a_place_on_the_table_is_scaled_onto_the_task_area():
    from cardbot.interpret import PLACE_MARGIN_MM, TABLE_PLACE_BOARD, place_on_task_area

    area = [(-120.0, -70.0), (120.0, -70.0), (120.0, 70.0), (-120.0, 70.0)]  # table mm
    m = PLACE_MARGIN_MM
    c = TABLE_PLACE_BOARD
    assert place_on_task_area((-c, c), area) == pytest.approx((-120 + m, 70 - m))  # the top left corner
    assert place_on_task_area((c, -c), area) == pytest.approx((120 - m, -70 + m))
    assert place_on_task_area((0.0, 0.0), area) == pytest.approx((0.0, 0.0))  # the middle
    assert place_on_task_area((c, 0.0), area) == pytest.approx((120 - m, 0.0))  # the right edge
    assert place_on_task_area((2 * c, -3 * c), area) == pytest.approx((120 - m, -70 + m))  # never past the corner
    # an area away from the table's origin: its own middle
    shifted = [(x + 300.0, y - 50.0) for x, y in area]
    assert place_on_task_area((0.0, 0.0), shifted) == pytest.approx((300.0, -50.0))
    assert place_on_task_area((-c, -c), shifted, margin_mm=0.0) == pytest.approx((180.0, -120.0))
    # an area narrower than twice the margin: its middle line
    assert place_on_task_area((c, c), [(0, 0), (15, 0), (15, 100), (0, 100)]) == pytest.approx((7.5, 100 - m))


@pytest.mark.parametrize("text, kind", [("what cards do you see", "question"), ("Which card is the 7?", "question"),
                                        ("um, where is the jack", "question"), ("swap the 2 and the 6", "two_moves"),
                                        ("exchange the king with the queen please", "two_moves")])
def test_questions_and_swaps_are_not_one_move(text, kind):
    with pytest.raises(ip.InterpretRefusal) as info:
        ip.check_one_move(text)
    assert info.value.kind == kind


@pytest.mark.parametrize("text", ["move the 7 left of the 3", "how about moving the 7 up", "put the which-way card",
                                  "can you put the 6 where the 2 is?", "now put the queen below the 5"])
def test_a_move_passes_check_one_move(text):
    ip.check_one_move(text)
