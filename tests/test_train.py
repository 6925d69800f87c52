"""Training: it learns, it resumes bit for bit, checkpoints describe themselves, DDP runs."""

import gzip
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from cardbot.data.blocks import load_blocks
from cardbot.model.checkpoint import load_model
from cardbot.training.augment import AugmentConfig, Augmenter
from cardbot.training.encode import encode
from cardbot.training.loop import TrainConfig, build_vocab, paths_for, train

REPO = Path(__file__).resolve().parent.parent
_DIRS = {"left of": (-1, 0), "right of": (1, 0), "above": (0, 1), "below": (0, -1)}


def _world(rng: random.Random, n_groups: int) -> dict:
    """20 blocks on distinct cells of the 1/6 lattice; each group moves one next to another."""
    cells = rng.sample([(i, j) for i in range(-4, 5) for j in range(-4, 5)], 20)
    state = [[i / 6 + rng.uniform(-0.03, 0.03), 0.1, j / 6 + rng.uniform(-0.03, 0.03)] for i, j in cells]
    states, notes = [state], []
    for _ in range(n_groups):
        mover, anchor = rng.sample(range(20), 2)
        word, (dx, dy) = rng.choice(list(_DIRS.items()))
        after = [list(b) for b in state]
        after[mover] = [state[anchor][0] + dx / 6, 0.1, state[anchor][2] + dy / 6]
        states.append(after)
        sentences = [f"move block {mover + 1} {word} block {anchor + 1}",
                     f"put the {mover + 1} block {word} the {anchor + 1}"]
        notes.append({"type": "A0", "start": 0, "finish": len(states) - 1, "notes": sentences, "users": []})
    return {"decoration": "digit", "side_length": 0.1524, "states": states, "notes": notes}


def make_files(tmp_path: Path, n_train: int = 6, n_dev: int = 2, seed: int = 0) -> tuple[Path, Path]:
    rng = random.Random(seed)
    paths = []
    for name, n in (("trainset.json.gz", n_train), ("devset.json.gz", n_dev)):
        with gzip.open(tmp_path / name, "wt") as f:
            for _ in range(n):
                f.write(json.dumps(_world(rng, 10)) + "\n")
        paths.append(tmp_path / name)
    return paths[0], paths[1]


def tiny_config(**kw) -> TrainConfig:
    base = dict(epochs=3, batch_size=16, lr=3e-3, ce_weight=1.0, seed=1, threads=1,
                model=dict(channels=8, embed_dim=16, lstm_hidden=16))
    return TrainConfig(**{**base, **kw})


@pytest.mark.slow
def test_short_run_learns(tmp_path):
    train_file, dev_file = make_files(tmp_path, n_train=10)
    tr, dev = load_blocks(train_file), load_blocks(dev_file)
    r = train(tr, dev, tmp_path / "m.pt", tiny_config(epochs=12, lr=1e-2, warmup_epochs=0.0), progress=False)
    losses = [h["loss"] for h in r["history"]]
    assert losses[-1] < 0.6 * losses[0]
    best = max(h["dev"]["start"]["ta"] for h in r["history"])
    assert best > 0.3  # chance is ~1/20 blocks; the start block is named in every sentence


def test_checkpoint_describes_itself_and_resume_is_exact(tmp_path):
    train_file, dev_file = make_files(tmp_path, n_train=3, n_dev=1)
    tr, dev = load_blocks(train_file), load_blocks(dev_file)
    straight = tmp_path / "a" / "m.pt"
    train(tr, dev, straight, tiny_config(epochs=2), data_meta={"train_sha256": "x"}, progress=False)
    split = tmp_path / "b" / "m.pt"
    train(tr, dev, split, tiny_config(epochs=1), progress=False)
    r = train(tr, dev, split, tiny_config(epochs=2), resume=True, progress=False)
    assert [h["epoch"] for h in r["history"]] == [1, 2]
    a = torch.load(paths_for(straight)[1], weights_only=True)
    b = torch.load(paths_for(split)[1], weights_only=True)
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    loaded = load_model(straight)
    for key in ("model_config", "grid", "frame", "data", "dev_metrics", "git_commit", "train_config"):
        assert key in loaded.meta, key
    assert loaded.meta["data"]["train_sha256"] == "x" and loaded.meta["data"]["n_train"] == len(tr)


