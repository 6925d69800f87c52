"""The paper's metrics against hand-computed cases, and `cardbot eval blocks` end to end."""

import gzip
import json
import math
import random

import pytest
import torch
import typer
from typer.testing import CliRunner

from cardbot.cli import eval_cmd
from cardbot.evaluate import BLOCK_LENGTH, clustered_se, move_group, paired_comparison, point_metrics


def test_metrics_by_hand():
    gold = torch.tensor([[0.0, 0.0], [0.5, 0.5], [-1.0, 1.0], [0.2, -0.2]])
    pred = torch.tensor([[0.03, -0.04], [0.5, 0.56], [-1.0, 1.0], [0.5, 0.2]])
    m = point_metrics(pred, gold)
    d2 = [0.03 ** 2 + 0.04 ** 2, 0.06 ** 2, 0.0, 0.3 ** 2 + 0.4 ** 2]
    assert m.mse == pytest.approx(sum(d2) / 4)
    assert m.ta == pytest.approx(2 / 4)  # |dy| = 0.06 fails, 0.3/0.4 fail
    assert m.mean_blocks == pytest.approx((0.05 + 0.06 + 0.0 + 0.5) / 4 / BLOCK_LENGTH)


def test_tolerance_is_strict_and_per_axis():
    gold = torch.zeros(2, 2)
    pred = torch.tensor([[0.0499, 0.0499], [0.05, 0.0]])
    assert point_metrics(pred, gold).ta == 0.5  # 0.05 itself is not "< tol"


def test_empty_and_bad_shapes():
    assert math.isnan(point_metrics(torch.zeros(0, 2), torch.zeros(0, 2)).ta)
    with pytest.raises(ValueError):
        point_metrics(torch.zeros(3, 2), torch.zeros(2, 2))


def _app():
    app = typer.Typer()
    app.command("noop")(lambda: None)
    eval_cmd.register(app)
    return app


