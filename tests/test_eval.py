"""The paper's metrics against hand-computed cases, and `cardbot eval blocks` end to end."""

import json
import math

import pytest
import torch
import typer
from typer.testing import CliRunner

from cardbot.cli import eval_cmd
from cardbot.evaluate import BLOCK_LENGTH, point_metrics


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


def test_eval_cli_bad_weights_is_one_red_line(tmp_path):
    from test_train import make_files

    _, dev_file = make_files(tmp_path)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"nope")
    r = CliRunner().invoke(_app(), ["eval", "blocks", str(dev_file), "--weights", str(bad)])
    assert r.exit_code == 2
    assert "error:" in r.output and "not a loadable weights file" in r.output
    assert "Traceback" not in r.output
