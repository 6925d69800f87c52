"""The start relation (LangUNetConfig.start_relation): layout features, numpy == torch, the flag
off changes nothing, a zero-initialised warm start predicts as before, and a short run learns
"nearest" / "Nth in the row" / "just above" starts far better than the heat map alone."""

import hashlib

import numpy as np
import pytest
import torch

from cardbot.data import Example
from cardbot.model.card_identity import card_vector
from cardbot.model.config import LangUNetConfig
from cardbot.model.grid import SceneObject, rasterise, rasterise_np, scene_tensors
from cardbot.model.lang_unet import LangUNet
from cardbot.model.np_lang_unet import NpLangUNet
from cardbot.model.np_start_relation import layout_features as np_layout_features
from cardbot.model.start_relation import N_FEATURES, N_RELATIVE, StartRelation, feature_names, layout_features
from cardbot.paths import weights_dir

P = 1.0 / 6.0
WATCHDOG_S = 600  # the two short training runs: about 80 s on two idle cores, several minutes on shared ones
TINY = dict(channels=8, embed_dim=16, lstm_hidden=16, n_identities=26, end_offset=True)
NAMES = feature_names()


def _col(name: str) -> int:
    """Index of a relative feature (they come first)."""
    return NAMES.index(name)


def _lcol(name: str) -> int:
    """Index of a layout feature in the layout block."""
    return NAMES.index(name) - N_RELATIVE


def _ints(t: torch.Tensor) -> list[int]:
    return [int(v) for v in t]


def _count(layout: torch.Tensor, side: str) -> list[int]:
    """Per card, how many cards lie on that side of it in its row or column (from the one-hot)."""
    first = _lcol(f"{side}_count_0")
    return _ints(layout[0, :, first:first + 5].argmax(-1))


def test_layout_features_count_rows_and_find_neighbours():
    # top row: three cards one and two pitches apart; bottom row (two pitches lower): two cards,
    # the first under the top row's first card
    pos = torch.tensor([[[-0.5, 0.5], [-0.5 + P, 0.51], [-0.5 + 3 * P, 0.5], [-0.5, 0.5 - 2 * P], [0.2, 0.5 - 2 * P + 0.02]]])
    rel, lay = layout_features(pos, torch.ones(1, 5, dtype=torch.bool), P)
    assert rel.shape == (1, 5, 5, N_FEATURES - lay.shape[-1]) and lay.shape[-1] + rel.shape[-1] == len(NAMES)
    assert _count(lay, "left") == [0, 1, 2, 0, 1] and _count(lay, "right") == [2, 1, 0, 1, 0]
    assert _count(lay, "above") == [0, 0, 0, 1, 0] and _count(lay, "below") == [1, 0, 0, 0, 0]
    assert _ints(lay[0, :, _lcol("top_row")]) == [1, 1, 1, 0, 0] and _ints(lay[0, :, _lcol("bottom_row")]) == [0, 0, 0, 1, 1]
    assert _ints(lay[0, :, _lcol("nearest_top_left")]) == [1, 0, 0, 0, 0]
    # rel[j, k]: candidate j seen from reference k
    nearest = rel[0, :, :, _col("nearest_to_ref")]
    assert _ints(nearest.argmax(0)) == [1, 0, 1, 0, 2]  # the nearest card to each reference, never itself
    assert float(nearest.sum()) == 5 and float(torch.diagonal(nearest).sum()) == 0
    assert torch.equal(rel[0, :, :, _col("is_ref")], torch.eye(5))
    assert float(rel[0, 1, 0, _col("ref_dx+1.0")]) == 1 and float(rel[0, 1, 0, _col("ref_dy+0.0")]) == 1
    assert float(rel[0, 3, 0, _col("ref_dy-2.0")]) == 1 and float(rel[0, 3, 0, _col("ref_same_column")]) == 1
    assert float(rel[0, 4, 0, _col("ref_dx-3.0"):_col("ref_dx-3.0") + 13].sum()) == 0  # 4.2 pitches right: no bin
    assert float(rel[0, 4, 0, _col("ref_distance")]) == pytest.approx(float(np.hypot(4.2, 1.88)) / 6, abs=1e-4)
    # the numpy twin computes the same features
    nrel, nlay = np_layout_features(pos[0].numpy(), P)
    np.testing.assert_allclose(nrel, rel[0].numpy(), atol=1e-6)
    np.testing.assert_allclose(nlay, lay[0].numpy(), atol=1e-6)


