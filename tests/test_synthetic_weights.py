"""The shipped synthetic Lang-UNet (weights/synthetic-lang-unet.pt, card: weights/SYNTHETIC.md):
it loads, and it scores well on scenes it has never seen, drawn by a fresh `cardbot data synthetic`
run with another seed; an untrained net of the same shape fails the same bar."""

from __future__ import annotations

import json

import pytest
import torch
from typer.testing import CliRunner

from cardbot.cli.baselines_cmd import SYNTHETIC_WEIGHTS, add_eval
from cardbot.cli.common import new_app
from cardbot.cli.data_synthetic_cmd import add_to
from cardbot.model.baselines import train as T
from cardbot.model.baselines.data import encode, load_split
from cardbot.paths import weights_dir

WATCHDOG_S = 120
SHIPPED = weights_dir() / SYNTHETIC_WEIGHTS


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # the machine is shared
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def fresh_scenes(tmp_path_factory):
    """300 test instructions from a new generator run (seed 123; the shipped model saw seed 0)."""
    d = tmp_path_factory.mktemp("fresh")
    data_app = new_app("data")
    add_to(data_app)
    data_app.command("other")(lambda: None)  # two commands: "synthetic" stays a subcommand
    res = CliRunner().invoke(data_app, ["synthetic", "--out", str(d), "--seed", "123", "--size", "1500"])
    assert res.exit_code == 0, res.output
    return d


def _eval_json(args: list[str]) -> dict:
    eval_app = new_app("eval")
    add_eval(eval_app)
    eval_app.command("other")(lambda: None)
    res = CliRunner().invoke(eval_app, args)
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_shipped_file_is_a_small_synthetic_lang_unet():
    assert SHIPPED.is_file(), f"{SHIPPED} is shipped with the repository (see weights/SYNTHETIC.md)"
    assert SHIPPED.stat().st_size < 5_000_000  # weights only: no optimiser or resume state
    _, vocab, meta = T.load(SHIPPED)
    assert meta["model"] == "lang-unet" and meta["dataset"] == "synthetic"
    assert meta["val_metrics"]["start"]["ta"] >= 0.96  # its dev score, 96.66 % (the card)
    assert "resume" not in SHIPPED.name and len(vocab) > 10


def test_shipped_weights_score_fresh_scenes_by_default(fresh_scenes):
    test_file = fresh_scenes / "test.jsonl"
    explicit = _eval_json(["synthetic", str(test_file), "--weights", str(SHIPPED), "--json"])
    assert explicit["n"] == 300 and explicit["end"] is None
    assert explicit["start"]["ta"] >= 0.9, explicit
    assert explicit["start"]["mse"] < 0.1, explicit  # untrained (seed 0): 0.85
    assert _eval_json(["synthetic", str(test_file), "--json"]) == explicit  # the default --weights


def test_the_bar_fails_an_untrained_net_of_the_same_shape(fresh_scenes):
    model, vocab, meta = T.load(SHIPPED)
    torch.manual_seed(0)
    untrained = T.build(meta["model"], model.spec, meta["net_config"]).eval()
    data, _ = encode(load_split("synthetic", fresh_scenes, "test"), vocab, model.spec.n_identities)
    assert T.evaluate(untrained, data)["start"]["ta"] < 0.2
    assert T.evaluate(model, data)["start"]["ta"] >= 0.9
