"""The cards-world generator: scenes, unique descriptions, valid targets, the held-out split, files."""

import json
import math
from collections import Counter

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from cardbot.cards import parse_code
from cardbot.cli.common import new_app
from cardbot.cli.data_cards_cmd import add_to
from cardbot.data import cards_phrases as P
from cardbot.data.cards_corpus import MAX_WORDS, CorpusSizes, make_records, make_refusals, write_corpus
from cardbot.data.cards_intents import describe, sample_intent
from cardbot.data.cards_text import CATALOGUE, LEXICON, add_noise, typo
from cardbot.data.cards_world import (MARGIN_EXTREME, PITCH, PLACES, Ref, colour_of, label, resolve, sample_scene,
                                      target_ok)
from cardbot.data.scenes import read_scenes


@pytest.fixture(scope="module")
def train():
    return make_records(1500, 11, "train")


@pytest.fixture(scope="module")
def heldout():
    return make_records(800, 11, "heldout")


def test_same_seed_same_records_other_seed_other_records():
    a = [r.to_json() for r in make_records(40, 5, "train")]
    b = [r.to_json() for r in make_records(40, 5, "train")]
    c = [r.to_json() for r in make_records(40, 6, "train")]
    assert a == b
    assert a != c
    dev = [r.to_json() for r in make_records(40, 5, "dev")]
    assert {json.dumps(r["cards"]) for r in dev}.isdisjoint(json.dumps(r["cards"]) for r in a)  # dev: new scenes


def test_scenes_are_on_the_board_without_overlaps_and_repeat_ranks():
    rng = np.random.default_rng(1)
    sizes, repeated = Counter(), 0
    for _ in range(400):
        cards = sample_scene(rng)
        sizes[len(cards)] += 1
        assert 1 <= len(cards) <= 20
        assert len({c.code for c in cards}) == len(cards)
        for i, a in enumerate(cards):
            assert abs(a.x_board) <= 0.9 and abs(a.y_board) <= 0.9
            for b in cards[:i]:  # centres at least one pitch apart in x or in y (to 0.001)
                assert abs(a.x_board - b.x_board) >= PITCH - 1e-3 or abs(a.y_board - b.y_board) >= PITCH - 1e-3
        ranks = [parse_code(c.code).rank for c in cards]
        repeated += len(set(ranks)) < len(ranks)
    assert min(sizes) == 1 and max(sizes) == 20
    assert repeated > 100


def _brute_force_fits(ref: Ref, cards) -> list[int]:
    """Which cards fit a geometry-free description, counted directly from the codes."""
    out = []
    for i, c in enumerate(cards):
        card = parse_code(c.code)
        if ref.rank is not None and card.rank != ref.rank:
            continue
        if ref.suit is not None and card.suit != ref.suit:
            continue
        if ref.colour is not None and colour_of(card.suit) != ref.colour:
            continue
        out.append(i)
    return out


def test_every_description_picks_out_its_card_alone_with_a_margin():
    rng = np.random.default_rng(2)
    kinds = Counter()
    for _ in range(150):
        cards = sample_scene(rng)
        for i in range(len(cards)):
            for ref in describe(cards, i):
                kinds[ref.kind] += 1
                assert resolve(ref, cards) == (i,), (ref, cards)
                if ref.kind in ("rank", "code", "rank_colour", "suit", "colour"):
                    assert _brute_force_fits(ref, cards) == [i]
                if ref.kind == "extreme":  # the runner-up is clearly less far towards that side
                    axis = {"left": (0, -1), "right": (0, 1), "top": (1, 1), "bottom": (1, -1)}[ref.side]
                    values = sorted((c.position_board[axis[0]] * axis[1] for c in cards), reverse=True)
                    assert values[0] - values[1] >= MARGIN_EXTREME
    assert set(kinds) == {"rank", "code", "rank_colour", "suit", "colour", "extreme", "rank_extreme", "row_ordinal",
                          "nearest", "adjacent", "corner"}


def test_targets_are_on_the_board_off_other_cards_and_real_moves():
    rng = np.random.default_rng(3)
    kinds = Counter()
    for _ in range(600):
        cards = sample_scene(rng)
        intent = sample_intent(rng, cards)
        if intent is None:
            continue
        start, end = label(intent, cards)
        moved = resolve(intent.card, cards)[0]
        assert start == cards[moved].position_board
        kinds[intent.target.kind if intent.target else "select"] += 1
        if intent.target is None:
            assert end is None
            continue
        assert target_ok(end, cards, moved)
        assert abs(end[0]) <= 0.9 + 1e-9 and abs(end[1]) <= 0.9 + 1e-9
        for j, c in enumerate(cards):
            if j != moved:
                assert abs(end[0] - c.x_board) >= PITCH - 1e-3 or abs(end[1] - c.y_board) >= PITCH - 1e-3
        for anchor in (intent.target.anchor, intent.target.anchor2):
            if anchor is not None:
                assert len(resolve(anchor, cards)) == 1 and resolve(anchor, cards)[0] != moved
        if intent.target.kind == "place":
            assert end == PLACES[intent.target.place]
    assert set(kinds) == {"select", "rel", "self", "between", "place"}


