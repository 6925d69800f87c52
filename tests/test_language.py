"""Tokeniser, number words, reference/count tagging and the vocabulary."""

import pytest

from cardbot.errors import BadInput
from cardbot.language import Vocabulary, token_texts, tokenize


def test_lower_case_and_punctuation_removed():
    assert token_texts("Move Block, please!  (now)") == ["move", "block", "please", "now"]


def test_apostrophes_do_not_split_words():
    assert token_texts("the table's edge") == ["the", "tables", "edge"]


@pytest.mark.parametrize("text", ["block 6", "block six", "block #6", "block 6th", "block sixth", "block6"])
def test_every_spelling_of_six_is_one_token(text):
    assert token_texts(text) == ["block", "6"]


def test_compound_numbers_and_suffixes():
    assert token_texts("block twenty-one") == ["block", "21"]
    assert token_texts("the twentieth block") == ["the", "20", "block"]
    assert token_texts("the 11's right side") == ["the", "11", "right", "side"]


def test_references_versus_counts():
    toks = tokenize("Move block 6 two spaces left of the 14th block and 3 blocks from 5")
    refs = [(t.text, t.is_reference) for t in toks if t.number is not None]
    assert refs == [("6", True), ("2", False), ("14", True), ("3", False), ("5", True)]
    # "one" as a count, but "block one" and "number one" name a block
    assert [t.is_reference for t in tokenize("one and a half columns") if t.number is not None] == [False]
    assert [t.is_reference for t in tokenize("block one") if t.number is not None] == [True]


def test_vocabulary_encode_reports_unknown_words():
    vocab = Vocabulary.build([["move", "block", "6"], ["move", "left"]], always=["20"])
    ids, unknown = vocab.encode(["move", "blok", "20", "zebra"])
    assert ids[0] == vocab.id("move") and ids[2] == vocab.id("20")
    assert ids[1] == ids[3] == 1  # <unk>
    assert unknown == ["blok", "zebra"]
    assert vocab.words[:2] == ("<pad>", "<unk>")


def test_vocabulary_min_count():
    vocab = Vocabulary.build([["a", "a", "b"]], min_count=2)
    assert "a" in vocab and "b" not in vocab


def test_damaged_vocabulary_is_refused():
    with pytest.raises(BadInput):
        Vocabulary(("move", "block"))
