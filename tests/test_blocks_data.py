"""The Blocks loader on the shared corpus files and on small files written here."""

import gzip
import json
import math
from pathlib import Path

import pytest

from cardbot.data.blocks import BlocksDataError, default_blocks_dir, load_blocks, split_path

BLOCKS = default_blocks_dir()
needs_corpus = pytest.mark.skipif(not (BLOCKS / "devset.json.gz").is_file(),
                                  reason=f"Blocks corpus not found at {BLOCKS} (set CARDBOT_BLOCKS_DIR)")


def _raw_groups(path):
    with gzip.open(path, "rt") as f:
        return [json.loads(line) for line in f]


@needs_corpus
@pytest.mark.parametrize("split,expected,paper", [("train", 3704, 3712), ("dev", 697, 699)])
def test_selection_counts_match_the_paper(split, expected, paper):
    examples = load_blocks(split_path(BLOCKS, split))
    assert len(examples) == expected
    assert abs(len(examples) - paper) <= 10  # the paper: "tokenisation shifts these by a few"


@needs_corpus
def test_dev_labels_are_the_moved_block_in_the_board_frame():
    examples = load_blocks(split_path(BLOCKS, "dev"))
    worlds = _raw_groups(split_path(BLOCKS, "dev"))
    for ex in examples[:60]:
        w, g, s = (int(v) for v in ex.source.split(":")[1].split("/"))
        group = worlds[w]["notes"][g]
        before, after = worlds[w]["states"][group["start"]], worlds[w]["states"][group["finish"]]
        assert ex.instruction == group["notes"][s]
        assert len(ex.objects) == 20
        moved = [i for i in range(20) if before[i] != after[i]]
        assert len(moved) == 1
        k = moved[0]
        assert ex.start_board == (before[k][0], before[k][2])  # board (x, y) = corpus (x, z)
        assert ex.end_board == (after[k][0], after[k][2])
        assert ex.objects[k].position_board == ex.start_board
        assert ex.objects[k].identity[k] == 1.0 and sum(ex.objects[k].identity) == 1.0
        assert math.isclose(ex.objects[k].size, 0.1524)


@needs_corpus
def test_above_means_larger_board_y():
    """The frame check: for 'X above block N', the end lies above block N (larger y)."""
    import re
    examples = load_blocks(split_path(BLOCKS, "train"))
    steps = []
    for ex in examples:
        m = re.search(r"directly above block (\d+)", ex.instruction.lower())
        if m and int(m.group(1)) <= 20:
            anchor = ex.objects[int(m.group(1)) - 1].position_board
            steps.append(ex.end_board[1] - anchor[1])
    assert len(steps) >= 5
    assert sorted(steps)[len(steps) // 2] > 0.1


def _write(path: Path, worlds: list[dict]) -> Path:
    with gzip.open(path, "wt") as f:
        for w in worlds:
            f.write(json.dumps(w) + "\n")
    return path


def _world(n=20, decoration="digit", note_type="A0", sentences=("move block 2 left of block 1",)):
    before = [[0.1 * i - 1, 0.1, 0.05 * i] for i in range(n)]
    after = [list(b) for b in before]
    after[1] = [0.5, 0.1, -0.5]
    return {"decoration": decoration, "side_length": 0.1524, "states": [before, after],
            "notes": [{"type": note_type, "start": 0, "finish": 1, "notes": list(sentences), "users": []}]}


def test_selection_rules(tmp_path):
    long_sentence = " ".join(["word"] * 40)
    path = _write(tmp_path / "t.json.gz", [
        _world(sentences=("move block 2 down", long_sentence, "word " * 38 + "end")),
        _world(decoration="logo"), _world(note_type="A1"), _world(n=19)])
    examples = load_blocks(path)
    assert [e.instruction for e in examples] == ["move block 2 down", "word " * 38 + "end"]
    assert examples[0].start_board == (-0.9, 0.05) and examples[0].end_board == (0.5, -0.5)


def test_bad_files_raise_a_clear_error(tmp_path):
    with pytest.raises(BlocksDataError, match="not found"):
        load_blocks(tmp_path / "missing.json.gz")
    bad = tmp_path / "bad.json.gz"
    bad.write_bytes(b"not gzip")
    with pytest.raises(BlocksDataError, match="not a gzipped JSON-lines"):
        load_blocks(bad)
    broken = _write(tmp_path / "broken.json.gz", [{"decoration": "digit", "notes": []}])
    with pytest.raises(BlocksDataError, match="not in the Blocks format"):
        load_blocks(broken)
    two = _world()
    two["states"][1][3] = [0.9, 0.1, 0.9]  # two blocks moved
    with pytest.raises(BlocksDataError, match="moves 2 blocks"):
        load_blocks(_write(tmp_path / "two.json.gz", [two]))
