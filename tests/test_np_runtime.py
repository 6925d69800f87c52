"""Inference without torch: the checkpoint reader and the numpy networks match torch exactly enough."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from cardbot import torchfile
from cardbot.model.checkpoint import WeightsError, load_model, make_checkpoint, save_checkpoint
from cardbot.model.grid import SceneObject, rasterise, rasterise_np, scene_tensors
from cardbot.model.lang_unet import LangUNet, LangUNetConfig
from cardbot.model.runtime import NumpyModel, load_inference, predict
from cardbot.paths import weights_dir

ROOT = Path(__file__).resolve().parent.parent
BLOCKS_W = weights_dir() / "blocks-lang-unet.pt"
IDENT_W = weights_dir() / "card-identifier.pt"


def _same(a, b) -> None:
    if isinstance(a, torch.Tensor):
        np.testing.assert_array_equal(a.numpy(), b)
    elif isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    else:
        assert a == b


@pytest.mark.parametrize("path", [BLOCKS_W, IDENT_W], ids=lambda p: p.name)
def test_torchfile_reads_what_torch_reads(path):
    _same(torch.load(path, map_location="cpu", weights_only=True), torchfile.load(path))


def test_torchfile_refuses_anything_but_plain_data(tmp_path):
    torch.save({"x": {1, 2}}, tmp_path / "set.pt")  # a set pickles as a class reference
    with pytest.raises(torchfile.TorchFileError, match="set, which is not plain data"):
        torchfile.load(tmp_path / "set.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a zip")
    with pytest.raises(torchfile.TorchFileError):
        torchfile.load(tmp_path / "junk.pt")


def _scene(rng, n=12, n_ids=20):
    return [SceneObject(tuple(rng.uniform(-0.9, 0.9, 2)), tuple(np.eye(n_ids)[k % n_ids]), 0.15) for k in range(n)]


def test_rasterise_np_matches_rasterise():
    rng = np.random.default_rng(3)
    grid = LangUNetConfig().grid()
    for n in (1, 5, 30):  # 30 objects: shared cells and points clamped at the grid's edge
        objs = [SceneObject(tuple(rng.uniform(-1.3, 1.3, 2)), tuple(rng.random(20)), 0.15) for _ in range(n)]
        x, s, f = rasterise(grid, scene_tensors([objs], 20))
        a, b, c = rasterise_np(grid, objs, 20)
        np.testing.assert_allclose(x[0].numpy(), a, atol=1e-6)
        np.testing.assert_allclose(s[0].numpy(), b, atol=1e-6)
        np.testing.assert_allclose(f[0].numpy(), c, atol=1e-6)


def _compare(loaded_torch, loaded_np, texts, scenes) -> None:
    for text, objs in zip(texts, scenes):
        from cardbot.model.predict import predict as predict_torch

        t = predict_torch(loaded_torch, text, objs)
        n = predict(loaded_np, text, objs)
        np.testing.assert_allclose(t.heat_start, n.heat_start, atol=2e-5)
        np.testing.assert_allclose(t.heat_end, n.heat_end, atol=2e-5)
        np.testing.assert_allclose(t.attention, n.attention, atol=2e-5)
        np.testing.assert_allclose(t.start_board, n.start_board, atol=1e-4)
        np.testing.assert_allclose(t.end_board, n.end_board, atol=1e-4)


def test_numpy_lang_unet_matches_the_shipped_weights():
    from cardbot.data.blocks import default_blocks_dir, load_blocks, split_path

    loaded_np = load_inference(BLOCKS_W)
    assert isinstance(loaded_np.model, NumpyModel)
    dev = load_blocks(split_path(default_blocks_dir(), "dev"))[:40]
    _compare(load_model(BLOCKS_W), loaded_np, [e.instruction for e in dev], [e.objects for e in dev])


@pytest.mark.parametrize("flags", [
    dict(decode="softargmax", refine="learned", relation_source="lstm"),
    dict(offset_channels=False, gated_anchor=0, full_res_head=False, refine="none", heads=4),
    dict(end_offset=True, depth=3, channels=16, attn_kernel=5),
    dict(second_anchor=True, heads=7),
    dict(second_anchor=True, heads=5, gated_anchor=0, relation_source="lstm"),
    dict(tta_mirror=True, end_offset=True, start_relation=True),
    dict(anchor_lines=True, second_anchor=True, heads=7),
    dict(anchor_lines=True, tta_mirror=True),
    dict(relation_window=3, second_anchor=True, heads=7),
    dict(relation_window=5, start_relation=True),
], ids=["softargmax-learned-lstm", "paper-like", "end-offset-depth3", "second-anchor", "second-anchor-ungated",
        "tta-mirror", "anchor-lines-second", "anchor-lines-mirror",
        "relation-window-second", "relation-window-start-relation"])
def test_numpy_lang_unet_matches_every_config_flag(tmp_path, flags):
    from cardbot.language import Vocabulary

    torch.manual_seed(0)
    words = ("<pad>", "<unk>", "move", "block", "left", "of", "the", "to") + tuple(str(k) for k in range(1, 21))
    config = LangUNetConfig(vocab_size=len(words), **flags)
    model = LangUNet(config).eval()
    with torch.no_grad():  # larger weights than the initialisation, so every path matters
        for p in model.parameters():
            p.mul_(3.0)
    path = tmp_path / "m.pt"
    save_checkpoint(make_checkpoint(model, Vocabulary(words)), path)
    rng = np.random.default_rng(1)
    texts = ["move block 3 to the left of block 7", "move the 12", "left of 5 move block 20 to 9"]
    _compare(load_model(path), load_inference(path), texts, [_scene(rng) for _ in texts])


def test_numpy_ensemble_matches_torch(tmp_path):
    """An ensemble of two (the torch side runs them as one grouped pass, model/stacked.py; numpy one by one)."""
    from cardbot.language import Vocabulary
    from cardbot.model.checkpoint import ensemble_checkpoint

    words = ("<pad>", "<unk>", "move", "block", "left", "of", "the", "to") + tuple(str(k) for k in range(1, 21))
    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        model = LangUNet(LangUNetConfig(vocab_size=len(words), second_anchor=True, heads=7, anchor_lines=True)).eval()
        with torch.no_grad():
            for p in model.parameters():
                p.mul_(3.0)
        paths.append(tmp_path / f"m{seed}.pt")
        save_checkpoint(make_checkpoint(model, Vocabulary(words)), paths[-1])
    path = tmp_path / "ens.pt"
    save_checkpoint(ensemble_checkpoint(paths), path)
    with pytest.raises(WeightsError, match="already an ensemble"):
        ensemble_checkpoint([path, paths[0]])
    rng = np.random.default_rng(2)
    texts = ["move block 3 to the left of block 7", "move the 12", "left of 5 move block 20 to 9"]
    _compare(load_model(path), load_inference(path), texts, [_scene(rng) for _ in texts])


def test_load_inference_errors(tmp_path):
    with pytest.raises(WeightsError, match="not found"):
        load_inference(tmp_path / "none.pt")
    (tmp_path / "bad.pt").write_bytes(b"PK\x03\x04 damaged")
    with pytest.raises(WeightsError, match="not a loadable weights file"):
        load_inference(tmp_path / "bad.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(WeightsError, match="not a cardbot Lang-UNet checkpoint"):
        load_inference(tmp_path / "other.pt")


def test_numpy_identifier_matches_torch():
    from cardbot.sim.tabletop import default_camera, random_scene, render
    from cardbot.vision.identify import Identifier
    from cardbot.vision.np_index_net import NpIndexNet

    ident = Identifier(IDENT_W)
    npn = NpIndexNet(torchfile.load(IDENT_W))
    img = render(random_scene(5, layout="scatter"), default_camera(), 0).image_bgr
    rng = np.random.default_rng(0)
    crops = np.stack([img[v:v + 56, u:u + 28] for u, v in rng.integers(0, 600, (24, 2))])  # (24, 56, 28, 3)
    for a, b in zip(ident.probabilities(crops), npn.probabilities(crops)):
        np.testing.assert_allclose(a, b, atol=1e-5)


def test_say_runs_without_importing_torch(tmp_path):
    """The point of it all: a `say` on the virtual tabletop never loads torch."""
    code = ("import sys\n"
            "from cardbot.assistant import Assistant, AssistantConfig\n"
            "with Assistant(AssistantConfig(camera='sim:8')) as bot:\n"
            "    r = bot.say('move the 5 a little to the right')\n"
            "print('torch' in sys.modules, len(r.detections))\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                       env={"CARDBOT_HOME": str(tmp_path), "PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0, p.stderr[-1500:]
    loaded, n = p.stdout.split()
    assert loaded == "False" and int(n) > 0
