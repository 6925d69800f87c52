"""The Table I models: forward shapes, NoGround decoding, a training step, checkpoints, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cardbot.cli.baselines_cmd import add_eval, add_train
from cardbot.cli.common import new_app
from cardbot.data import Example
from cardbot.data.synthetic import write_dataset
from cardbot.errors import BadInput
from cardbot.model.baselines import MODELS, OFFSETS, STEP_BOARD, ModelSpec, render
from cardbot.model.baselines import train as T
from cardbot.model.baselines.data import build_vocab, encode, load_split, noground_labels, spec_for
from cardbot.model.baselines.noground import decode_noground
from cardbot.model.grid import SceneObject

WATCHDOG_S = 200


pytestmark = pytest.mark.usefixtures("torch_one_thread")


@pytest.fixture(scope="module")
def synth_batch(synth_dir):
    ex = load_split("synthetic", synth_dir, "train")[:12]
    vocab = build_vocab(ex)
    data, unknown = encode(ex, vocab, 12)
    assert unknown == []
    return spec_for("synthetic", vocab), data


def blocks_like_examples(n: int = 6) -> list[Example]:
    """20 numbered blocks on a lattice; "move block a next to block b": the end is b + one offset."""
    objs = tuple(SceneObject(((k % 5) / 3 - 0.66, (k // 5) / 3 - 0.5), tuple(float(j == k) for j in range(20)),
                             0.1524, f"block {k + 1}") for k in range(20))
    out = []
    for i in range(n):
        a, b, off = i, (i + 7) % 20, OFFSETS[i % 8]
        end = (objs[b].position_board[0] + off[0] * STEP_BOARD, objs[b].position_board[1] + off[1] * STEP_BOARD)
        out.append(Example(f"move block {a + 1} next to block {b + 1}", objs, objs[a].position_board, end, f"t:{i}"))
    return out


@pytest.fixture(scope="module")
def blocks_batch():
    ex = blocks_like_examples()
    vocab = build_vocab(ex)
    data, _ = encode(ex, vocab, 20)
    return spec_for("blocks", vocab), data


@pytest.mark.parametrize("name", list(MODELS))
def test_forward_shapes_both_datasets(name, synth_batch, blocks_batch):
    for spec, data in (synth_batch, blocks_batch):
        torch.manual_seed(0)
        model = MODELS[name](spec).eval()
        with torch.no_grad():
            out = model(data)
        assert out.start.shape == (len(data), 2) and out.end.shape == (len(data), 2)
        assert torch.isfinite(out.start).all() and torch.isfinite(out.end).all()
        if not spec.predicts_end:
            assert torch.equal(out.start, out.end)  # synthetic: only the start is predicted


def test_center_and_random():
    spec = ModelSpec(vocab_size=5, n_identities=20, max_objects=20, predicts_end=True)
    data, _ = encode(blocks_like_examples(4), build_vocab(blocks_like_examples(4)), 20)
    out = MODELS["center"](spec)(data)
    assert out.start.abs().max() == 0 and out.end.abs().max() == 0
    a, b = MODELS["random"](spec)(data), MODELS["random"](spec)(data)
    assert torch.equal(a.start, b.start)  # seeded: repeatable
    assert a.start.abs().max() <= 1 and not torch.equal(a.start, a.end)


def test_noground_labels_and_decoding(blocks_batch):
    spec, data = blocks_batch
    # labels: example i moves block i next to block i+7 with offset i % 8
    assert data.start_obj.tolist() == list(range(len(data)))
    assert data.anchor_obj.tolist() == [(i + 7) % 20 for i in range(len(data))]
    assert data.offset.tolist() == [i % 8 for i in range(len(data))]
    # decoding: logits naming block 3 to move, block 10 as anchor, offset NE
    b = len(data)
    s, a, o = torch.full((b, 20), -5.0), torch.full((b, 20), -5.0), torch.zeros(b, 8)
    s[:, 2], a[:, 9], o[:, 1] = 5.0, 5.0, 5.0
    out = decode_noground(s, a, o, data, predicts_end=True)
    assert torch.allclose(out.start, data.positions[:, 2])
    assert torch.allclose(out.end, data.positions[:, 9] + torch.tensor([STEP_BOARD, STEP_BOARD]))


def test_noground_picks_only_identities_in_the_scene():
    # an identity absent from the scene can never be chosen, however high its score
    pos = torch.tensor([[[0.1, 0.2], [0.5, -0.5]]])  # (1, 2, 2)
    ident = torch.zeros(1, 2, 12)
    ident[0, 0, 4] = ident[0, 1, 7] = 1.0
    start_obj, anchor_obj, offset = noground_labels(pos, torch.ones(1, 2, dtype=torch.bool), pos[:, 1], pos[:, 0])
    assert start_obj.tolist() == [1]
    from cardbot.model.baselines.common import Batch

    batch = Batch(torch.ones(1, 1, dtype=torch.long), torch.ones(1, 1, dtype=torch.bool), pos, ident, torch.ones(1, 2),
                  torch.ones(1, 2, dtype=torch.bool), pos[:, 1], pos[:, 0], torch.tensor([False]), start_obj,
                  anchor_obj, offset)
    logits = torch.zeros(1, 12)
    logits[0, 0], logits[0, 7] = 10.0, 1.0  # kind 0 is absent; kind 7 is the second object
    out = decode_noground(logits, logits, torch.zeros(1, 8), batch, predicts_end=False)
    assert out.start.tolist() == [[0.5, -0.5]]


def test_render_draws_each_object_in_its_colour():
    from cardbot.model.baselines.common import Batch, palette

    spec = ModelSpec(vocab_size=3, n_identities=12, max_objects=24, predicts_end=False, image_size=48)
    pos = torch.tensor([[[-0.5, 0.5], [0.5, -0.5]]])
    ident = torch.zeros(1, 2, 12)
    ident[0, 0, 3] = ident[0, 1, 8] = 1.0
    z = torch.zeros(1, dtype=torch.long)
    batch = Batch(torch.ones(1, 1, dtype=torch.long), torch.ones(1, 1, dtype=torch.bool), pos, ident,
                  torch.tensor([[3.0, 1.0]]), torch.ones(1, 2, dtype=torch.bool), pos[:, 0], pos[:, 0],
                  torch.tensor([False]), z, z, z)
    img = render(batch, spec)  # (1, 3, 48, 48); row 0 is the top (y = +1)
    assert img.shape == (1, 3, 48, 48)
    assert torch.allclose(img[0, :, 12, 12], palette(12)[3])  # (-0.5, +0.5): upper left
    assert torch.allclose(img[0, :, 36, 36], palette(12)[8])  # (+0.5, -0.5): lower right
    assert img[0, :, 12, 36].abs().sum() == 0  # nothing upper right
    big, small = (img[0, :, :24, :24].sum(0) > 0).sum(), (img[0, :, 24:, 24:].sum(0) > 0).sum()
    assert big > 2 * small > 0  # the size-3 disc is larger than the size-1 disc


@pytest.mark.parametrize("name", [n for n in MODELS if n not in ("center", "random")])
def test_a_few_training_steps_lower_the_loss(name, synth_batch, blocks_batch):
    for spec, data in (synth_batch, blocks_batch):
        data = data.take(torch.arange(6))
        torch.manual_seed(0)
        model = MODELS[name](spec)
        model.train()
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        with torch.no_grad():
            model.eval()
            before = float(model.loss(model(data), data))
        model.train()
        for _ in range(5):
            loss = model.loss(model(data), data)
            opt.zero_grad()
            loss.backward()
            opt.step()
        model.eval()
        with torch.no_grad():
            after = float(model.loss(model(data), data))
        assert after < before, f"{name}: loss {before:.4f} -> {after:.4f}"


def test_train_save_load_and_cli(synth_dir, tmp_path):
    settings = T.TrainSettings(epochs=1, batch_size=8, max_train=24, max_val=8)
    r = T.train("lang-fcnet", "synthetic", synth_dir, settings)
    assert r.epochs == 1.0 and len(r.history) == 1
    path = tmp_path / "fc.pt"
    T.save(r, "lang-fcnet", "synthetic", path, settings)
    model, vocab, meta = T.load(path)
    assert meta["model"] == "lang-fcnet" and vocab == r.vocab
    test, _ = encode(load_split("synthetic", synth_dir, "test"), vocab, 12)
    assert T.evaluate(model, test) == T.evaluate(r.model, test)
    with pytest.raises(T.BaselineWeightsError, match="trained on 'synthetic'"):
        T.load_any(path, "blocks")

    train_app, eval_app = new_app("train"), new_app("eval")
    add_train(train_app)
    train_app.command("other")(lambda: None)  # two commands: "baseline" stays a subcommand
    add_eval(eval_app)
    runner = CliRunner()
    w = tmp_path / "lstm.pt"
    res = runner.invoke(train_app, ["baseline", "lstm", "synthetic", "--data", str(synth_dir), "--out", str(w),
                                    "--epochs", "1", "--max-train", "16"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(eval_app, ["synthetic", str(synth_dir / "test.jsonl"), "--weights", str(w), "--json"])
    assert res.exit_code == 0, res.output
    m = json.loads(res.stdout.strip().splitlines()[-1])
    assert set(m) == {"n", "start", "end"} and m["end"] is None and m["n"] == 12
    assert set(m["start"]) == {"mse", "ta", "mean_blocks"} and math.isfinite(m["start"]["mse"])
    res = runner.invoke(eval_app, ["synthetic", str(synth_dir / "test.jsonl"), "--model", "center", "--json"])
    assert res.exit_code == 0, res.output
    centre = json.loads(res.stdout.strip().splitlines()[-1])
    recs = [json.loads(line) for line in (synth_dir / "test.jsonl").read_text().splitlines()]
    expect = sum(r["start"][0] ** 2 + r["start"][1] ** 2 for r in recs) / len(recs)
    assert centre["start"]["mse"] == pytest.approx(expect)
    res = runner.invoke(eval_app, ["synthetic", str(synth_dir / "test.jsonl"), "--model", "lang-unet"])
    assert res.exit_code == 2 and "must be trained first" in res.output
    res = runner.invoke(eval_app, ["synthetic", str(synth_dir / "test.jsonl"), "--model", "nope"])
    assert res.exit_code == 2 and "unknown model" in res.output


def test_a_plain_lang_unet_checkpoint_scores_on_synthetic(synth_batch, tmp_path):
    from cardbot.model.checkpoint import make_checkpoint, save_checkpoint
    from cardbot.model.baselines.pipelined import LangUNetModel, lang_unet_config

    spec, data = synth_batch
    torch.manual_seed(0)
    wrapped = LangUNetModel(spec).eval()
    from cardbot.language import Vocabulary

    words = Vocabulary(tuple(["<pad>", "<unk>"] + [f"w{i}" for i in range(spec.vocab_size - 2)]))
    path = tmp_path / "lu.pt"
    save_checkpoint(make_checkpoint(wrapped.net, words), path)
    model, vocab, meta = T.load_any(path, "synthetic")
    assert meta["model"] == "lang-unet" and vocab == words
    assert T.evaluate(model, data) == T.evaluate(wrapped, data)
    twenty = LangUNetModel(ModelSpec(vocab_size=spec.vocab_size, n_identities=20, max_objects=20, predicts_end=True))
    save_checkpoint(make_checkpoint(twenty.net, words), tmp_path / "blocks.pt")
    with pytest.raises(T.BaselineWeightsError, match="20 identity channels"):
        T.load_any(tmp_path / "blocks.pt", "synthetic")
    assert lang_unet_config(spec).n_identities == 12


def test_training_goes_on_from_a_checkpoint(synth_dir, tmp_path):
    settings = T.TrainSettings(epochs=1, batch_size=8, max_train=24, max_val=8)
    first = T.train("lstm", "synthetic", synth_dir, settings)
    T.save(first, "lstm", "synthetic", tmp_path / "a.pt", settings)
    no_steps = T.TrainSettings(epochs=1, batch_size=8, max_train=24, max_val=8, max_seconds=0.0)
    again = T.train("lstm", "synthetic", synth_dir, no_steps, init_from=tmp_path / "a.pt")
    moved = sum(float((a - b).abs().sum()) for a, b in zip(again.model.state_dict().values(),
                                                           first.model.state_dict().values()))
    fresh = T.train("lstm", "synthetic", synth_dir, T.TrainSettings(epochs=1, batch_size=8, max_train=24,
                                                                     max_val=8, max_seconds=0.0, seed=5))
    far = sum(float((a - b).abs().sum()) for a, b in zip(fresh.model.state_dict().values(),
                                                         first.model.state_dict().values()))
    assert moved < 0.1 * far  # one step away from the checkpoint, not from a fresh start
    with pytest.raises(T.BaselineWeightsError, match="cannot start"):
        T.train("lang-fcnet", "synthetic", synth_dir, settings, init_from=tmp_path / "a.pt")


class _Crash(RuntimeError):
    pass


def test_a_run_stopped_after_an_epoch_resumes_where_it_was(synth_dir, tmp_path):
    """The per-epoch checkpoint and resume state: a run killed during epoch 2 (here: its log line
    raises before epoch 2 is checkpointed) goes on from epoch 1 and ends exactly where an
    uninterrupted run ends: same losses, same weights."""
    two = T.TrainSettings(epochs=2, batch_size=8, max_train=24, max_val=8)
    whole = T.train("lstm", "synthetic", synth_dir, two)
    out = tmp_path / "run.pt"

    def crash_in_epoch_2(line: str) -> None:
        if "epoch 2.00" in line:
            raise _Crash(line)

    with pytest.raises(_Crash):
        T.train("lstm", "synthetic", synth_dir, two, log=crash_in_epoch_2, out=out)
    _, _, meta = T.load(out)  # the file left by the "crash": the best of epoch 1, loadable
    assert meta["epochs"] == 1.0 and len(meta["history"]) == 1
    lines = []
    resumed = T.train("lstm", "synthetic", synth_dir, two, log=lines.append, out=out, resume=True)
    assert "resumed" in lines[0] and len(lines) == 2 and "epoch 2.00" in lines[1]
    assert resumed.epochs == 2.0 and [h["epoch"] for h in resumed.history] == [1.0, 2.0]
    assert [h["loss"] for h in resumed.history] == [h["loss"] for h in whole.history]
    assert resumed.history[1]["loss"] < resumed.history[0]["loss"]
    for a, b in zip(resumed.model.state_dict().values(), whole.model.state_dict().values()):
        assert torch.equal(a, b)
    _, _, meta = T.load(out)
    assert meta["epochs"] == 2.0 and len(meta["history"]) == 2
    with pytest.raises(BadInput, match="already done"):
        T.train("lstm", "synthetic", synth_dir, two, out=out, resume=True)
    with pytest.raises(T.BaselineWeightsError, match="cannot resume 'lang-fcnet'"):
        T.train("lang-fcnet", "synthetic", synth_dir, two, out=out, resume=True)
    with pytest.raises(T.BaselineWeightsError, match="nothing to resume"):
        T.train("lstm", "synthetic", synth_dir, two, out=tmp_path / "none.pt", resume=True)
    T.resume_path(out).write_bytes(b"not a torch file")
    with pytest.raises(T.BaselineWeightsError, match="not a loadable resume state"):
        T.train("lstm", "synthetic", synth_dir, two, out=out, resume=True)


def test_cli_resume_adds_epochs(synth_dir, tmp_path):
    train_app = new_app("train")
    add_train(train_app)
    train_app.command("other")(lambda: None)
    runner = CliRunner()
    w = tmp_path / "lstm.pt"
    args = ["baseline", "lstm", "synthetic", "--data", str(synth_dir), "--out", str(w), "--max-train", "16"]
    res = runner.invoke(train_app, args + ["--epochs", "1"])
    assert res.exit_code == 0, res.output
    assert T.resume_path(w).is_file()
    res = runner.invoke(train_app, args + ["--epochs", "2", "--resume"])
    assert res.exit_code == 0, res.output
    assert "2.00 epochs" in res.stdout
    _, _, meta = T.load(w)
    assert [h["epoch"] for h in meta["history"]] == [1.0, 2.0]
    res = runner.invoke(train_app, args + ["--epochs", "3", "--resume", "--lr-schedule", "step"])
    assert res.exit_code == 2 and "use constant or cosine" in res.output


def test_cosine_schedule_runs_from_lr_to_its_floor():
    s = T.TrainSettings(epochs=10, lr=1e-3, lr_schedule="cosine", lr_floor=0.02)
    assert T.lr_at(s, 0.0) == pytest.approx(1e-3)
    assert T.lr_at(s, 5.0) == pytest.approx(0.51e-3)
    assert T.lr_at(s, 10.0) == pytest.approx(2e-5) == T.lr_at(s, 12.0)
    assert T.lr_at(T.TrainSettings(epochs=10), 7.5) == 1e-3
    budget = T.TrainSettings(epochs=100, lr=1e-3, lr_schedule="cosine", lr_floor=0.02, max_seconds=60.0)
    assert T.lr_at(budget, 1.0, 30.0) == pytest.approx(0.51e-3)  # the budget comes first: half of it is spent
    assert T.lr_at(budget, 50.0, 1.0) == pytest.approx(0.51e-3)  # the epochs come first


def test_a_lang_unet_checkpoint_keeps_its_own_config(synth_batch, tmp_path):
    """The network's config travels with the weights: a non-default Lang-UNet loads as it was
    trained, whatever cardbot's defaults are by then."""
    from cardbot.model.baselines.pipelined import LangUNetModel, lang_unet_config

    spec, data = synth_batch
    torch.manual_seed(0)
    small = LangUNetModel(spec, lang_unet_config(spec, channels=8, heads=4, gated_anchor=0)).eval()
    from cardbot.language import Vocabulary

    words = Vocabulary(tuple(["<pad>", "<unk>"] + [f"w{i}" for i in range(spec.vocab_size - 2)]))
    r = T.TrainResult(small, words, spec, 1.0, 1.0, {"n": 0, "start": {}, "end": None})
    T.save(r, "lang-unet", "synthetic", tmp_path / "small.pt", T.TrainSettings())
    model, _, meta = T.load(tmp_path / "small.pt")
    assert meta["net_config"]["channels"] == 8 and model.net.config.heads == 4
    assert T.evaluate(model, data) == T.evaluate(small, data)
    with pytest.raises(T.BaselineWeightsError, match="only for lang-unet"):
        T.build("lstm", spec, meta["net_config"])


