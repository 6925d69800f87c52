"""The anchor end (LangUNetConfig.end_anchor): exact decoding, numpy == torch, warm start, learning."""

import random

import numpy as np
import pytest
import torch

from cardbot.data import Example
from cardbot.errors import ConfigError
from cardbot.model.anchor_end import STEP_BINS, AnchorEnd, cell_positions
from cardbot.model.config import LangUNetConfig
from cardbot.model.grid import SceneObject, rasterise, rasterise_np, scene_tensors
from cardbot.model.lang_unet import LangUNet
from cardbot.model.np_lang_unet import NpLangUNet

P = 1.0 / 6.0
TINY = dict(channels=8, embed_dim=16, lstm_hidden=16, n_identities=20, end_offset=True)


def _one_hot(k: int, n: int = 20) -> tuple[float, ...]:
    return tuple(1.0 if i == k else 0.0 for i in range(n))


def test_hard_decoding_is_a_card_position_plus_whole_steps():
    head = AnchorEnd(feat_channels=3, rel_features=4, cell=P)
    grid = LangUNetConfig().grid()
    objs = [SceneObject((0.21, -0.07), _one_hot(0), 0.15), SceneObject((-0.4, 0.33), _one_hot(1), 0.15)]
    _, s, f = rasterise(grid, scene_tensors([objs], 20))
    cy, cx = torch.meshgrid(grid.centres_y(), grid.centres_x(), indexing="ij")
    occupied, positions = cell_positions(torch.stack([cx, cy]), f, s, grid.cell)
    assert int(occupied.sum()) == 2
    with torch.no_grad():  # make slot 1 and 2 both want the first card's cell, the step +1 pitch in x
        feat = torch.zeros(1, 3, 13, 13)
        row, col = grid.cell_of(torch.tensor([[0.21, -0.07]]))
        feat[0, 0, row, col] = 10.0
        head.anchor.weight.zero_()
        head.anchor.weight[:, 0] = 1.0
        head.anchor.bias.zero_()
        head.table.weight.zero_()
        head.table.bias.fill_(-50.0)
        head.step.weight.zero_()
        bias = torch.full((2, STEP_BINS), -5.0)
        bias[0, (STEP_BINS - 1) // 2 + 2] = 5.0  # x: +2 half pitches
        bias[1, (STEP_BINS - 1) // 2] = 5.0  # y: no step
        head.step.bias.copy_(bias.flatten())
    out = head(feat, torch.zeros(1, 4), occupied, positions, hard=True)
    np.testing.assert_allclose(out.end[0].numpy(), [0.21 + P, -0.07], atol=1e-6)  # exact, off the lattice
    soft = head(feat, torch.zeros(1, 4), occupied, positions, hard=False)
    assert torch.allclose(soft.anchor_weights.sum(-1), torch.ones(1, 2))
    empty = ~occupied.flatten(1)
    assert float(soft.anchor_weights.detach()[0, :, :-1][:, empty[0]].sum()) == 0.0  # never a cell without a card
    with torch.no_grad():  # the table as the anchor: the end is a step from its centre
        head.table.bias.fill_(50.0)
    np.testing.assert_allclose(head(feat, torch.zeros(1, 4), occupied, positions, hard=True).end[0].numpy(),
                               [P, 0.0], atol=1e-6)


def test_the_label_alone_says_which_cards_and_step_explain_it():
    from cardbot.model.anchor_end import explain

    cards = torch.tensor([[0.12, -0.31], [-0.4, 0.05], [0.52, 0.2]])  # off the lattice
    cand = torch.cat([cards, torch.zeros(1, 2)]).T[None]  # (1, xy, 4): three cards and the table
    valid = torch.ones(1, 4, dtype=torch.bool)
    steps = (torch.arange(STEP_BINS) - (STEP_BINS - 1) / 2) * 0.5 * P
    centre = (STEP_BINS - 1) // 2
    cases = [(cards[1] + torch.tensor([-P, 0.0]), {1}, (centre - 2, centre)),  # left of card 1
             ((cards[0] + cards[2]) / 2, {0, 2}, (centre, centre)),  # between cards 0 and 2
             (torch.tensor([-0.75, 0.75]), {3}, (0, STEP_BINS - 1)),  # the table's top left corner
             (cards[2] + torch.tensor([0.5 * P, -1.5 * P]), {2}, (centre + 1, centre - 3))]
    for target, which, bins in cases:
        p, q, b, rest = explain(cand, valid, target[None], steps)
        assert {int(p), int(q)} == which and tuple(b[0].tolist()) == bins and float(rest) < 1e-5, target
    p, q, b, rest = explain(cand, valid, torch.tensor([[0.0333, 0.5]]), steps)  # no card explains it
    assert float(rest) > 1e-3


def _torch_and_numpy(cfg: LangUNetConfig, model: LangUNet, seed: int, n_objects: int, tokens: np.ndarray):
    """(torch output, numpy output) of one model on one random scene and sentence."""
    n = cfg.n_identities
    rng = np.random.default_rng(seed)
    objs = [SceneObject(tuple(rng.uniform(-0.8, 0.8, 2)), tuple(rng.random(n)), 0.15) for _ in range(n_objects)]
    x, s, f = rasterise(cfg.grid(), scene_tensors([objs], n))
    with torch.no_grad():
        ref = model(torch.tensor(tokens[None]), torch.ones(1, len(tokens), dtype=torch.bool), x, s, f)
    net = NpLangUNet(cfg.to_dict(), [{k: v.numpy() for k, v in model.state_dict().items()}])
    return ref, net(tokens, *rasterise_np(cfg.grid(), objs, n))


@pytest.mark.parametrize("gate", [-5.0, 5.0])
def test_numpy_network_matches_torch_with_the_anchor_end(gate):
    torch.manual_seed(1)
    cfg = LangUNetConfig(vocab_size=30, **{**TINY, "n_identities": 26}, end_anchor=True)
    model = LangUNet(cfg).eval()
    with torch.no_grad():
        model.anchor_end.gate.bias.fill_(gate)
    ref, got = _torch_and_numpy(cfg, model, 0, 5, np.array([3, 8, 2, 15, 4]))
    chosen = ref.anchor.end[0] if gate > 0 else None
    np.testing.assert_allclose(got.end, ref.end[0].numpy(), atol=1e-5)
    if chosen is not None:
        np.testing.assert_allclose(got.end, chosen.numpy(), atol=1e-5)
        assert got.end_mass == pytest.approx(float(ref.anchor.confidence[0]), abs=1e-5) and 0 < got.end_mass <= 1
    else:
        assert got.end_mass is None  # the heat map's end: its mass is read off the map
    np.testing.assert_allclose(got.start, ref.start[0].numpy(), atol=1e-5)


def test_warm_start_keeps_the_old_weights_and_adds_the_head(tmp_path):
    from cardbot.training.loop import _warm_start

    old = LangUNet(LangUNetConfig(vocab_size=30, **TINY))
    new = LangUNet(LangUNetConfig(vocab_size=30, **TINY, end_anchor=True))
    _warm_start(new, {"state_dict": old.state_dict()}, tmp_path / "old.pt")
    for k, v in old.state_dict().items():
        assert torch.equal(new.state_dict()[k], v), k
    wider = LangUNet(LangUNetConfig(vocab_size=30, **{**TINY, "channels": 12}))
    with pytest.raises(ConfigError, match="do not fit"):
        _warm_start(new, {"state_dict": wider.state_dict()}, tmp_path / "wide.pt")


def _spread_cards(rng: random.Random, fewest: int, most: int) -> tuple[list, list]:
    """(positions, numbers) of fewest..most cards at arbitrary places, no two in one cell."""
    while True:
        k = rng.randint(fewest, most)
        pos = [(rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6)) for _ in range(k)]
        if not any(abs(a[0] - b[0]) < P and abs(a[1] - b[1]) < P for i, a in enumerate(pos) for b in pos[i + 1:]):
            return pos, rng.sample(range(1, 21), k)


def _relation_examples(n: int, seed: int) -> list[Example]:
    """Cards at arbitrary (off-lattice) places; "put it left of 7" etc.: ends a card plus one pitch."""
    rng = random.Random(seed)
    words = {"left": (-P, 0.0), "right": (P, 0.0), "above": (0.0, P), "below": (0.0, -P)}
    out = []
    while len(out) < n:
        pos, ids = _spread_cards(rng, 3, 5)
        k = len(pos)
        word = rng.choice(sorted(words))
        a = rng.randrange(1, k)
        end = (pos[a][0] + words[word][0], pos[a][1] + words[word][1])
        objs = tuple(SceneObject(p, _one_hot(i - 1), 0.15) for p, i in zip(pos, ids))
        out.append(Example(f"move block {ids[0]} {word} of block {ids[a]}", objs, pos[0], end))
    return out


def test_a_short_run_learns_exact_ends_off_the_lattice(tmp_path):
    """A card plus one pitch lies up to half a cell from any cell centre, so the heat map's end
    is rarely within the TA tolerance after a short run (about 0.1 here); the anchor end is exact."""
    from cardbot.training.loop import TrainConfig, train

    cfg = TrainConfig(epochs=6, batch_size=32, lr=5e-3, warmup_epochs=0.2, seed=0,
                      model=dict(TINY, end_anchor=True))
    r = train(_relation_examples(640, 0), _relation_examples(120, 1), tmp_path / "m.pt", cfg, progress=False)
    ends = [h["dev"]["end"]["ta"] for h in r["history"]]
    assert ends[-1] >= 0.9 and ends[0] < 0.2, ends


def test_train_only_leaves_the_rest_of_a_warm_started_model_as_it_was(tmp_path):
    import dataclasses

    from cardbot.model.checkpoint import load_model
    from cardbot.training.loop import TrainConfig, train

    examples, dev = _relation_examples(96, 0), _relation_examples(32, 1)
    base = TrainConfig(epochs=1, batch_size=32, lr=5e-3, warmup_epochs=0.2, seed=0, model=dict(TINY))
    train(examples, dev, tmp_path / "base.pt", base, progress=False)
    head = dataclasses.replace(base, train_only="anchor_end.", model=dict(TINY, end_anchor=True))
    for name, cfg in (("head", head), ("still", dataclasses.replace(head, lr=0.0))):
        train(examples, dev, tmp_path / f"{name}.pt", cfg, progress=False, init_from=tmp_path / "base.pt")
    before = load_model(tmp_path / "base.pt").model.state_dict()
    after, still = (load_model(tmp_path / f"{n}.pt").model.state_dict() for n in ("head", "still"))
    assert all(torch.equal(after[k], v) for k, v in before.items())  # the trunk is untouched
    moved = [k for k in after if k.startswith("anchor_end.") and not torch.equal(after[k], still[k])]
    assert len(moved) >= 4, moved  # the head did learn (against the same start, not trained)
    assert load_model(tmp_path / "head.pt").meta["init_from"]["path"] == str(tmp_path / "base.pt")
    with pytest.raises(ConfigError, match="matches no parameter"):
        train(examples, dev, tmp_path / "none.pt", TrainConfig(epochs=1, train_only="nothing.", model=dict(TINY)),
              progress=False)


@pytest.mark.parametrize("gate", [-5.0, 5.0])
@pytest.mark.parametrize("tta", [False, True])
def test_numpy_network_matches_torch_with_named_anchors(gate, tta):
    """The same choices and points; with tta_mirror the heat maps are averaged over the mirrors
    while the anchor end reads the scene as given, in both runtimes."""
    torch.manual_seed(2)
    cfg = LangUNetConfig(vocab_size=30, **{**TINY, "n_identities": 26}, end_anchor=True, anchor_named=True,
                         start_relation=True, tta_mirror=tta)
    model = LangUNet(cfg).eval()
    model.swap_x.copy_(torch.arange(30).roll(1))  # any mirror table: both runtimes must apply the same one
    with torch.no_grad():  # the named selection starts at zero: give it weights so its path matters
        model.anchor_end.named_select.weight.normal_(0.0, 2.0)
        model.anchor_end.named_select.bias.normal_(0.0, 1.0)
        model.anchor_end.gate.bias.fill_(gate)
    ref, got = _torch_and_numpy(cfg, model, 3, 6, np.array([3, 8, 2, 15, 4, 9, 11]))
    np.testing.assert_allclose(got.end, ref.end[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(got.start, ref.start[0].numpy(), atol=1e-5)
    if gate > 0:
        assert got.end_mass == pytest.approx(float(ref.anchor.confidence[0]), abs=1e-5)


def test_named_anchors_start_as_the_model_they_warm_start_from(tmp_path):
    from cardbot.training.loop import _warm_start

    torch.manual_seed(4)
    old = LangUNet(LangUNetConfig(vocab_size=30, **TINY, end_anchor=True)).eval()
    new = LangUNet(LangUNetConfig(vocab_size=30, **TINY, end_anchor=True, anchor_named=True)).eval()
    _warm_start(new, {"state_dict": old.state_dict()}, tmp_path / "old.pt")
    examples = _between_examples(8, 5)
    from cardbot.training.encode import encode
    from cardbot.language import Vocabulary

    vocab = Vocabulary(("<pad>", "<unk>", "move", "block", "between", "and") + tuple(str(k) for k in range(1, 21)))
    data, _ = encode(examples, vocab, 20)
    x, s, f = rasterise(LangUNetConfig(**TINY).grid(), data.scene)
    with torch.no_grad():
        a = old(data.tokens, data.token_mask, x, s, f)
        b = new(data.tokens, data.token_mask, x, s, f)
    assert torch.equal(a.anchor.anchor_weights, b.anchor.anchor_weights) and torch.equal(a.end, b.end)
    with pytest.raises(ValueError, match="need end_anchor"):
        LangUNet(LangUNetConfig(vocab_size=30, **TINY, anchor_named=True))


def _between_examples(n: int, seed: int) -> list[Example]:
    """"move block 3 between block 7 and block 12": the end is the middle of two named cards."""
    rng = random.Random(seed)
    out = []
    while len(out) < n:
        pos, ids = _spread_cards(rng, 4, 6)
        k = len(pos)
        a, b = rng.sample(range(1, k), 2)
        end = ((pos[a][0] + pos[b][0]) / 2, (pos[a][1] + pos[b][1]) / 2)
        objs = tuple(SceneObject(p, _one_hot(i - 1), 0.15) for p, i in zip(pos, ids))
        out.append(Example(f"move block {ids[0]} between block {ids[a]} and block {ids[b]}", objs, pos[0], end))
    return out


@pytest.mark.slow
def test_named_anchors_learn_the_middle_of_two_named_cards(tmp_path):
    """The second card of "between A and B" is in no input map of the U-Net: chosen from the
    features alone the middle is mostly wrong after a short run; named by its words it is found."""
    from cardbot.training.loop import TrainConfig, train

    ta = {}
    for named in (False, True):
        cfg = TrainConfig(epochs=10, batch_size=32, lr=5e-3, warmup_epochs=0.2, seed=0,
                          model=dict(TINY, end_anchor=True, anchor_named=named))
        r = train(_between_examples(640, 0), _between_examples(120, 1), tmp_path / f"{named}.pt", cfg, progress=False)
        ta[named] = max(h["dev"]["end"]["ta"] for h in r["history"])
    assert ta[True] >= 0.9 and ta[False] < 0.5, ta  # measured: 0.99 and 0.25


def test_on_the_lattice_the_nearest_card_explains_a_snapped_end():
    """Blocks: the end lies on the board's lattice, the block beside it need not; the anchor end
    snaps, and the label is explained by the nearest single block plus whole steps."""
    from cardbot.model.anchor_end import explain, snap

    cards = torch.tensor([[0.55, -0.38], [-0.37, 0.30], [0.05, 0.52]])  # off the lattice
    cand = torch.cat([cards, torch.zeros(1, 2)]).T[None]  # (1, xy, 4): the table's centre last
    valid = torch.ones(1, 4, dtype=torch.bool)
    steps = (torch.arange(STEP_BINS) - (STEP_BINS - 1) / 2) * 0.5 * P
    target = snap(cards[0] + torch.tensor([-P, 0.0]), P)  # "left of" card 0, on the lattice
    p, q, b, rest = explain(cand, valid, target[None], steps, lattice=P)
    assert int(p) == int(q) == 0 and float(rest) == 0.0
    assert torch.allclose(snap(cards[0] + steps[b[0]], P), target)
    head = AnchorEnd(feat_channels=3, rel_features=4, cell=P, lattice=True)
    out = head(torch.zeros(1, 3, 13, 13), torch.zeros(1, 4), torch.zeros(1, 13, 13, dtype=torch.bool),
               torch.zeros(1, 2, 13, 13), hard=True)
    assert torch.allclose(out.end, snap(out.end, P))  # whatever it chose, on the lattice


def test_numpy_network_matches_torch_on_the_lattice():
    torch.manual_seed(5)
    cfg = LangUNetConfig(vocab_size=30, **TINY, end_anchor=True, anchor_lattice=True)
    model = LangUNet(cfg).eval()
    with torch.no_grad():
        model.anchor_end.gate.bias.fill_(5.0)
    ref, got = _torch_and_numpy(cfg, model, 6, 5, np.array([3, 8, 2, 15, 4]))
    np.testing.assert_allclose(got.end, ref.end[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(got.end * 6, np.round(got.end * 6), atol=1e-4)


def test_the_gate_threshold_keeps_the_heat_maps_end_below_it():
    """anchor_gate (an inference setting): the anchor end only where the gate's logit is above it,
    in torch and numpy alike."""
    torch.manual_seed(7)
    cfg = LangUNetConfig(vocab_size=30, **TINY, end_anchor=True)
    model = LangUNet(cfg).eval()
    with torch.no_grad():
        model.anchor_end.gate.weight.zero_()
        model.anchor_end.gate.bias.fill_(1.5)  # open at the default threshold 0
    tokens = np.array([3, 8, 2, 15, 4])
    ref, got = _torch_and_numpy(cfg, model, 8, 5, tokens)
    np.testing.assert_allclose(ref.end[0].numpy(), ref.anchor.end[0].numpy())
    assert got.end_mass is not None
    high = LangUNetConfig(**{**cfg.to_dict(), "anchor_gate": 2.0})
    strict = LangUNet(high).eval()
    strict.load_state_dict(model.state_dict())
    ref2, got2 = _torch_and_numpy(high, strict, 8, 5, tokens)
    assert not torch.allclose(ref2.end, ref2.anchor.end)  # the heat map's end
    np.testing.assert_allclose(got2.end, ref2.end[0].numpy(), atol=1e-5)
    assert got2.end_mass is None


def test_both_predict_paths_report_the_anchor_ends_mass_only_where_it_was_used(tmp_path):
    """A gate logit above 0 but under anchor_gate keeps the heat map's end, so neither runtime may
    report the anchor end's confidence as the place's mass (the assistant's place check reads it)."""
    from cardbot.language import Vocabulary
    from cardbot.model.checkpoint import load_model, make_checkpoint, save_checkpoint
    from cardbot.model.predict import predict as predict_torch
    from cardbot.model.runtime import load_inference, predict as predict_np

    torch.manual_seed(9)
    words = ("<pad>", "<unk>", "move", "block", "left", "of") + tuple(str(k) for k in range(1, 25))
    cfg = LangUNetConfig(vocab_size=len(words), **TINY, end_anchor=True, anchor_gate=2.0)
    model = LangUNet(cfg).eval()
    with torch.no_grad():
        model.anchor_end.gate.weight.zero_()
        model.anchor_end.gate.bias.fill_(1.0)  # open at threshold 0, shut at 2
    path = tmp_path / "m.pt"
    save_checkpoint(make_checkpoint(model, Vocabulary(words)), path)
    objs = [SceneObject((0.1 * k - 0.3, 0.05 * k), tuple(float(j == k) for j in range(20)), 0.15) for k in range(5)]
    for predict, loaded in ((predict_torch, load_model(path)), (predict_np, load_inference(path))):
        assert predict(loaded, "move block 3 left of 4", objs).end_mass is None


def _self_model(seed: int, tta: bool = False, bias: float | None = None) -> tuple[LangUNetConfig, LangUNet]:
    torch.manual_seed(seed)
    cfg = LangUNetConfig(vocab_size=30, **{**TINY, "n_identities": 26}, end_anchor=True, anchor_named=True,
                         start_relation=True, anchor_self=True, anchor_context=True, tta_mirror=tta)
    model = LangUNet(cfg).eval()
    with torch.no_grad():  # the new layers start at zero: give them weights so their paths matter
        for layer in (model.anchor_end.named_select, model.anchor_end.context_select):
            layer.weight.normal_(0.0, 2.0)
            layer.bias.normal_(0.0, 1.0)
        model.anchor_end.self_weight.weight.normal_(0.0, 0.5)
        model.anchor_end.self_weight.bias.fill_(0.3 if bias is None else bias)
        model.anchor_end.gate.bias.fill_(5.0)
    return cfg, model


@pytest.mark.parametrize("tta", [False, True])
def test_numpy_network_matches_torch_anchoring_on_the_moved_card_and_slot_states(tta):
    cfg, model = _self_model(5, tta)
    ref, got = _torch_and_numpy(cfg, model, 4, 6, np.array([3, 8, 2, 15, 4, 9, 11]))
    np.testing.assert_allclose(got.end, ref.end[0].numpy(), atol=1e-5)
    np.testing.assert_allclose(got.start, ref.start[0].numpy(), atol=1e-5)
    assert got.end_mass == pytest.approx(float(ref.anchor.confidence[0]), abs=1e-5)


def test_a_heavy_start_weight_anchors_both_slots_on_the_start_maps_card():
    """With a large weight on the start map, "move it two spaces right" reads two pitches right of
    whichever card the start map chose, for any sentence and scene."""
    cfg, model = _self_model(6, bias=1e3)
    with torch.no_grad():
        model.anchor_end.self_weight.weight.zero_()
        model.anchor_end.table.bias.fill_(-1e6)  # not the table's centre
    for seed in range(4):
        ref, _ = _torch_and_numpy(cfg, model, seed, 5, np.array([3, 8, 2, 15, 4]))
        picked = ref.anchor.anchor_weights[0].argmax(-1)  # (2 slots,)
        on_card = ref.anchor.valid[0, :-1]  # (HW,) cells holding a card
        peak = ref.logits[0, 0].flatten().masked_fill(~on_card, float("-inf")).argmax()  # the start map's card
        assert picked.tolist() == [int(peak)] * 2
        torch.testing.assert_close(ref.anchor.anchors[0, 0], ref.anchor.candidates[0, :, peak])


def test_anchor_self_and_context_start_as_the_model_they_warm_start_from(tmp_path):
    from cardbot.training.loop import _warm_start

    torch.manual_seed(7)
    flags = dict(vocab_size=30, **{**TINY, "n_identities": 26}, end_anchor=True, anchor_named=True, start_relation=True)
    old = LangUNet(LangUNetConfig(**flags)).eval()
    new = LangUNet(LangUNetConfig(**flags, anchor_self=True, anchor_context=True)).eval()
    _warm_start(new, {"state_dict": old.state_dict()}, tmp_path / "old.pt")
    rng = np.random.default_rng(3)
    objs = [SceneObject(tuple(rng.uniform(-0.8, 0.8, 2)), tuple(rng.random(26)), 0.15) for _ in range(6)]
    x, s, f = rasterise(old.config.grid(), scene_tensors([objs], 26))
    tokens, mask = torch.tensor([[3, 8, 2, 15, 4]]), torch.ones(1, 5, dtype=torch.bool)
    with torch.no_grad():
        a, b = old(tokens, mask, x, s, f), new(tokens, mask, x, s, f)
    assert torch.equal(a.anchor.anchor_weights, b.anchor.anchor_weights) and torch.equal(a.end, b.end)
    with pytest.raises(ValueError, match="need end_anchor"):
        LangUNet(LangUNetConfig(vocab_size=30, **TINY, anchor_self=True))
    with pytest.raises(ValueError, match="needs anchor_named"):
        LangUNet(LangUNetConfig(vocab_size=30, **TINY, end_anchor=True, anchor_context=True))


def test_stated_anchors_win_where_the_label_alone_is_ambiguous():
    """On a pitch lattice many cards and steps reach a label exactly; `explain` takes one card
    before two, so "between the 0 and the 2" trains towards the card in the middle. Anchors the
    data states are taken as they are, with the step that then reaches the label."""
    from cardbot.model.anchor_end import explain, given

    cards = torch.tensor([[-2 * P, 0.0], [0.0, P], [2 * P, 0.0]])  # on the lattice
    cand = torch.cat([cards, torch.zeros(1, 2)]).T[None]  # (1, xy, 4)
    valid = torch.ones(1, 4, dtype=torch.bool)
    steps = (torch.arange(STEP_BINS) - (STEP_BINS - 1) / 2) * 0.5 * P
    centre = (STEP_BINS - 1) // 2
    target = torch.tensor([[0.0, 0.0]])  # the middle of cards 0 and 2
    p, q, _, rest = explain(cand, valid, target, steps)
    assert {int(p), int(q)} != {0, 2} and float(rest) < 1e-5  # a single card (or the table) explains it too
    stated = torch.stack([cards[0], cards[2]])[None]  # (1, 2 slots, xy)
    p, q, bins, rest = given(cand, valid, target, steps, stated)
    assert (int(p), int(q)) == (0, 2) and bins[0].tolist() == [centre, centre] and float(rest) < 1e-6
    p, q, bins, rest = given(cand, valid, target, steps, torch.stack([cards[1], cards[1]])[None])
    assert (int(p), int(q)) == (1, 1) and bins[0].tolist() == [centre, centre - 2]  # one pitch below card 1
    unknown = torch.full((1, 2, 2), float("nan"))
    assert float(given(cand, valid, target, steps, unknown)[3]) == float("inf")
    off = torch.tensor([[[0.3, 0.3], [0.3, 0.3]]])  # no card there
    assert float(given(cand, valid, target, steps, off)[3]) == float("inf")


def test_generated_lines_state_anchors_that_reach_their_ends(tmp_path):
    from cardbot.data.cards_corpus import CorpusSizes, write_corpus
    from cardbot.model.anchor_end import given
    from cardbot.model import card_identity
    from cardbot.training.cards_data import card_examples
    from cardbot.training.encode import encode
    from cardbot.language import Vocabulary

    write_corpus(tmp_path, seed=5, sizes=CorpusSizes(300, 10, 10, 5))
    examples = card_examples(tmp_path / "train.jsonl")
    with_end = [e for e in examples if e.end_board is not None]
    assert with_end and all(e.anchors_board is not None for e in with_end)
    assert all(e.anchors_board is None for e in examples if e.end_board is None)
    cfg = LangUNetConfig(vocab_size=2, n_identities=card_identity.N_IDENTITIES)
    data, _ = encode(with_end, Vocabulary(("<pad>", "<unk>")), cfg.n_identities, augmentable=[False] * len(with_end))
    x, s, f = rasterise(cfg.grid(), data.scene)
    occupied, positions = cell_positions(LangUNet(cfg).centres, f, s, cfg.grid_cell)
    b = len(with_end)
    cand = torch.cat([positions.flatten(2), torch.zeros(b, 2, 1)], -1)
    valid = torch.cat([occupied.flatten(1), torch.ones(b, 1, dtype=torch.bool)], -1)
    steps = (torch.arange(STEP_BINS) - (STEP_BINS - 1) / 2) * 0.5 * P
    rest = given(cand, valid, data.end, steps, data.anchors)[3]
    assert (rest < 1e-3).float().mean() > 0.99, rest  # all but cards sharing a cell with another
    with pytest.raises(ValueError, match="must not be augmentable"):
        encode(with_end[:2], Vocabulary(("<pad>", "<unk>")), cfg.n_identities, augmentable=[True, False])


def test_the_vote_takes_the_end_most_members_agree_on():
    from cardbot.model.np_anchor_end import vote

    a, b = np.array([0.1, 0.2], np.float32), np.array([-0.3, 0.5], np.float32)
    end, gate, conf, table = vote([(a, 1.0, 0.9, False), (b, 3.0, 0.99, True), (a.copy(), -1.0, 0.6, False)])
    assert end.tolist() == a.tolist() and gate == pytest.approx(1.0) and conf == pytest.approx(0.5) and not table
    end, _, conf, table = vote([(a, 0.0, 0.4, False), (b, 0.0, 0.8, True)])  # one each: the surer one
    assert end.tolist() == b.tolist() and conf == pytest.approx(0.4) and table  # on the table, as its member says
    end, gate, conf, _ = vote([(a, 2.0, 0.7, False)])  # one model: its own
    assert end.tolist() == a.tolist() and (gate, conf) == pytest.approx((2.0, 0.7))


@pytest.mark.parametrize("table", [-20.0, 20.0])
def test_both_predict_paths_say_when_the_end_is_a_place_on_the_table(tmp_path, table):
    """With the table's logit far above every card's, both anchors are the table's centre: the end
    is a place on the table (the assistant puts it in the task area); far below, it is read off a
    card. Torch and numpy say the same, and say nothing where the heat map's end was used."""
    from cardbot.language import Vocabulary
    from cardbot.model.checkpoint import load_model, make_checkpoint, save_checkpoint
    from cardbot.model.predict import predict as predict_torch
    from cardbot.model.runtime import load_inference, predict as predict_np

    words = ("<pad>", "<unk>", "put", "the", "in", "top", "left", "corner") + tuple(str(k) for k in range(1, 21))
    cfg = LangUNetConfig(vocab_size=len(words), **{**TINY, "n_identities": 26}, end_anchor=True)
    torch.manual_seed(2)
    model = LangUNet(cfg).eval()
    with torch.no_grad():
        model.anchor_end.gate.bias.fill_(5.0)
        model.anchor_end.table.bias.fill_(table)
    path = tmp_path / "m.pt"
    save_checkpoint(make_checkpoint(model, Vocabulary(words)), path)
    rng = np.random.default_rng(3)
    objs = [SceneObject(tuple(rng.uniform(-0.8, 0.8, 2)), tuple(rng.random(26)), 0.15) for _ in range(5)]
    t = predict_torch(load_model(path), "put the 3 in the top left corner", objs)
    n = predict_np(load_inference(path), "put the 3 in the top left corner", objs)
    assert t.end_on_table is n.end_on_table is (table > 0)
    np.testing.assert_allclose(t.end_board, n.end_board, atol=1e-5)
    with torch.no_grad():
        model.anchor_end.gate.bias.fill_(-20.0)  # the heat map's end
    save_checkpoint(make_checkpoint(model, Vocabulary(words)), path)
    assert not predict_torch(load_model(path), "put the 3 in the top left corner", objs).end_on_table
    assert not predict_np(load_inference(path), "put the 3 in the top left corner", objs).end_on_table


def test_an_ensemble_with_the_anchor_end_votes_alike_in_torch_and_numpy(tmp_path):
    """Three members, two of them the same weights: where the gate opens the ensemble's end is
    theirs; torch and numpy give the same points and mass through `predict`."""
    from cardbot.language import Vocabulary
    from cardbot.model.checkpoint import ensemble_checkpoint, load_model, make_checkpoint, save_checkpoint
    from cardbot.model.predict import predict as predict_torch
    from cardbot.model.runtime import load_inference, predict as predict_np

    words = ("<pad>", "<unk>", "move", "card", "left", "of", "the", "to", "between", "and") + tuple(
        str(k) for k in range(1, 21))
    paths = []
    for k, seed in enumerate((0, 1, 0)):
        cfg = LangUNetConfig(**{**_self_model(seed)[0].to_dict(), "vocab_size": len(words)})
        torch.manual_seed(seed)
        model = LangUNet(cfg).eval()
        with torch.no_grad():
            for p in model.parameters():
                p.mul_(3.0)
            model.anchor_end.gate.bias.fill_(5.0)
        paths.append(tmp_path / f"m{k}.pt")
        save_checkpoint(make_checkpoint(model, Vocabulary(words)), paths[-1])
    path = tmp_path / "ens.pt"
    save_checkpoint(ensemble_checkpoint(paths), path)
    ens, single = load_model(path), load_model(paths[0])
    from typer.testing import CliRunner
    from cardbot.cli.app import app
    r = CliRunner().invoke(app, ["train", "ensemble", *map(str, paths), "--anchor-gate", "0.75", "--out", str(tmp_path / "g.pt")])
    assert r.exit_code == 0, r.output
    assert load_model(tmp_path / "g.pt").model.config.anchor_gate == 0.75 and ens.model.config.anchor_gate == 0.0
    rng = np.random.default_rng(4)
    for text in ("move card 3 to the left of card 7", "move 12 between 5 and 9", "move the 4 left"):
        objs = [SceneObject(tuple(rng.uniform(-0.8, 0.8, 2)), tuple(rng.random(26)), 0.15) for _ in range(6)]
        t, n, one = predict_torch(ens, text, objs), predict_np(load_inference(path), text, objs), predict_torch(single, text, objs)
        np.testing.assert_allclose(t.end_board, n.end_board, atol=1e-4)
        np.testing.assert_allclose(t.start_board, n.start_board, atol=1e-4)
        assert t.end_mass == pytest.approx(n.end_mass, abs=1e-5)
        np.testing.assert_allclose(t.end_board, one.end_board, atol=1e-5)  # two of three are this member
        assert t.end_mass >= 2 / 3 * one.end_mass - 1e-6


def test_the_loss_trains_towards_the_stated_anchors_where_they_are_known():
    """The same output, scored against "between cards 0 and 2" on a lattice: sure of that pair,
    it has a small loss with the anchors stated and a large one without (explain() wants another
    choice); a row without stated anchors (NaN) is scored as explain() says."""
    from cardbot.model.anchor_end import AnchorEndOutput, anchor_end_loss

    cards = torch.tensor([[-2 * P, 0.0], [0.0, P], [2 * P, 0.0]])
    cand = torch.cat([cards, torch.zeros(1, 2)]).T[None]  # (1, xy, 4)
    valid = torch.ones(1, 4, dtype=torch.bool)
    steps = (torch.arange(STEP_BINS) - (STEP_BINS - 1) / 2) * 0.5 * P
    w = torch.full((1, 2, 4), 1e-4)
    w[0, 0, 0] = w[0, 1, 2] = 1.0  # slot 1 on card 0, slot 2 on card 2
    w = w / w.sum(-1, keepdim=True)
    sw = torch.full((1, 2, STEP_BINS), 1e-4)
    sw[0, :, (STEP_BINS - 1) // 2] = 1.0  # no step
    sw = sw / sw.sum(-1, keepdim=True)
    target = torch.zeros(1, 2)
    out = AnchorEndOutput(target, torch.zeros(1), w, sw, cand, valid, torch.zeros(1, 2, 2), torch.zeros(1, 2),
                          torch.ones(1))
    has_end, heat = torch.ones(1, dtype=torch.bool), torch.full((1, 2), 0.5)
    stated = torch.stack([cards[0], cards[2]])[None]
    with_anchors = anchor_end_loss(out, heat, target, has_end, steps, anchors=stated)
    without = anchor_end_loss(out, heat, target, has_end, steps)
    unknown = anchor_end_loss(out, heat, target, has_end, steps, anchors=torch.full((1, 2, 2), float("nan")))
    assert float(with_anchors) < 1.0 < float(without)
    assert float(unknown) == pytest.approx(float(without))



def test_named_blocks_are_the_anchors_a_blocks_end_is_learnt_from():
    """A Blocks end on the lattice is reached by the table's centre plus a step (and by many blocks):
    with `named_anchors` the loss trains towards the block the sentence names, and a row whose
    named blocks reach nothing trains the gate alone."""
    from cardbot.model.anchor_end import AnchorEndOutput, anchor_end_loss, explain, only_named

    cards = torch.tensor([[-0.61, 0.05], [0.0, P], [2 * P + 1e-4, -P]])  # card 2 a hair off the lattice
    cand = torch.cat([cards, torch.zeros(1, 2)]).T[None]  # (1, xy, 4)
    valid = torch.ones(1, 4, dtype=torch.bool)
    steps = (torch.arange(STEP_BINS) - (STEP_BINS - 1) / 2) * 0.5 * P
    centre = (STEP_BINS - 1) // 2
    target = torch.tensor([[P, -P]])  # one pitch left of card 2 ("left of block 2")
    p, q, _, _ = explain(cand, valid, target, steps)
    assert int(p) == int(q) and int(p) in (1, 3)  # without the names an exact choice (card 1, the table) wins
    named = torch.full((1, 3, 2), float("nan"))
    named[0, 2] = cards[2]
    narrowed = only_named(cand, valid, named)
    assert narrowed.tolist() == [[False, False, True, False]]
    p, q, bins, rest = explain(cand, narrowed, target, steps)
    assert (int(p), int(q)) == (2, 2) and bins[0].tolist() == [centre - 2, centre] and float(rest) < 1e-3
    nowhere = torch.full((1, 3, 2), float("nan"))
    nowhere[0, 0] = torch.tensor([0.4, 0.4])  # a point no choice is at: the row keeps every choice
    assert only_named(cand, valid, nowhere).tolist() == valid.tolist()

    w = torch.full((1, 2, 4), 1e-4)
    w[0, :, 2] = 1.0  # both slots sure of card 2
    w = w / w.sum(-1, keepdim=True)
    sw = torch.full((1, 2, STEP_BINS), 1e-4)
    sw[0, 0, centre - 2] = sw[0, 1, centre] = 1.0  # one pitch left
    sw = sw / sw.sum(-1, keepdim=True)
    out = AnchorEndOutput(target, torch.zeros(1), w, sw, cand, valid, torch.zeros(1, 2, 2), torch.zeros(1, 2),
                          torch.ones(1))
    has_end, heat = torch.ones(1, dtype=torch.bool), torch.full((1, 2), 0.5)
    assert float(anchor_end_loss(out, heat, target, has_end, steps, named=named)) < 1.0 < float(
        anchor_end_loss(out, heat, target, has_end, steps))
    off = torch.full((1, 3, 2), float("nan"))
    off[0, 0] = cards[0]  # named, but off the lattice: no step from it reaches the label
    gate_only = float(anchor_end_loss(out, heat, target, has_end, steps, named=off))
    assert gate_only == pytest.approx(float(torch.nn.functional.softplus(torch.zeros(1))), abs=1e-6)


def test_a_blocks_sentence_names_the_blocks_its_numbers_refer_to():
    """The end is read from the other blocks a sentence names; the moved one only when it names no other."""
    from cardbot.training.encode import encode, named_objects
    from cardbot.training.loop import build_vocab

    blocks = tuple(SceneObject((0.1 * k, 0.0), _one_hot(k), 0.15, f"block {k + 1}") for k in range(4))
    start = blocks[2].position_board  # block 3 moves
    said = {"move block 3 to the left of block 1": [True, False, False, False],
            "put box 3 between the 2 and block 4": [False, True, False, True],
            "slide block 3 two spaces up": [False, False, True, False],
            "move block 3 left of 2 blocks": [False, False, True, False]}  # "2 blocks" counts, names none
    examples = [Example(text, blocks, start, (0.0, 0.5)) for text in said]
    assert [named_objects(e) for e in examples] == list(said.values())
    cards = (SceneObject((0.0, 0.0), _one_hot(2), 0.15, "3h"), SceneObject((0.3, 0.0), _one_hot(4), 0.15, "5s"))
    card_line = Example("move the 3 left of the 5", cards, (0.0, 0.0), (0.1, 0.0))
    assert named_objects(card_line) == [False, False]
    ds, _ = encode(examples + [card_line], build_vocab(examples + [card_line], 20), 20)
    assert ds.named.shape == (5, 4) and ds.named[:4].tolist() == list(said.values()) and not ds.named[4].any()
    assert ds.take(torch.tensor([1])).named.tolist() == [said["put box 3 between the 2 and block 4"]]


def test_the_training_loss_reads_named_blocks_only_when_asked():
    """loss_fn with named_anchors scores the anchor end against the named blocks' cells after the
    batch's augmentation; without the flag, as before. On the lattice the two targets differ."""
    from cardbot.model.grid import rasterise
    from cardbot.training.augment import AugmentConfig, Augmenter
    from cardbot.training.encode import encode
    from cardbot.training.loop import build_vocab, loss_fn

    rng = random.Random(3)
    examples = []
    for _ in range(16):  # blocks on the lattice, "left of block k": the table and many blocks reach it exactly
        cells = rng.sample([(i, j) for i in range(-3, 4) for j in range(-3, 4)], 4)
        objs = tuple(SceneObject((i * P, j * P), _one_hot(k), 0.15, f"block {k + 1}") for k, (i, j) in enumerate(cells))
        end = (objs[1].position_board[0] - P, objs[1].position_board[1])
        examples.append(Example("move block 1 to the left of block 2", objs, objs[0].position_board, end))
    cfg = LangUNetConfig(**TINY, end_anchor=True)
    vocab = build_vocab(examples, cfg.n_identities)
    model = LangUNet(LangUNetConfig(**{**cfg.to_dict(), "vocab_size": len(vocab)})).eval()
    ds, _ = encode(examples, vocab, cfg.n_identities)
    batch = Augmenter(vocab, cfg.n_identities, AugmentConfig())(ds, torch.Generator().manual_seed(0))
    x, s, f = rasterise(model.config.grid(), batch.scene)
    with torch.no_grad():
        out = model(batch.tokens, batch.token_mask, x, s, f)
        plain = float(loss_fn(out, batch, model, 1.0))
        named = float(loss_fn(out, batch, model, 1.0, named_anchors=True))
        again = float(loss_fn(out, batch, model, 1.0, named_anchors=False))
    assert plain == again and abs(named - plain) > 1e-3
