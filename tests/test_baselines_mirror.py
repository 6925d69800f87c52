"""Mirror augmentation of the synthetic scenes (cardbot.model.baselines.mirror) and its use in the
baselines trainer (TrainSettings.mirror)."""

from __future__ import annotations

import random

import pytest
import torch

from cardbot.data.synthetic import SynthObject, SynthRecord, check_record, draw_record
from cardbot.data.synthetic_templates import TEMPLATES
from cardbot.errors import BadInput
from cardbot.language import Vocabulary
from cardbot.model.baselines import train as T
from cardbot.model.baselines.mirror import (AXES, MirrorInvalid, draw_variants, mirror_pool, mirror_record,
                                            mirror_variants)

WATCHDOG_S = 200


pytestmark = pytest.mark.usefixtures("torch_one_thread")


def O(kind: str, x: float, y: float, size: float = 2.0) -> SynthObject:  # noqa: E743
    return SynthObject(kind, x, y, size)


def test_relation_swaps_the_direction_words_and_the_scene():
    objs = (O("pear", 0.0, 0.0), O("apple", -0.5, 0.1), O("apple", 0.5, 0.6), O("lemon", 0.3, -0.7))
    r = SynthRecord("please pick up the apple to the left of the pear", objs, 1, "relation")
    assert check_record(r) == [1]
    mx = mirror_record(r, "x")
    assert mx.instruction == "please pick up the apple to the right of the pear"
    assert [o.position_board for o in mx.objects] == [(0.0, 0.0), (0.5, 0.1), (-0.5, 0.6), (-0.3, -0.7)]
    assert mx.answer == 1 and check_record(mx) == [1]
    up = SynthRecord("pick up the apple up from the pear", (O("pear", 0.0, -0.4), O("apple", 0.1, 0.3),
                                                          O("apple", 0.7, -0.5)), 1, "relation")
    my = mirror_record(up, "y")
    assert my.instruction == "pick up the apple down from the pear"  # the verb's "up" stays
    assert my.objects[1].position_board == (0.1, -0.3) and check_record(my) == [1]
    assert mirror_record(up, "xy").instruction == "pick up the apple down from the pear"


def test_size_keeps_its_sentence_under_every_mirror():
    objs = (O("onion", 0.2, 0.4, 1.2), O("onion", -0.6, -0.3, 2.9), O("pear", 0.5, -0.5, 3.0))
    r = SynthRecord("grab the largest onion", objs, 1, "size")
    for axis in AXES:
        m = mirror_record(r, axis)
        assert m.instruction == r.instruction and check_record(m) == [1]
        assert [o.size for o in m.objects] == [o.size for o in objs]


def _row(kind_of, y: float, xs) -> tuple[SynthObject, ...]:
    return tuple(O(kind_of(k), x, y) for k, x in enumerate(xs))


def test_row_end_swaps_ends_in_x_and_keeps_them_in_y():
    row = _row(lambda k: "apple", 0.5, (-0.6, -0.3, 0.0, 0.3))
    r = SynthRecord("take the apple at the left end of the row of apples", row + (O("apple", 0.2, -0.4),), 0, "row_end")
    assert check_record(r) == [0]
    mx = mirror_record(r, "x")
    assert mx.instruction == "take the apple at the right end of the row of apples" and check_record(mx) == [0]
    r2 = SynthRecord("take the left-most apple from the row of apples", r.objects, 0, "row_end")
    assert mirror_record(r2, "x").instruction == "take the right-most apple from the row of apples"
    assert mirror_record(r2, "y").instruction == r2.instruction


def test_row_nth_recounts_from_the_left_and_flips_the_row():
    top = _row(lambda k: "pear" if k in (0, 2, 3) else "lemon", 0.5, (-0.6, -0.3, 0.0, 0.3))
    bottom = _row(lambda k: "pear", -0.4, (-0.5, -0.2, 0.1))
    r = SynthRecord("pick the 1st pear from the left in the top row", top + bottom, 0, "row_nth")
    assert check_record(r) == [0]
    mx = mirror_record(r, "x")  # pears of the top row, from the left after the mirror: 3, 2, 0
    assert mx.instruction == "pick the 3rd pear from the left in the top row" and check_record(mx) == [0]
    my = mirror_record(r, "y")
    assert my.instruction == "pick the 1st pear from the left in the bottom row" and check_record(my) == [0]
    assert mirror_record(r, "xy").instruction == "pick the 3rd pear from the left in the bottom row"
    r2 = SynthRecord("get the second pear of the uppermost row", top + bottom, 2, "row_nth")
    assert mirror_record(r2, "y").instruction == "get the second pear of the bottommost row"


