"""Generated card scenes as extra Blocks training data (training/blocks_aux.py, train blocks --aux-scenes)."""

import json

import pytest
import torch
import typer
from typer.testing import CliRunner

from cardbot.cli import train_cmd
from cardbot.errors import BadInput
from cardbot.training.blocks_aux import aux_examples
from cardbot.training.loop import paths_for


def _line(instruction, cards, start, end):
    return json.dumps({"instruction": instruction, "cards": [{"card": c, "x": x, "y": y} for c, x, y in cards],
                       "start": start, "end": end})


def _scene_file(tmp_path, n_plain=1):
    lines = [_line("put the king card left of card 3", [("Kh", 0.5, 0.0), ("3c", 0.0, 0.0)], [0.5, 0.0], [-1 / 6, 0.0]),
             _line("move the red king left of the 3", [("Kh", 0.5, 0.0), ("3c", 0.0, 0.0)], [0.5, 0.0], [-1 / 6, 0]),
             _line("move the king left of the 3c", [("Kh", 0.5, 0.0), ("3c", 0.0, 0.0)], [0.5, 0.0], [-1 / 6, 0]),
             _line("move the 3 up", [("3h", 0.5, 0.0), ("3c", 0.0, 0.0)], [0.0, 0.0], [0.0, 1 / 6])]
    lines += [_line(f"select card {k}", [(f"{k}d", 0.1 * k, 0.2)], [0.1 * k, 0.2], None) for k in range(2, 2 + n_plain)]
    path = tmp_path / "train.jsonl"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_only_lines_a_number_model_can_answer_read_as_blocks(tmp_path):
    ex = aux_examples(_scene_file(tmp_path), 100)
    # kept: the plain king line and the selection; dropped: a colour word, a card code, two 3s on the table
    assert [e.instruction for e in ex] == ["put the 13 block left of block 3", "select block 2"]
    king, three = ex[0].objects
    assert len(king.identity) == 20 and king.identity[12] == 1.0 and sum(king.identity) == 1.0  # K = block 13
    assert three.identity[2] == 1.0
    assert ex[0].end_board == pytest.approx((-1 / 6, 0.0)) and ex[1].end_board is None


def test_the_limit_takes_a_seeded_sample(tmp_path):
    path = _scene_file(tmp_path, n_plain=8)
    a, b = aux_examples(path, 3, seed=1), aux_examples(path, 3, seed=1)
    assert len(a) == 3 and [e.instruction for e in a] == [e.instruction for e in b]
    with pytest.raises(BadInput, match="not found"):
        aux_examples(tmp_path / "missing.jsonl", 3)
    with pytest.raises(BadInput, match="1 or more"):
        aux_examples(path, -1)


def test_train_blocks_with_aux_scenes_records_them(tmp_path):
    from test_train import make_files

    make_files(tmp_path, n_train=2, n_dev=1)
    app = typer.Typer()
    app.command("noop")(lambda: None)
    train_cmd.register(app)
    out = tmp_path / "m.pt"
    r = CliRunner().invoke(app, ["train", "blocks", "--data", str(tmp_path), "--epochs", "1", "--out", str(out),
                                 "--aux-scenes", str(_scene_file(tmp_path)), "--set", "batch_size=8",
                                 "--set", "model.channels=8", "--set", "model.embed_dim=8",
                                 "--set", "model.lstm_hidden=8"])
    assert r.exit_code == 0, r.output
    ckpt = torch.load(paths_for(out)[1], weights_only=True)
    assert ckpt["data"]["n_aux"] == 2 and len(ckpt["data"]["aux_sha256"]) == 64
    assert "select" in ckpt["vocabulary"]  # a word only the aux lines say