def test_worked_labels_follow_the_written_conventions():
    from cardbot.data.cards_world import Intent, Target
    from cardbot.data.scenes import PlacedCard
    cards = (PlacedCard("5h", 0.0, 0.0), PlacedCard("9s", 0.5, 0.0), PlacedCard("Kd", -0.5, 0.5))
    five, nine = Ref("rank", rank="5"), Ref("code", rank="9", suit="s")
    king = Ref("rank_colour", rank="K", colour="red")
    assert label(Intent(king, Target("rel", "left", 1.0, anchor=five)), cards)[1] == (-1 / 6, 0.0)
    assert label(Intent(king, Target("rel", "below", 1.5, anchor=nine)), cards)[1] == (0.5, -0.25)
    assert label(Intent(king, Target("rel", "above_right", 1.0, anchor=five)), cards)[1] == (1 / 6, 1 / 6)
    assert label(Intent(king, Target("between", anchor=five, anchor2=nine)), cards)[1] == (0.25, 0.0)
    assert label(Intent(five, Target("self", "above", 2.0)), cards)[1] == (0.0, 1 / 3)
    assert label(Intent(five, Target("place", place="top_left")), cards)[1] == (-0.75, 0.75)
    assert label(Intent(Ref("extreme", side="left"), None), cards) == ((-0.5, 0.5), None)


def test_held_out_phrasings_never_reach_train_and_each_held_out_sentence_uses_one(train, heldout):
    held = {k for k, v in CATALOGUE.items() if v}
    assert len(held) >= 60
    for r in train + make_records(300, 11, "dev"):
        assert not held & set(r.extra["template"]), r.instruction
        assert r.extra["heldout"] is False
    for r in heldout:
        assert held & set(r.extra["template"]), r.instruction
    train_texts = {r.instruction.lower().rstrip(".!?") for r in train}
    assert not train_texts & {r.instruction.lower().rstrip(".!?") for r in heldout}


def test_held_out_phrasings_are_all_used_and_train_ones_mostly(train, heldout):
    used_held = {t for r in heldout for t in r.extra["template"] if CATALOGUE.get(t)}
    used_train = {t for r in train for t in r.extra["template"] if t in CATALOGUE}
    held = {k for k, v in CATALOGUE.items() if v}
    assert len(used_held) >= 0.9 * len(held), sorted(held - used_held)
    assert len(used_train) >= 0.9 * (len(CATALOGUE) - len(held))


def test_sentences_are_short_and_varied(train):
    assert all(len(r.instruction.split()) <= MAX_WORDS + 2 for r in train)
    assert len({r.instruction for r in train}) > 0.97 * len(train)
    first_words = Counter(r.instruction.split()[0].lower().strip(",") for r in train)
    assert len(first_words) > 30
    noise = Counter(n.split(":")[0] for r in train for n in r.extra["noise"])
    assert 0.04 < noise["block"] / len(train) < 0.12  # only sentences with the word "card" can change
    assert 0.10 < noise["typo"] / len(train) < 0.25


def test_typos_can_be_undone_and_noise_is_seeded():
    rng = np.random.default_rng(4)
    for word in ("seven", "queen", "above", "between", "diamonds", "leftmost"):
        bad = typo(word, rng)
        assert bad is not None and bad != word and bad not in LEXICON
    a = add_noise("move the card two spaces to the left of the seven", np.random.default_rng(9), 1.0, 1.0)
    b = add_noise("move the card two spaces to the left of the seven", np.random.default_rng(9), 1.0, 1.0)
    assert a == b and "block" in a[0] and a[1][0] == "block"


def test_refusals_name_an_ambiguous_or_missing_card():
    for r in make_refusals(200, 1):
        assert r.start_board is None and r.end_board is None
        ref = Ref(**{k: v for k, v in r.extra["intent"]["card"].items() if k != "anchor"})
        n = len(resolve(ref, r.cards))
        assert (n >= 2) if r.refuse.startswith("ambiguous") else (n == 0)


def test_every_rank_and_suit_word_is_in_the_tables():
    assert set(P.RANK_WORDS) == {"A", "2", "3", "4", "5", "6", "7", "8", "9", "10", "J", "Q", "K"}
    assert math.isclose(PITCH, 1 / 6)