def test_eval_cli_json_on_a_tiny_file(tmp_path):
    """A small model trained for a few steps, scored through the CLI on a file written here."""
    from test_train import make_files, tiny_config
    from cardbot.data.blocks import load_blocks
    from cardbot.training.loop import train

    train_file, dev_file = make_files(tmp_path)
    out = tmp_path / "m.pt"
    train(load_blocks(train_file), load_blocks(dev_file), out, tiny_config(epochs=1), progress=False)
    r = CliRunner().invoke(_app(), ["eval", "blocks", str(dev_file), "--weights", str(out), "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["n"] == len(load_blocks(dev_file))
    for point in ("start", "end"):
        assert set(res[point]) == {"mse", "ta", "mean_blocks"} and 0 <= res[point]["ta"] <= 1


def test_clustered_standard_error_by_hand():
    # mean 0.5; the two groups' summed deviations +1 and -1: sqrt(2/1 * 2) / 4
    assert clustered_se([1, 1, 0, 0], ["a", "a", "b", "b"]) == pytest.approx(0.5)
    # each line its own group: sqrt(4/3 * 4 * 0.25) / 4, the binomial error with N - 1
    assert clustered_se([1, 1, 0, 0], ["a", "b", "c", "d"]) == pytest.approx((4 / 3) ** 0.5 / 4)
    assert math.isnan(clustered_se([1, 0], ["a", "a"]))  # one group: no estimate
    with pytest.raises(ValueError):
        clustered_se([1, 0], ["a"])


def test_paired_comparison_by_hand():
    c = paired_comparison([True, True, False, False], [True, False, False, False], ["a", "a", "b", "b"])
    assert (c["ta"], c["ta_other"], c["diff"]) == (0.5, 0.25, 0.25)
    # differences 0, 1 | 0, 0 around 0.25: group sums +0.5, -0.5
    assert c["diff_se"] == pytest.approx((2 * 0.5) ** 0.5 / 4)
    same = paired_comparison([True, False, True], [True, False, True], ["a", "b", "c"])
    assert same["diff"] == 0 and same["diff_se"] == 0
    with pytest.raises(ValueError):
        paired_comparison([True], [True, False], ["a"])


def test_a_blocks_sentence_belongs_to_its_move():
    from cardbot.data import Example

    def ex(source):
        return Example("move 1 left", (), (0.0, 0.0), (0.0, 0.0), source)
    assert move_group(ex("devset.json.gz:3/7/2")) == move_group(ex("devset.json.gz:3/7/0")) == "devset.json.gz:3/7"
    assert move_group(ex("devset.json.gz:3/8/0")) != move_group(ex("devset.json.gz:3/7/0"))
    assert move_group(ex("heldout.jsonl:12")) == "heldout.jsonl:12"  # a scene line is its own


def test_eval_cli_against_a_second_model(tmp_path):
    """--against scores both models on the same lines: its TAs are the two models' own, paired."""
    from test_train import make_files, tiny_config
    from cardbot.data.blocks import load_blocks
    from cardbot.training.loop import train

    train_file, dev_file = make_files(tmp_path)
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    train(load_blocks(train_file), load_blocks(dev_file), a, tiny_config(epochs=1), progress=False)
    train(load_blocks(train_file), load_blocks(dev_file), b, tiny_config(epochs=2, seed=5), progress=False)

    def run(*args):
        r = CliRunner().invoke(_app(), ["eval", "blocks", str(dev_file), "--json", *args])
        assert r.exit_code == 0, r.output
        return json.loads(r.stdout.strip().splitlines()[-1])
    alone_a, alone_b = run("--weights", str(a)), run("--weights", str(b))
    both = run("--weights", str(a), "--against", str(b))
    c = both["against"]
    assert c["weights"] == "b.pt" and c["groups"] == 2 * 10  # 2 dev worlds of 10 moves, 2 sentences each
    for point in ("start", "end"):
        assert c[point]["ta"] == pytest.approx(alone_a[point]["ta"])
        assert c[point]["ta_other"] == pytest.approx(alone_b[point]["ta"])
        assert c[point]["diff"] == pytest.approx(alone_a[point]["ta"] - alone_b[point]["ta"])
    self_cmp = run("--weights", str(a), "--against", str(a))["against"]
    assert self_cmp["end"]["diff"] == 0 and self_cmp["end"]["diff_se"] == 0
    r = CliRunner().invoke(_app(), ["eval", "blocks", str(dev_file), "--weights", str(a), "--against", str(b)])
    assert r.exit_code == 0 and "against b.pt" in r.output and "points" in r.output

    from test_train import _world
    one = tmp_path / "one.json.gz"  # a single move: no standard error, and strict JSON says null
    with gzip.open(one, "wt") as f:
        f.write(json.dumps(_world(random.Random(3), 1)) + "\n")
    r = CliRunner().invoke(_app(), ["eval", "blocks", str(one), "--weights", str(a), "--against", str(b), "--json"])
    assert r.exit_code == 0, r.output

    def no_nan(name):
        raise AssertionError(f"{name} in JSON")
    c = json.loads(r.stdout.strip().splitlines()[-1], parse_constant=no_nan)["against"]
    assert c["groups"] == 1 and c["end"]["diff_se"] is None and c["end"]["ta_se"] is None
    t = CliRunner().invoke(_app(), ["eval", "blocks", str(one), "--weights", str(a), "--against", str(b)])
    assert t.exit_code == 0 and "points" in t.output


def test_eval_cli_bad_weights_is_one_red_line(tmp_path):
    from test_train import make_files

    _, dev_file = make_files(tmp_path)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"nope")
    r = CliRunner().invoke(_app(), ["eval", "blocks", str(dev_file), "--weights", str(bad)])
    assert r.exit_code == 2
    assert "error:" in r.output and "not a loadable weights file" in r.output
    assert "Traceback" not in r.output
    from test_train import tiny_config
    from cardbot.data.blocks import load_blocks
    from cardbot.training.loop import train

    good = tmp_path / "good.pt"
    train(load_blocks(dev_file), load_blocks(dev_file), good, tiny_config(epochs=1), progress=False)
    r = CliRunner().invoke(_app(), ["eval", "blocks", str(dev_file), "--weights", str(good), "--against", str(bad)])
    assert r.exit_code == 2 and "not a loadable weights file" in r.output and "Traceback" not in r.output