def test_renumbering_keeps_the_labels_true(tmp_path):
    """After renumbering, the token after 'move block' still names the block at the start label."""
    train_file, _ = make_files(tmp_path, n_train=2)
    ex = load_blocks(train_file)
    vocab = build_vocab(ex, 20)
    data, _ = encode(ex, vocab, 20)
    aug = Augmenter(vocab, 20, AugmentConfig(renumber=True, mirror_x=True, mirror_y=True, translate=True))
    out = aug(data, torch.Generator().manual_seed(3))
    assert out.scene.positions.abs().max() <= 1.0 + 1e-6 and out.end.abs().max() <= 1.0 + 1e-6
    shift = out.start - data.start  # mirrored or shifted: never the identity for every example
    assert (shift.abs().sum(1) > 1e-6).float().mean() > 0.5
    changed = 0
    for i in range(len(data)):
        words = [vocab.words[t] for t in out.tokens[i] if t != 0]
        if words[0] != "move":
            continue
        mover = int(words[2])
        k = int(out.scene.identities[i, :, mover - 1].argmax())  # the object now carrying that number
        assert torch.allclose(out.scene.positions[i, k], out.start[i])
        anchor = int(words[-1])
        a = int(out.scene.identities[i, :, anchor - 1].argmax())
        step = (out.end[i] - out.scene.positions[i, a]) * 6
        direction = " ".join(words[3:-2])
        expected = {"left of": (-1, 0), "right of": (1, 0), "above": (0, 1), "below": (0, -1)}[direction]
        assert torch.allclose(step, torch.tensor(expected, dtype=torch.float32), atol=0.2)
        changed += int(mover != int(vocab.words[data.tokens[i, 2]]))
    assert changed > 0


def test_translation_moves_by_whole_pitches_and_spares_absolute_sentences(tmp_path):
    train_file, _ = make_files(tmp_path, n_train=2)
    ex = load_blocks(train_file)
    vocab = build_vocab(ex + [ex[0].__class__("the edge of the board", ex[0].objects, (0, 0), (0, 0))], 20)
    data, _ = encode(ex, vocab, 20)
    aug = Augmenter(vocab, 20, AugmentConfig(renumber=False, mirror_x=False, mirror_y=False, translate=True))
    out = aug(data, torch.Generator().manual_seed(0))
    shift = out.scene.positions - data.scene.positions  # (N, 20, 2): one shift per scene
    assert torch.allclose(shift, shift[:, :1].expand_as(shift), atol=1e-6)
    assert torch.allclose(out.start - data.start, shift[:, 0], atol=1e-6)
    assert torch.allclose(out.end - data.end, shift[:, 0], atol=1e-6)
    steps = shift[:, 0] * 6
    assert torch.allclose(steps, steps.round(), atol=1e-4) and steps.abs().sum() > 0
    edge, _ = encode([ex[0].__class__("move block 2 to the edge of the board", ex[0].objects,
                                      ex[0].start_board, ex[0].end_board)], vocab, 20)
    out = aug(edge, torch.Generator().manual_seed(0))
    assert torch.equal(out.scene.positions, edge.scene.positions)


@pytest.mark.slow
def test_torchrun_ddp_two_cpu_processes(tmp_path):
    train_file, _ = make_files(tmp_path, n_train=2, n_dev=1)
    script = tmp_path / "run.py"
    script.write_text(
        "import typer\nfrom cardbot.cli import train_cmd\napp = typer.Typer()\n"
        "app.command('noop')(lambda: None)\ntrain_cmd.register(app)\napp()\n")
    out = tmp_path / "ddp.pt"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script),
           "train", "blocks", "--data", str(tmp_path), "--epochs", "2", "--out", str(out),
           "--set", "batch_size=8", "--set", "model.channels=8", "--set", "model.embed_dim=8",
           "--set", "model.lstm_hidden=8"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=170, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    ckpt = torch.load(paths_for(out)[1], weights_only=True)
    assert ckpt["world_size"] == 2 and ckpt["epoch"] == 2
    assert len(ckpt["data"]["train_sha256"]) == 64