def test_padding_cards_get_no_weight_and_no_score():
    torch.manual_seed(0)
    head = StartRelation(feat_channels=3, lstm_features=8, embed_dim=4, n_identities=26, cell=P)
    with torch.no_grad():
        head.weigh.weight.normal_()
    grid = LangUNetConfig().grid()
    scenes = [[SceneObject((0.2, 0.1), card_vector("7h"), 0.15)],
              [SceneObject((x, 0.3), card_vector(c), 0.15) for x, c in ((-0.5, "2c"), (0.0, "Kd"), (0.4, "9s"))]]
    x, s, f = rasterise(grid, scene_tensors(scenes, 26))
    cy, cx = torch.meshgrid(grid.centres_y(), grid.centres_x(), indexing="ij")
    from cardbot.model.anchor_end import cell_positions

    occupied, positions = cell_positions(torch.stack([cx, cy]), f, s, grid.cell)
    with torch.no_grad():
        out = head(torch.randn(2, 4, 8), torch.randn(2, 4, 4), torch.tensor([[True, True, False, False]] * 2),
                   torch.randn(2, 3, 13, 13), x, occupied, positions)
    empty = ~occupied.flatten(1)
    assert torch.allclose(out.reference.sum(1), torch.ones(2))
    assert float(out.reference[empty].abs().sum()) == 0 and float(out.scores[empty].abs().sum()) == 0
    assert float(out.scores[~empty].abs().min()) > 0  # every card is scored
    assert float(out.attention[:, :, 2:].sum()) == 0  # padding tokens get no attention


def _random_scenes(rng, counts):
    return [[SceneObject(tuple(rng.uniform(-0.8, 0.8, 2)), tuple(rng.random(26)), 0.15) for _ in range(k)] for k in counts]


def test_numpy_network_matches_torch_with_the_start_relation():
    torch.manual_seed(1)
    cfg = LangUNetConfig(vocab_size=30, **TINY, start_relation=True, end_anchor=True)
    model = LangUNet(cfg).eval()
    rng = np.random.default_rng(0)
    scenes = _random_scenes(rng, (1, 5, 9, 14))
    toks = [rng.integers(1, 30, size=t) for t in (3, 7, 5, 6)]
    tokens, mask = torch.zeros(4, 7, dtype=torch.long), torch.zeros(4, 7, dtype=torch.bool)
    for i, t in enumerate(toks):
        tokens[i, :len(t)], mask[i, :len(t)] = torch.tensor(t), True
    x, s, f = rasterise(cfg.grid(), scene_tensors(scenes, 26))
    with torch.no_grad():
        before = model(tokens, mask, x, s, f)
        for name, p in model.start_relation.named_parameters():  # as after training: nonzero scores
            if name.startswith(("weigh.", "count_rank.")):
                p.normal_(0.0, 1.0)
        ref = model(tokens, mask, x, s, f)
    assert float((ref.heat_start - before.heat_start).abs().amax()) > 0.1  # the head does move the start map
    net = NpLangUNet(cfg.to_dict(), [{k: v.numpy() for k, v in model.state_dict().items()}])
    for i in range(4):  # one sentence at a time, no padding, each scene its own number of cards
        got = net(toks[i], *rasterise_np(cfg.grid(), scenes[i], 26))
        np.testing.assert_allclose(got.heat_start, ref.heat_start[i].numpy(), atol=1e-5)
        np.testing.assert_allclose(got.start, ref.start[i].numpy(), atol=1e-5)
        np.testing.assert_allclose(got.end, ref.end[i].numpy(), atol=1e-5)


FLAG_OFF = "blocks-lang-unet.pt"  # a shipped model without the head (the card model now has it)
FLAG_OFF_SHA256 = "9e477080aaf5902deda7b80d3c69b2d08458b1497df1fb258d7d6d50461fa141"
# what that model's first member predicts in one pass on _blocks_examples() below. Pinned for the
# ensemble shipped in session 10 by the code of that session (the same starts as the weights before it;
# the first end one pitch lower); earlier sessions pinned older weights, the first by the code before
# start_relation existed
GOLDEN_START = [[0.79096, 0.911159], [-0.584956, -0.031866], [-0.759592, 0.342186], [-0.061239, 0.825473],
                [0.000393, -0.808515], [0.203632, -0.953181]]
GOLDEN_END = [[0.166667, -0.166667], [0.333333, -0.666667], [0.333333, -0.833333], [0.5, 0.0], [0.5, 0.5],
              [-0.333333, -0.166667]]
GOLDEN_START_LSE = [30.519203, 14.86559, 28.059923, 25.863079, 32.219917, 36.252514]  # logsumexp of the start logits


def _flag_off_model():
    from cardbot.model.checkpoint import load_model

    path = weights_dir() / FLAG_OFF
    if not path.is_file():
        pytest.skip(f"{path} is not present")
    return path, load_model(path)


def _first_member(model) -> LangUNet:
    """The model itself, or an ensemble's first member (the shipped Blocks model is an ensemble)."""
    return model.members[0] if hasattr(model, "members") else model


def _blocks_examples(loaded, shared_dir) -> list[Example]:
    from cardbot.evaluate import blocks_examples_for

    return blocks_examples_for(loaded, shared_dir / "data" / "blocks" / "devset.json.gz")[::97][:6]


def _outputs(model, loaded, examples):
    from cardbot.training.encode import encode

    data, _ = encode(examples, loaded.vocab, model.config.n_identities)
    x, s, f = rasterise(model.config.grid(), data.scene)
    with torch.no_grad():
        return model.eval()(data.tokens, data.token_mask, x, s, f)


