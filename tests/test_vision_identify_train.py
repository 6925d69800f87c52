"""Identifier training: the hard spade/club crops, the suit-weighted loss and kept checkpoints."""

import numpy as np
import pytest
from typer.testing import CliRunner

from cardbot.cards import SUITS
from cardbot.cli.common import new_app
from cardbot.vision.identify import Identifier
from cardbot.vision.train_identifier import NONE, FaceBank, TrainConfig, make_batch, make_crop, train


@pytest.fixture(scope="module")
def bank():
    return FaceBank(n_styles=1, seed=3, synthetic_per_card=1)


def test_hard_crops_are_black_indices(bank):
    rng = np.random.default_rng(0)
    black = {SUITS.index("s"), SUITS.index("c")}
    for _ in range(40):
        crop, ri, si = make_crop(bank, rng, hard=True)
        assert crop.shape == (56, 28, 3) and crop.dtype == np.uint8
        assert ri != NONE and si in black  # a hard crop always shows a spade or club index


def test_hard_fraction_mixes_and_zero_keeps_the_old_stream(bank):
    _, _, suits = make_batch(bank, np.random.default_rng(1), 200, hard_fraction=1.0)
    assert set(suits.tolist()) <= {SUITS.index("s"), SUITS.index("c")}
    _, _, suits = make_batch(bank, np.random.default_rng(1), 200, hard_fraction=0.0)
    assert {SUITS.index("d"), SUITS.index("h")} & set(suits.tolist())  # red suits and "none" too
    # no hard crops asked for: the crops are exactly those of the plain generator (older stages repeat)
    a = make_batch(bank, np.random.default_rng(2), 20)
    rng = np.random.default_rng(2)
    b = [make_crop(bank, rng) for _ in range(20)]
    np.testing.assert_array_equal(a[0], np.stack([c for c, _, _ in b]))


def test_fine_tune_with_hard_examples_keeps_checkpoints(tmp_path):
    base = tmp_path / "base.pt"
    train(base, TrainConfig(steps=2, pool=256, n_styles=1, synthetic_per_card=1, val_samples=64), log=lambda s: None)
    out = tmp_path / "tuned.pt"
    metrics = train(out, TrainConfig(steps=2, pool=256, n_styles=1, synthetic_per_card=1, val_samples=64,
                                     init=str(base), hard_fraction=0.5, suit_weight=2.0, keep_checkpoints=True),
                    log=lambda s: None)
    assert 0.0 <= metrics["hard_card_acc"] <= 1.0
    assert (tmp_path / "tuned.step2.pt").is_file()
    ident = Identifier(out)
    assert ident.meta["train_config"]["hard_fraction"] == 0.5 and ident.meta["train_config"]["suit_weight"] == 2.0


def test_cli_rejects_bad_hard_share(tmp_path):
    from cardbot.cli.train_identifier_cmd import add_to

    app = new_app("train")

    @app.callback()
    def _group() -> None:
        pass

    add_to(app)
    res = CliRunner().invoke(app, ["identifier", "--out", str(tmp_path / "w.pt"), "--hard", "1.5"])
    assert res.exit_code == 2 and "--hard must be between 0 and 1" in res.output


def test_freeze_bn_keeps_running_statistics(tmp_path):
    import torch

    base = tmp_path / "base.pt"
    train(base, TrainConfig(steps=2, pool=256, n_styles=1, synthetic_per_card=0, val_samples=64), log=lambda s: None)
    frozen, free = tmp_path / "frozen.pt", tmp_path / "free.pt"
    for out, freeze in ((frozen, True), (free, False)):
        train(out, TrainConfig(steps=2, pool=256, n_styles=1, synthetic_per_card=0, val_samples=64, init=str(base),
                               hard_fraction=0.5, freeze_bn=freeze), log=lambda s: None)
    sd = {p: torch.load(p, weights_only=True)["state_dict"] for p in (base, frozen, free)}
    stats = [k for k in sd[base] if k.endswith("running_mean") or k.endswith("running_var")]
    assert stats
    for k in stats:
        torch.testing.assert_close(sd[frozen][k], sd[base][k], rtol=0, atol=0)
    assert any(not torch.equal(sd[free][k], sd[base][k]) for k in stats)  # without the freeze they move
    assert any(not torch.equal(sd[frozen][k], sd[base][k]) for k in sd[base] if k.endswith("weight"))


def test_max_blur_widens_the_blur_and_the_default_keeps_the_old_stream(bank):
    def sharpness(crops):  # mean absolute grey step between neighbouring pixels
        g = crops.astype(np.float32).mean(-1)
        return float(np.abs(np.diff(g, axis=2)).mean())

    old = make_batch(bank, np.random.default_rng(4), 60)
    same = make_batch(bank, np.random.default_rng(4), 60, max_blur_px=1.0)
    np.testing.assert_array_equal(old[0], same[0])  # earlier stages repeat exactly
    blurred = make_batch(bank, np.random.default_rng(4), 60, max_blur_px=3.0)
    np.testing.assert_array_equal(old[1], blurred[1])  # the same cards, only blurrier
    assert sharpness(blurred[0]) < 0.85 * sharpness(old[0])