def test_selection_only_examples_mask_the_end_loss():
    """An example without an end (a card to pick, nowhere to put it) adds no end loss, and scenes
    of different sizes batch together."""
    from cardbot.data import Example
    from cardbot.model.grid import SceneObject, rasterise
    from cardbot.model.lang_unet import LangUNet, LangUNetConfig
    from cardbot.training.loop import loss_fn

    objs = [SceneObject((0.1 * k - 0.5, 0.2), tuple(float(k == j) for j in range(4)), 0.1) for k in range(3)]
    pick = Example("pick block 2", tuple(objs), (-0.4, 0.2), None)
    move = Example("move block 1 left", tuple(objs[:2]), (-0.5, 0.2), (-0.6667, 0.2))
    vocab = build_vocab([pick, move], 4)
    data, _ = encode([pick, move], vocab, 4)
    assert data.has_end.tolist() == [False, True] and data.scene.mask.sum(1).tolist() == [3, 2]
    model = LangUNet(LangUNetConfig(vocab_size=len(vocab), n_identities=4, channels=8, embed_dim=8,
                                    lstm_hidden=8)).train()
    out = model(data.tokens, data.token_mask, *rasterise(model.config.grid(), data.scene))
    full = loss_fn(out, data, model, ce_weight=0.0)
    start_only = (out.start - data.start).abs().sum(1).sum() / 2
    end_move = (out.end[1] - data.end[1]).abs().sum() / 2
    assert torch.allclose(full, start_only + end_move)


_TRANSPOSED = {"left of": (-1, 0), "right of": (1, 0), "above": (0, 1), "below": (0, -1),
               "bottom of": (0, -1), "top of": (0, 1), "right": (1, 0), "left": (-1, 0)}


def test_transposition_keeps_the_labels_true(tmp_path):
    """x <-> y with the direction words mapped, on top of renumbering and both mirrors: the words
    after the transformation still say where the end lies relative to the anchor."""
    train_file, _ = make_files(tmp_path, n_train=3)
    ex = load_blocks(train_file)
    extra = ex[0].__class__("top bottom directly", ex[0].objects, (0, 0), (0, 0))  # the mapped words exist
    vocab = build_vocab(ex + [extra], 20)
    data, _ = encode(ex, vocab, 20)
    aug = Augmenter(vocab, 20, AugmentConfig(renumber=True, mirror_x=True, mirror_y=True, translate=False,
                                             transpose=True))
    out = aug(data, torch.Generator().manual_seed(5))
    seen = set()
    for i in range(len(data)):
        words = [vocab.words[t] for t in out.tokens[i] if t != 0]
        if words[0] != "move":
            continue
        k = int(out.scene.identities[i, :, int(words[2]) - 1].argmax())
        assert torch.allclose(out.scene.positions[i, k], out.start[i])
        a = int(out.scene.identities[i, :, int(words[-1]) - 1].argmax())
        step = (out.end[i] - out.scene.positions[i, a]) * 6
        direction = " ".join(words[3:-2])
        assert torch.allclose(step, torch.tensor(_TRANSPOSED[direction], dtype=torch.float32), atol=0.2), direction
        seen.add(direction)
    assert {"bottom of", "top of", "left", "right"} & seen  # some sentences were transposed
    moved = (out.start - data.start).abs().sum(1) > 1e-6
    assert moved.float().mean() > 0.5


def test_transposed_words_particles_and_blocked_sentences(tmp_path):
    train_file, _ = make_files(tmp_path, n_train=1)
    ex = load_blocks(train_file)
    texts = ["pick it up and place it right above block 3 in the northwest corner",
             "move block 2 up one row and to the highest spot"]
    vocab = build_vocab([ex[0].__class__(t, ex[0].objects, (0, 0), (0, 0)) for t in texts + ["top column directly southeast"]], 20)
    aug = Augmenter(vocab, 20, AugmentConfig(transpose=True))
    data, _ = encode([ex[0].__class__(t, ex[0].objects, (0, 0), (0, 0)) for t in texts], vocab, 20)
    words = [vocab.words[t] for t in aug.transposed_tokens(data.tokens)[0] if t != 0]
    assert " ".join(words) == "pick it up and place it directly right block 3 in the southeast corner"
    assert bool(aug.no_transpose[data.tokens[1]].any())  # "highest" has no transposed word: left as it is
    plain = Augmenter(vocab, 20, AugmentConfig(renumber=False, mirror_x=False, mirror_y=False, translate=False,
                                                transpose=True))
    for seed in range(8):
        out = plain(data, torch.Generator().manual_seed(seed))
        assert torch.equal(out.tokens[1], data.tokens[1]) and torch.equal(out.scene.positions[1], data.scene.positions[1])