def test_flag_off_runs_no_new_code_and_predicts_as_before(monkeypatch, shared_dir):
    import dataclasses

    path, loaded = _flag_off_model()
    single = _first_member(loaded.model)
    model = LangUNet(dataclasses.replace(single.config, tta_mirror=False))  # one pass, raw logits
    model.load_state_dict(single.state_dict())
    assert not model.config.start_relation and model.start_relation is None
    assert not any(k.startswith("start_relation.") for k in model.state_dict())

    def refuse(*_a, **_k):
        raise AssertionError("the start relation ran with the flag off")
    monkeypatch.setattr(StartRelation, "forward", refuse)
    out = _outputs(model, loaded, _blocks_examples(loaded, shared_dir))
    assert hashlib.sha256(path.read_bytes()).hexdigest() == FLAG_OFF_SHA256, "new Blocks weights: remake the golden values"
    np.testing.assert_allclose(out.start.numpy(), GOLDEN_START, atol=2e-6)
    np.testing.assert_allclose(out.end.numpy(), GOLDEN_END, atol=2e-6)
    np.testing.assert_allclose(out.logits[:, 0].flatten(1).logsumexp(1).numpy(), GOLDEN_START_LSE, atol=1e-5)


def test_zero_init_warm_start_predicts_exactly_as_the_model_it_starts_from(shared_dir):
    import dataclasses

    from cardbot.training.loop import _warm_start
    from cardbot.training.encode import encode

    path, loaded = _flag_off_model()
    old = _first_member(loaded.model).eval()
    new = LangUNet(dataclasses.replace(old.config, start_relation=True)).eval()
    _warm_start(new, {"state_dict": old.state_dict()}, path)
    examples = _blocks_examples(loaded, shared_dir)
    a, b = _outputs(old, loaded, examples), _outputs(new, loaded, examples)
    for name in ("start", "end", "heat_start", "heat_end", "logits", "end_coords"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    # the numpy twin, too: zero scores added to the start logits change no bit
    n_ids = old.config.n_identities
    data, _ = encode(examples[:4], loaded.vocab, n_ids)
    np_old = NpLangUNet(old.config.to_dict(), [{k: v.numpy() for k, v in old.state_dict().items()}])
    np_new = NpLangUNet(new.config.to_dict(), [{k: v.numpy() for k, v in new.state_dict().items()}])
    for i, e in enumerate(examples[:4]):
        ids = data.tokens[i][data.token_mask[i]].numpy()
        scene = rasterise_np(old.config.grid(), e.objects, n_ids)
        p, q = np_old(ids, *scene), np_new(ids, *scene)
        assert np.array_equal(p.heat_start, q.heat_start) and np.array_equal(p.start, q.start)
        assert np.array_equal(p.end, q.end)


RELATIONAL = ("nearest", "row_ordinal", "adjacent")


def _relational_examples(n: int, seed: int) -> list[Example]:
    """Generated card scenes; select a card named only by where it lies: "the card nearest the
    queen", "the second card from the left in the bottom row", "the card just above the 7c"
    (each kind in turn, train phrasings, every description unique in its scene)."""
    from cardbot.data.cards_intents import describe
    from cardbot.data.cards_text import Chooser, sentence
    from cardbot.data.cards_world import Intent, sample_scene
    from cardbot.training.cards_data import CARD_SIZE_BOARD

    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        cards = sample_scene(rng, int(rng.integers(4, 13)))
        kind = RELATIONAL[len(out) % len(RELATIONAL)]
        options = [(i, ref) for i in range(len(cards)) for ref in describe(cards, i, (kind,))]
        if not options:
            continue
        i, ref = options[int(rng.integers(len(options)))]
        objects = tuple(SceneObject(c.position_board, card_vector(c.code), CARD_SIZE_BOARD, c.code) for c in cards)
        out.append(Example(sentence(Intent(ref, None), cards, Chooser(rng, False)), objects,
                           cards[i].position_board, None))
    return out


@pytest.mark.slow
def test_a_short_run_learns_positional_starts_the_heat_map_misses(tmp_path):
    """Same data, seed and recipe with and without the head (400 steps each)."""
    from cardbot.training.loop import TrainConfig, train

    train_set, dev = _relational_examples(1600, 0), _relational_examples(300, 1)
    model = dict(channels=8, embed_dim=16, lstm_hidden=16, n_identities=26)
    ta = {}
    for rel in (False, True):
        cfg = TrainConfig(epochs=8, batch_size=32, lr=1e-2, lr_schedule="constant", warmup_epochs=0.2, seed=0,
                          model=dict(model, start_relation=rel))
        r = train(train_set, dev, tmp_path / f"m{int(rel)}.pt", cfg, progress=False, augmentable=[False] * len(train_set))
        ta[rel] = max(h["dev"]["start"]["ta"] for h in r["history"])  # the saved (best) epoch's
    print(f"dev start TA on nearest / row ordinal / adjacent starts: heat map alone {ta[False]:.3f}, "
          f"with the start relation {ta[True]:.3f}")
    assert ta[True] >= 0.8 and ta[True] - ta[False] >= 0.2, ta
