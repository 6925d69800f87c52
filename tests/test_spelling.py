"""Typo repair (cardbot/language/spelling.py): the rules on small vocabularies, then the real
shipped vocabulary through `cardbot say` on the virtual tabletop."""

import json

import pytest
from typer.testing import CliRunner

from cardbot.cli.app import app
from cardbot.language import Vocabulary
from cardbot.language.spelling import one_edit, repair, repair_word

KNOWN = {"diamond", "diamonds", "above", "below", "spades", "spade", "club", "cube", "clubs", "heart", "her"}


def test_one_edit_covers_the_four_slips():
    near = one_edit("diamond")
    assert {"diamnd", "diamodn", "diamoond", "diamand"} <= near  # drop, swap, double, change
    assert "diamond" not in one_edit("damnod")  # two edits away


@pytest.mark.parametrize("typed, meant", [("diamnd", "diamond"), ("abvoe", "above"), ("spadse", "spades"),
                                          ("clubbs", "clubs"), ("xyzzy", None), ("below", None)])
def test_unique_neighbour_is_taken_known_and_odd_words_left(typed, meant):
    assert repair_word(typed, KNOWN) == meant


def test_ties_stay_unknown_unless_one_is_preferred_or_keeps_the_length():
    assert repair_word("cub", KNOWN) is None  # club or cube: a blank beats a guess
    assert repair_word("cub", KNOWN, preferred={"club"}) == "club"
    assert repair_word("hert", KNOWN) is None  # heart (insert) and her (drop), neither the typed length
    assert repair_word("hert", KNOWN | {"hurt"}) == "hurt"  # a changed letter keeps the length


def test_short_words_and_numbers_are_not_touched():
    assert repair_word("ot", {"to", "of"}) is None
    assert repair_word("7th", {"7"}) is None


def test_vocabulary_encode_repairs_only_when_asked():
    vocab = Vocabulary.build([["move", "the", "diamond", "above"]])
    assert vocab.encode(["the", "diamnod"]) == ([vocab.id("the"), 1], ["diamnod"])
    assert repair(["the", "daimnodd", "zzzz"], vocab) == (["the", "daimnodd", "zzzz"], [])  # three edits: kept
    ids, unknown = vocab.encode(["the", "diamnd", "zzzz"], repair=True)
    assert ids == [vocab.id("the"), vocab.id("diamond"), 1] and unknown == ["zzzz"]


def _typo_the_model_lacks(vocab, word: str) -> str:
    """A swap or doubled letter of `word` that the vocabulary does not hold and repairs to `word`
    (the shipped vocabulary keeps the typos it saw often, so the test looks rather than assumes)."""
    for i in range(1, len(word) - 1):
        for typed in (word[:i] + word[i + 1] + word[i] + word[i + 2:], word[:i] + word[i] + word[i:]):
            if typed not in vocab and repair([typed], vocab)[0] == [word]:
                return typed
    pytest.skip(f"every slip of {word!r} is in the vocabulary")


def test_say_reads_a_typo_as_the_word_and_plans_the_same_move(tmp_path, monkeypatch):
    from cardbot.assistant import default_weights_path
    from cardbot.model.checkpoint import load_model

    weights = default_weights_path()
    if not weights.is_file():
        pytest.skip("no shipped card model")
    monkeypatch.setenv("CARDBOT_HOME", str(tmp_path / "home"))
    vocab = load_model(weights).vocab
    typed = _typo_the_model_lacks(vocab, "spades")
    runs = {}
    for word in ("spades", typed):
        r = CliRunner().invoke(app, ["say", f"put the jack of clubs above the ten of {word}", "--json",
                                     "--weights", str(weights)])
        assert r.exit_code == 0, r.output
        runs[word] = json.loads(r.stdout.strip().splitlines()[-1])
    fixed = runs[typed]
    assert fixed["repaired_words"] == [[typed, "spades"]] and fixed["unknown_words"] == []
    assert fixed["read_as"].endswith("ten of spades") and fixed["tokens"] == runs["spades"]["tokens"]
    assert fixed["place"] == runs["spades"]["place"] and fixed["pick"] == runs["spades"]["pick"]