def test_weight_average_is_saved_and_resumes_exactly(tmp_path):
    from cardbot.model.lang_unet import LangUNet, LangUNetConfig
    from cardbot.training.loop import WeightAverage

    m = LangUNet(LangUNetConfig(vocab_size=30, channels=8, embed_dim=16, lstm_hidden=16))
    avg = WeightAverage(m, 0.5)
    p0 = [p.detach().clone() for p in m.parameters()]
    with torch.no_grad():
        for p in m.parameters():
            p.add_(1.0)
    avg.update(m)  # step 1: decay min(0.5, 2/11) = 2/11
    for a, p in zip(avg.model.parameters(), p0):
        assert torch.allclose(a, p * (2 / 11) + (p + 1.0) * (9 / 11), atol=1e-6)
    with pytest.raises(Exception, match="ema_decay"):
        WeightAverage(m, 1.5)

    train_file, dev_file = make_files(tmp_path, n_train=3, n_dev=1)
    tr, dev = load_blocks(train_file), load_blocks(dev_file)
    cfg = dict(ema_decay=0.9, end_smoothing=0.1, augment=AugmentConfig(transpose=True))
    straight = tmp_path / "a" / "m.pt"
    r = train(tr, dev, straight, tiny_config(epochs=2, **cfg), progress=False)
    assert "raw_dev" in r["history"][-1] and r["history"][-1]["dev"] != r["history"][-1]["raw_dev"]
    last = torch.load(paths_for(straight)[1], weights_only=True)
    split = tmp_path / "b" / "m.pt"
    train(tr, dev, split, tiny_config(epochs=1, **cfg), progress=False)
    best1, last1 = torch.load(split, weights_only=True), torch.load(paths_for(split)[1], weights_only=True)
    assert best1["epoch"] == 1  # the first epoch always improves: the saved model is the average
    assert any(not torch.equal(v, last1["state_dict"][k]) for k, v in best1["state_dict"].items())
    for k, v in best1["state_dict"].items():
        assert torch.equal(v, last1["ema"]["state_dict"][k]), k
    train(tr, dev, split, tiny_config(epochs=2, **cfg), resume=True, progress=False)
    b = torch.load(paths_for(split)[1], weights_only=True)
    for k in last["ema"]["state_dict"]:
        assert torch.equal(last["ema"]["state_dict"][k], b["ema"]["state_dict"][k]), k


def test_distill_loss_is_the_kl_of_the_heat_maps():
    from cardbot.training.loop import distill_loss

    a = torch.randn(3, 2, 4, 4)
    has_end = torch.tensor([True, True, False])
    assert distill_loss(a, a, has_end).item() == pytest.approx(0.0, abs=1e-6)
    # log-probabilities (an ensemble's maps) are the same teacher as the raw logits
    assert distill_loss(a, torch.log_softmax(a.flatten(2), -1).view_as(a), has_end).item() == pytest.approx(0.0, abs=1e-6)
    b = a.clone()
    b[2, 1] += torch.randn(4, 4)  # an end map where there is no end: not counted
    assert distill_loss(b, a, has_end).item() == pytest.approx(0.0, abs=1e-6)
    b[0, 1] += torch.randn(4, 4)
    assert distill_loss(b, a, has_end).item() > 0.01
    assert distill_loss(b, a, has_end, rows=torch.tensor([False, True, True])).item() == pytest.approx(0.0, abs=1e-6)