def test_a_damaged_or_foreign_file_is_refused_with_what_to_do(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(T.BaselineWeightsError, match="not a loadable checkpoint .*retrain it"):
        T.load(bad)
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(T.BaselineWeightsError, match="not a cardbot baseline checkpoint"):
        T.load(tmp_path / "other.pt")
    with pytest.raises(T.BaselineWeightsError, match="not found; train one"):
        T.load(tmp_path / "missing.pt")


def test_synthetic_object_order_does_not_tell_the_answer(tmp_path):
    """The generator lists the answer first among its kind in about half of the scenes; the
    baselines read each scene shuffled, so the first object of the right kind is right only by
    chance (1/k for k objects of that kind), as the NoGround decoders and Lang-FCNet must find."""
    from cardbot.data.synthetic import read_synthetic

    write_dataset(tmp_path, 400, seed=3)
    records = read_synthetic(tmp_path / "train.jsonl")
    examples = load_split("synthetic", tmp_path, "train")
    first, chance = [], []
    for r, e in zip(records, examples):
        kind = next(o.kind for o in r.objects if tuple(o.position_board) == tuple(r.start_board))
        same = [o for o in e.objects if o.label == kind]
        if len(same) >= 2:
            first.append(tuple(same[0].position_board) == tuple(e.start_board))
            chance.append(1 / len(same))
    assert len(first) > 150
    assert abs(np.mean(first) - np.mean(chance)) < 0.08
    assert sorted(o.position_board for o in examples[0].objects) == sorted(o.position_board for o in records[0].objects)