def test_a_mirror_that_changes_the_answer_is_refused():
    five = _row(lambda k: "apple", 0.5, (-0.8, -0.5, -0.2, 0.1, 0.4))
    r = SynthRecord("pick the first apple in the top row", five + _row(lambda k: "pear", -0.4, (-0.5, -0.2, 0.1)),
                    0, "row_nth")
    assert check_record(r) == [0]
    with pytest.raises(MirrorInvalid, match="number 5"):  # the 5th from the left has no wording
        mirror_record(r, "x")
    # a row at the ROW_TOL limit: grouped from the top it is one row, flipped it splits in two
    edge = (O("apple", -0.5, 0.05), O("apple", -0.2, 0.045), O("apple", 0.1, 0.03), O("pear", 0.5, 0.0),
            O("apple", 0.3, -0.6))
    r = SynthRecord("grab the leftmost apple from the row of apples", edge, 0, "row_end")
    assert check_record(r) == [0]
    with pytest.raises(MirrorInvalid, match=r"answers \[\]"):
        mirror_record(r, "y")
    assert [m.instruction for m in mirror_variants(r)] == ["grab the rightmost apple from the row of apples"]
    with pytest.raises(BadInput, match="axis"):
        mirror_record(r, "z")


def test_every_mirror_of_generated_records_is_sound():
    """On the generator's own records: each kept mirror reads back and has exactly the original
    answer, its objects are the original's reflected, and size and relation keep all three."""
    rng = random.Random(7)
    kept = {t: 0 for t in TEMPLATES}
    for k in range(160):
        r = draw_record(rng, TEMPLATES[k % len(TEMPLATES)])
        variants = mirror_variants(r)
        if r.template in ("size", "relation"):
            assert len(variants) == 3
        for m in variants:
            assert check_record(m) == [r.answer]
            assert [o.kind for o in m.objects] == [o.kind for o in r.objects]
            assert all(abs(abs(a.x_board) - abs(b.x_board)) < 1e-12 and abs(abs(a.y_board) - abs(b.y_board)) < 1e-12
                       for a, b in zip(m.objects, r.objects))
        kept[r.template] += len(variants)
    assert all(n > 0 for n in kept.values())


def test_the_pool_and_the_draws():
    objs = (O("pear", 0.0, 0.0), O("apple", -0.5, 0.1), O("apple", 0.5, 0.6))
    left = SynthRecord("pick the apple left of the pear", objs, 1, "relation")
    size = SynthRecord("pick the largest pear", objs, 0, "size")
    words = "pick the apple left right of pear largest".split()
    pool, choices, counts = mirror_pool([left, size], Vocabulary.build([words]))
    assert counts.tolist() == [4, 4] and len(pool) == 8 and choices[:, 0].tolist() == [0, 1]
    assert pool[int(choices[0, 1])].instruction == "pick the apple right of the pear"
    no_right = Vocabulary.build([[w for w in words if w != "right"]])
    _, _, counts = mirror_pool([left, size], no_right)
    assert counts.tolist() == [2, 4]  # the x and xy mirrors say "right", unknown there; the y mirror stays
    _, choices, counts = mirror_pool([left, size], Vocabulary.build([words]))
    gen = torch.Generator().manual_seed(0)
    drawn = torch.cat([draw_variants(torch.tensor([0, 1, 1]), choices, counts, gen) for _ in range(400)])
    hits = torch.bincount(drawn, minlength=8)
    assert set(drawn.tolist()) == set(range(8))  # every variant is drawn, none of the -1 padding
    assert hits[choices[1]].sum() == 800 and hits.min() > 60
    with pytest.raises(BadInput, match="no training records"):
        mirror_pool([], Vocabulary.build([words]))


def test_training_with_mirrors_resumes_and_is_off_by_default(synth_dir, tmp_path):
    assert T.TrainSettings().mirror is False
    two = T.TrainSettings(epochs=2, batch_size=8, max_train=24, max_val=8, mirror=True)
    lines: list[str] = []
    whole = T.train("lstm", "synthetic", synth_dir, two, log=lines.append)
    assert "mirror: 24 training examples" in lines[0] and len(whole.history) == 2
    plain = T.train("lstm", "synthetic", synth_dir, T.TrainSettings(epochs=2, batch_size=8, max_train=24, max_val=8))
    assert [h["loss"] for h in plain.history] != [h["loss"] for h in whole.history]
    one = T.TrainSettings(epochs=1, batch_size=8, max_train=24, max_val=8, mirror=True)
    out = tmp_path / "m.pt"
    T.train("lstm", "synthetic", synth_dir, one, out=out)
    resumed = T.train("lstm", "synthetic", synth_dir, two, out=out, resume=True)
    assert [h["loss"] for h in resumed.history] == [h["loss"] for h in whole.history]
    for a, b in zip(resumed.model.state_dict().values(), whole.model.state_dict().values()):
        assert torch.equal(a, b)
    _, _, meta = T.load(out)
    assert meta["train_settings"]["mirror"] is True


def test_mirrors_are_refused_for_blocks(tmp_path):
    with pytest.raises(BadInput, match="synthetic dataset only"):
        T.train("lstm", "blocks", tmp_path, T.TrainSettings(mirror=True))