def test_a_blocks_teacher_reads_a_card_runs_words_and_number_channels(tmp_path):
    from cardbot.errors import ConfigError
    from cardbot.language import Vocabulary
    from cardbot.model.checkpoint import make_checkpoint, save_checkpoint
    from cardbot.model.lang_unet import LangUNet, LangUNetConfig
    from cardbot.training.loop import Teacher, load_teacher

    teacher_words = ("<pad>", "<unk>", "move", "block", "left", "of", "3", "7")
    model = LangUNet(LangUNetConfig(vocab_size=len(teacher_words), n_identities=20))
    path = tmp_path / "t.pt"
    save_checkpoint(make_checkpoint(model, Vocabulary(teacher_words)), path)
    card_words = Vocabulary(("<pad>", "<unk>", "card", "7", "move", "hearts", "left", "of", "3"))
    t = load_teacher(path, card_words, torch.device("cpu"), LangUNetConfig(vocab_size=9, n_identities=26))
    assert isinstance(t, Teacher) and t.n_identities == 20
    assert [teacher_words[i] for i in t.token_map.tolist()] == ["<pad>", "<unk>", "block", "7", "move", "<unk>",
                                                                 "left", "of", "3"]
    tokens, mask = torch.tensor([[4, 2, 3, 5, 6, 7, 2, 8]]), torch.ones(1, 8, dtype=torch.bool)
    x, s, f = torch.rand(1, 26, 13, 13), torch.rand(1, 1, 13, 13), torch.rand(1, 2, 13, 13)
    with torch.no_grad():  # "move card 7 hearts left of card 3" read as "move block 7 <unk> left of block 3"
        want = model.eval()(torch.tensor([[2, 3, 7, 1, 4, 5, 3, 6]]), mask, x[:, :20], s, f).logits
        torch.testing.assert_close(t(tokens, mask, x, s, f).logits, want)
    with pytest.raises(ConfigError, match="identity channels"):
        load_teacher(path, card_words, torch.device("cpu"), LangUNetConfig(vocab_size=9, n_identities=13))


@pytest.mark.slow
def test_distillation_pulls_the_model_towards_its_teacher(tmp_path):
    from cardbot.errors import ConfigError
    from cardbot.model.grid import rasterise
    from cardbot.training.loop import distill_loss

    train_file, dev_file = make_files(tmp_path, n_train=6, n_dev=2)
    tr, dev = load_blocks(train_file), load_blocks(dev_file)
    teacher_path = tmp_path / "teacher" / "m.pt"
    train(tr, dev, teacher_path, tiny_config(epochs=6, lr=1e-2, warmup_epochs=0.0, seed=3), progress=False)
    runs = {}
    for name, kw in (("plain", {}), ("distilled", dict(distill_from=str(teacher_path), distill_weight=5.0))):
        train(tr, dev, tmp_path / name / "m.pt", tiny_config(epochs=4, lr=1e-2, warmup_epochs=0.0, **kw), progress=False)
        runs[name] = load_model(paths_for(tmp_path / name / "m.pt")[0])
    teacher = load_model(teacher_path)
    data, _ = encode(dev, teacher.vocab, teacher.model.config.n_identities)
    x, s, f = rasterise(teacher.model.config.grid(), data.scene)
    with torch.no_grad():
        want = teacher.model(data.tokens, data.token_mask, x, s, f).logits
        kl = {k: distill_loss(r.model(data.tokens, data.token_mask, x, s, f).logits, want, data.has_end).item()
              for k, r in runs.items()}
    assert kl["distilled"] < 0.8 * kl["plain"], kl

    coarse = tiny_config(epochs=1, distill_from=str(teacher_path), distill_weight=1.0,
                         model={**tiny_config().model, "grid_width": 11, "grid_height": 11})
    with pytest.raises(ConfigError, match="grid differs"):
        train(tr, dev, tmp_path / "bad" / "m.pt", coarse, progress=False)


def test_the_teacher_runs_only_on_the_rows_it_reads():
    from cardbot.model.lang_unet import LangUNet, LangUNetConfig
    from cardbot.training.loop import _teacher_logits

    torch.manual_seed(0)
    teacher = LangUNet(LangUNetConfig(vocab_size=10, channels=8, embed_dim=16, lstm_hidden=16)).eval()
    b = 4
    inputs = (torch.randint(1, 10, (b, 6)), torch.ones(b, 6, dtype=torch.bool), torch.rand(b, 20, 13, 13),
              torch.rand(b, 1, 13, 13), torch.rand(b, 2, 13, 13))
    like = torch.randn(b, 2, 13, 13)
    with torch.no_grad():
        full = teacher(*inputs).logits
        rows = torch.tensor([True, False, True, False])
        got = _teacher_logits(teacher, inputs, rows, like)
        torch.testing.assert_close(got[rows], full[rows], atol=1e-5, rtol=1e-5)
        assert not got[~rows].any()
        assert not _teacher_logits(teacher, inputs, torch.zeros(b, dtype=torch.bool), like).any()
        torch.testing.assert_close(_teacher_logits(teacher, inputs, None, like), full)