def test_write_corpus_and_the_cli_write_the_counts_they_report(tmp_path):
    manifest = write_corpus(tmp_path / "a", seed=3, sizes=CorpusSizes(60, 10, 10, 5))
    counts = manifest["counts"]
    assert {k: counts[k] for k in ("train", "dev", "heldout", "refusals")} == {"train": 60, "dev": 10, "heldout": 10,
                                                                              "refusals": 5}
    assert counts["heldout-val"] + counts["heldout-test"] <= 10
    for split, n in manifest["counts"].items():
        assert len(read_scenes(tmp_path / "a" / f"{split}.jsonl")) == n
    app = new_app("data")
    add_to(app)
    app.command("other")(lambda: None)  # a sub-app with one command would hide the command name
    result = CliRunner().invoke(app, ["cards", "--out", str(tmp_path / "b"), "--size", "40", "--seed", "3", "--check"])
    assert result.exit_code == 0, result.output
    assert "train            40" in result.output and "solver agrees on 40/40 train labels" in result.output
    assert "solver agrees on 2/2 heldout labels" in result.output
    bad = CliRunner().invoke(app, ["cards", "--out", str(tmp_path / "c"), "--size", "0"])
    assert bad.exit_code == 2 and "--size must be at least 1" in bad.output
    assert isinstance(typer.Typer, type)


def test_blocks_sentences_are_kept_only_when_their_numbers_stay_cards():
    from cardbot.data.cards_blocks import as_cards, card_scene, keeps_labels
    assert keeps_labels("Move block 6 one and a half columns to the right of block 8.")
    assert not keeps_labels("Move block 11 to the right of block 6.")  # block 11 has no card of rank 11
    assert not keeps_labels("Put block 10 in the first open space above block 1.")
    assert not keeps_labels("Take block number one and put it below block 3")
    assert not keeps_labels("the 14th block moved next to the 12th block")
    assert as_cards("Move Block 6 so the blocks touch") == "Move Card 6 so the cards touch"
    codes = card_scene(20, np.random.default_rng(0))
    assert len(set(codes)) == 20 and [c[:-1] for c in codes[1:10]] == [str(n) for n in range(2, 11)]
    assert all(c[:-1] in ("A", "J", "Q", "K") for c in codes[:1] + codes[10:])


def test_blocks_dev_read_as_cards_keeps_positions_and_labels(shared_dir):
    from cardbot.data.blocks import load_blocks
    from cardbot.data.cards_blocks import blocks_as_cards
    path = shared_dir / "data" / "blocks" / "devset.json.gz"
    records, n_read = blocks_as_cards(path)
    originals = {e.source: e for e in load_blocks(path)}
    assert 100 < len(records) < n_read
    for r in records:
        e = originals[r.extra["source"]]
        assert r.start_board == e.start_board and r.end_board == e.end_board
        assert [c.position_board for c in r.cards] == [o.position_board for o in e.objects]
        for n in {int(d) for d in __import__("re").findall(r"\d+", r.instruction)}:
            assert r.cards[n - 1].code[:-1] == str(n)  # "card n" is block n and the only card of rank n
        assert "block" not in r.instruction.lower()


def test_the_held_out_halves_split_the_phrasings_and_each_line_uses_only_its_half(heldout, tmp_path):
    from cardbot.data.heldout_halves import line_half, phrasing_half, phrasings_by_half, split_halves

    halves = phrasings_by_half()
    assert sorted(halves["val"] + halves["test"]) == sorted(k for k, held in CATALOGUE.items() if held)
    assert min(len(halves["val"]), len(halves["test"])) > 40  # about half each (109 in all)
    # the rule sessions 12-14 chose designs by: an id's half must not change, or val and test would mix
    assert phrasing_half("rel.left:west of {a}") == "val" and phrasing_half("polite:kindly {s}") == "val"
    assert phrasing_half("between:in the gap between {a} and {b}") == "test"
    parts = split_halves(heldout)
    assert len(parts["val"]) + len(parts["test"]) < len(heldout) and min(map(len, parts.values())) > 100
    for half, records in parts.items():
        for r in records:
            used = [t for t in r.extra["template"] if CATALOGUE.get(t)]
            assert used and all(t in halves[half] for t in used)
    mixed = [r for r in heldout if line_half(r.extra["template"]) is None]
    assert all(len({phrasing_half(t) for t in r.extra["template"] if CATALOGUE.get(t)}) == 2 for r in mixed)
    write_corpus(tmp_path, seed=11, sizes=CorpusSizes(40, 10, 200, 5))
    on_disk = {h: read_scenes(tmp_path / f"heldout-{h}.jsonl") for h in ("val", "test")}
    written = split_halves(read_scenes(tmp_path / "heldout.jsonl"))
    assert {h: [r.instruction for r in rs] for h, rs in on_disk.items()} == \
        {h: [r.instruction for r in rs] for h, rs in written.items()}
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["heldout_halves"] == halves
