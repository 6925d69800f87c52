"""Rasteriser, Lang-UNet shapes, attention masking, soft-argmax, checkpoints."""


import pytest
import torch

from cardbot.model.checkpoint import WeightsError, load_model, make_checkpoint, read_checkpoint, save_checkpoint
from cardbot.model.grid import Grid, SceneObject, rasterise, scene_tensors
from cardbot.model.lang_unet import LangUNet, LangUNetConfig
from cardbot.language import Vocabulary
from cardbot.errors import CardbotError


def _one_hot(k, n=4):
    return tuple(1.0 if i == k else 0.0 for i in range(n))


def test_grid_centres_and_orientation():
    g = Grid(13, 13, 1 / 6)
    assert torch.allclose(g.centres_x()[[0, 6, 12]], torch.tensor([-1.0, 0.0, 1.0]))
    assert torch.allclose(g.centres_y()[[0, 12]], torch.tensor([1.0, -1.0]))  # row 0 is the top
    row, col = g.cell_of(torch.tensor([[1.0, 1.0], [-1.0, -0.9], [5.0, -5.0]]))
    assert row.tolist() == [0, 11, 12] and col.tolist() == [12, 0, 12]  # far points clamp


def test_rasterise_identity_size_and_offset():
    g = Grid(13, 13, 1 / 6)
    objs = [SceneObject((0.5, 0.5), _one_hot(2), 0.15, "a"), SceneObject((-1 / 6 + 0.04, 0.0), _one_hot(0), 0.3)]
    x, s, f = rasterise(g, scene_tensors([objs], 4))
    assert x.shape == (1, 4, 13, 13) and s.shape == (1, 1, 13, 13) and f.shape == (1, 2, 13, 13)
    assert x[0, 2, 3, 9] == 1 and x.sum() == 2  # (0.5, 0.5): row 6 - 3, col 6 + 3
    assert s[0, 0, 3, 9] == pytest.approx(0.15) and s[0, 0, 6, 5] == pytest.approx(0.3)
    assert f[0, 0, 6, 5] == pytest.approx(0.04 / (1 / 12))  # sub-cell x offset in half-cells
    assert f[0, 1, 6, 5] == pytest.approx(0.0)
    assert f[0, :, 3, 9].abs().max() < 1e-5


def test_rasterise_ignores_padding_objects():
    g = Grid(5, 5, 0.5)
    scenes = [[SceneObject((0, 0), _one_hot(1), 1.0)], [SceneObject((0.5, 0), _one_hot(0), 1.0)] * 3]
    x, s, _ = rasterise(g, scene_tensors(scenes, 4))
    assert x[0].sum() == 1 and s[0].sum() == 1  # the first scene's two padding slots add nothing
    assert x[1, 0, 2, 3] == 3  # objects sharing a cell add up


def test_scene_tensors_checks_identity_length():
    with pytest.raises(ValueError, match="identity channels"):
        scene_tensors([[SceneObject((0, 0), (1.0, 0.0), 1.0, "x")]], 4)


def _inputs(c, b=3, t=7):
    torch.manual_seed(0)
    tokens = torch.randint(2, c.vocab_size, (b, t))
    mask = torch.ones(b, t, dtype=torch.bool)
    mask[1, 4:] = False
    tokens[1, 4:] = 0
    objs = [[SceneObject((torch.rand(1).item() * 2 - 1, torch.rand(1).item() * 2 - 1), _one_hot(k % 20, 20), 0.15)
             for k in range(20)] for _ in range(b)]
    x, s, f = rasterise(c.grid(), scene_tensors(objs, 20))
    return tokens, mask, x, s, f


@pytest.mark.parametrize("flags", [dict(), dict(offset_channels=False, refine="none", full_res_head=False),
                                   dict(refine="learned"), dict(grid_width=25, grid_height=25, grid_cell=1 / 12),
                                   dict(gated_anchor=4, relation_source="lstm"), dict(tta_mirror=True),
                                   dict(second_anchor=True, heads=7), dict(anchor_lines=True),
                                   dict(relation_window=3)])
def test_shapes(flags):
    c = LangUNetConfig(vocab_size=50, channels=8, embed_dim=8, lstm_hidden=8, **flags)
    out = LangUNet(c).eval()(*_inputs(c))
    h, w = c.grid_height, c.grid_width
    assert out.start.shape == out.end.shape == (3, 2)
    assert out.attention.shape == (3, c.heads, 7)
    assert out.heat_start.shape == out.heat_end.shape == (3, h, w)
    assert torch.allclose(out.heat_start.sum((1, 2)), torch.ones(3))
    assert torch.allclose(out.attention.sum(-1), torch.ones(3, c.heads))


def test_attention_is_zero_on_padding_and_padding_changes_nothing():
    c = LangUNetConfig(vocab_size=50, channels=8, embed_dim=8, lstm_hidden=8)
    m = LangUNet(c).eval()
    tokens, mask, x, s, f = _inputs(c)
    out = m(tokens, mask, x, s, f)
    assert (out.attention[1, :, 4:] == 0).all()
    longer = torch.cat([tokens, torch.zeros(3, 5, dtype=torch.long)], 1)
    out2 = m(longer, torch.cat([mask, torch.zeros(3, 5, dtype=torch.bool)], 1), x, s, f)
    assert torch.allclose(out.start, out2.start, atol=1e-5) and torch.allclose(out.end, out2.end, atol=1e-5)


def test_soft_argmax_with_exact_refine_returns_the_object_centre():
    """Force the start map to 60 * U1 with e~1 selecting block 4: the start is block 4's centre."""
    c = LangUNetConfig(vocab_size=50, channels=8, embed_dim=8, lstm_hidden=8, full_res_head=False)
    m = LangUNet(c).eval()
    with torch.no_grad():
        m.select_start.weight.zero_()
        m.select_start.bias.copy_(torch.tensor(_one_hot(4, 20)))
        m.out.weight.zero_()
        m.out.bias.zero_()
        m.out.weight[0, c.channels + 0] = 60.0  # map 0 <- U1
    tokens, mask, x, s, f = _inputs(c)
    out = m(tokens, mask, x, s, f)
    row, col = torch.nonzero(x[0, 4])[0]
    centre = torch.tensor([c.grid().centres_x()[col], c.grid().centres_y()[row]])
    pos = centre + f[0, :, row, col] * c.grid_cell / 2
    assert torch.allclose(out.start[0], pos, atol=1e-4)


def test_checkpoint_round_trip(tmp_path):
    c = LangUNetConfig(vocab_size=5, channels=8, embed_dim=8, lstm_hidden=8)
    m = LangUNet(c).eval()
    vocab = Vocabulary(("<pad>", "<unk>", "move", "block", "6"))
    path = tmp_path / "w.pt"
    save_checkpoint(make_checkpoint(m, vocab, dev_metrics={"start": {"ta": 0.5}}, data={"train_sha256": "ab"}), path)
    raw = torch.load(path, weights_only=True)  # plain types only
    assert raw["grid"]["width"] == 13 and raw["frame"].startswith("board")
    loaded = load_model(path)
    assert loaded.vocab == vocab and loaded.model.config == c
    assert loaded.meta["dev_metrics"]["start"]["ta"] == 0.5
    inputs = _inputs(c, t=4)
    inputs = (inputs[0] % 5,) + inputs[1:]
    assert torch.equal(loaded.model(*inputs).end, m(*inputs).end)


@pytest.mark.parametrize("content", [b"", b"garbage", None])
def test_bad_weights_file_gives_one_line_error(tmp_path, content):
    path = tmp_path / "bad.pt"
    if content is None:
        torch.save({"format": "something-else"}, path)
    else:
        path.write_bytes(content)
    with pytest.raises(WeightsError) as e:
        load_model(path)
    assert isinstance(e.value, CardbotError) and "\n" not in str(e.value) and str(path) in str(e.value)
    with pytest.raises(WeightsError, match="not found"):
        read_checkpoint(tmp_path / "missing.pt")


def test_mismatched_state_dict_is_a_weights_error(tmp_path):
    c = LangUNetConfig(vocab_size=5, channels=8, embed_dim=8, lstm_hidden=8)
    ckpt = make_checkpoint(LangUNet(c), Vocabulary(("<pad>", "<unk>", "a", "b", "c")))
    ckpt["model_config"]["channels"] = 16
    save_checkpoint(ckpt, tmp_path / "w.pt")
    with pytest.raises(WeightsError, match="does not match"):
        load_model(tmp_path / "w.pt")


def test_mirror_averaging_is_mirror_equivariant():
    """With tta_mirror, the prediction for the mirrored scene and sentence is the mirrored prediction."""
    c = LangUNetConfig(vocab_size=50, channels=8, embed_dim=8, lstm_hidden=8, tta_mirror=True)
    m = LangUNet(c).eval()
    swap = torch.arange(50)
    swap[[10, 11]] = torch.tensor([11, 10])  # "left" <-> "right"
    m.swap_x.copy_(swap)
    tokens, mask, x, s, f = _inputs(c)
    out = m(tokens, mask, x, s, f)
    ff = f.flip(-1).clone()
    ff[:, 0] = -ff[:, 0]
    mirrored = m(swap[tokens], mask, x.flip(-1), s.flip(-1), ff)
    flip = torch.tensor([-1.0, 1.0])
    assert torch.allclose(mirrored.start, out.start * flip, atol=1e-4)
    assert torch.allclose(mirrored.end, out.end * flip, atol=1e-4)


def test_ensemble_checkpoint_round_trip_and_mean(tmp_path):
    from cardbot.model.checkpoint import ensemble_checkpoint
    from cardbot.model.lang_unet import LangUNetEnsemble

    c = LangUNetConfig(vocab_size=5, channels=8, embed_dim=8, lstm_hidden=8, decode="softargmax")
    vocab = Vocabulary(("<pad>", "<unk>", "move", "block", "6"))
    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        paths.append(tmp_path / f"m{seed}.pt")
        save_checkpoint(make_checkpoint(LangUNet(c).eval(), vocab), paths[-1])
    save_checkpoint(ensemble_checkpoint(paths, decode="argmax"), tmp_path / "e.pt")
    loaded = load_model(tmp_path / "e.pt")
    assert isinstance(loaded.model, LangUNetEnsemble) and loaded.model.config.decode == "argmax"
    inputs = _inputs(c, t=4)
    inputs = (inputs[0] % 5,) + inputs[1:]
    out = loaded.model(*inputs)
    singles = [load_model(p).model(*inputs) for p in paths]
    mean = sum(torch.log_softmax(o.logits.flatten(2), -1) for o in singles) / 2  # (B, 2, HW)
    assert torch.allclose(out.heat_end.flatten(1), torch.softmax(mean[:, 1], -1), atol=1e-5)
    other = LangUNetConfig(vocab_size=5, channels=16, embed_dim=8, lstm_hidden=8)
    save_checkpoint(make_checkpoint(LangUNet(other), vocab), tmp_path / "o.pt")
    with pytest.raises(WeightsError, match="another architecture"):
        ensemble_checkpoint([paths[0], tmp_path / "o.pt"])
    # a file written before a config field existed is the same architecture as one with its default
    old = torch.load(paths[1], weights_only=False)
    del old["model_config"]["start_relation"]
    torch.save(old, tmp_path / "old.pt")
    assert ensemble_checkpoint([paths[0], tmp_path / "old.pt"])["members"] == 2


def test_second_anchor_head_selects_a_third_object_map():
    """With second_anchor, head 3's embedding picks an object (U3) that reaches the end map; the
    relation heads are the ones after it, and a config with too few heads is refused."""
    c = LangUNetConfig(vocab_size=50, channels=8, embed_dim=8, lstm_hidden=8, second_anchor=True, heads=5)
    assert c.n_relation_heads == 2
    m = LangUNet(c).eval()
    inputs = _inputs(c)
    before = m(*inputs).logits
    with torch.no_grad():
        m.select_anchor2.weight.mul_(5.0)
    assert not torch.allclose(m(*inputs).logits, before)
    assert m.gate.out_features == 2 * c.gated_anchor  # K gated channels per anchor
    with pytest.raises(ValueError, match="attention heads"):
        LangUNet(LangUNetConfig(vocab_size=50, channels=8, embed_dim=8, lstm_hidden=8, second_anchor=True, heads=4))


def test_anchor_lines_spread_each_anchor_maps_row_and_column_maxima():
    """With anchor_lines, V's last local channels are U2's (and U3's) maximum along each row, spread
    over that row, and along each column, spread down that column."""
    c = LangUNetConfig(vocab_size=50, channels=8, embed_dim=8, lstm_hidden=8, anchor_lines=True,
                       second_anchor=True, heads=7)
    m = LangUNet(c).eval()
    seen = {}
    m.unet.register_forward_pre_hook(lambda mod, args: seen.update(v=args[0]))
    tokens, mask, x, s, f = _inputs(c)
    m(tokens, mask, x, s, f)
    v = seen["v"]  # (B, local channels, H, W)
    u2, u3 = v[:, 1], v[:, 3 + 2 + c.gated_anchor]  # U1, U2, S, F (2), gated U2, then U3
    lines = v[:, -4:]
    assert torch.equal(lines[:, 0], u2.amax(-1, keepdim=True).expand_as(u2))
    assert torch.equal(lines[:, 1], u2.amax(-2, keepdim=True).expand_as(u2))
    assert torch.equal(lines[:, 2], u3.amax(-1, keepdim=True).expand_as(u3))
    assert torch.equal(lines[:, 3], u3.amax(-2, keepdim=True).expand_as(u3))
    assert not torch.equal(lines[:, 0], lines[:, 1])


def test_relation_window_scores_relation_heads_from_the_words_not_their_order():
    """With relation_window=1 a relation head's weight on a word depends on that word alone: shuffling
    the sentence shuffles those heads' attention the same way, while the selection heads (scored
    from the BiLSTM) change."""
    c = LangUNetConfig(vocab_size=50, channels=8, embed_dim=8, lstm_hidden=8, relation_window=1)
    m = LangUNet(c).eval()
    tokens, mask, x, s, f = _inputs(c)
    tokens, mask = tokens[:1], mask[:1]
    perm = torch.tensor([3, 0, 6, 1, 5, 2, 4])
    a = m(tokens, mask, x[:1], s[:1], f[:1]).attention[0]  # (heads, T)
    b = m(tokens[:, perm], mask, x[:1], s[:1], f[:1]).attention[0]
    first = c.heads - c.n_relation_heads
    assert torch.allclose(a[first:, perm], b[first:], atol=1e-6)
    assert not torch.allclose(a[:first, perm], b[:first], atol=1e-4)
    with pytest.raises(ValueError, match="relation_window"):
        LangUNet(LangUNetConfig(vocab_size=50, channels=8, embed_dim=8, lstm_hidden=8, relation_window=2))


@pytest.mark.parametrize("flags", [dict(), dict(second_anchor=True, heads=7, anchor_lines=True),
                                   dict(offset_channels=False, gated_anchor=0, full_res_head=False, refine="none"),
                                   dict(refine="learned", end_offset=True, relation_source="lstm", depth=3),
                                   dict(grid_width=11, grid_height=9, relation_window=3)])
def test_ensemble_members_in_one_grouped_pass_match_them_one_by_one(flags):
    """An ensemble in eval mode runs its members side by side (model/stacked.py): the same maps, points
    and attention as the members run one after another (the path training-mode ensembles take)."""
    from cardbot.model import stacked
    from cardbot.model.lang_unet import LangUNetEnsemble

    torch.manual_seed(3)
    c = LangUNetConfig(vocab_size=50, channels=8, embed_dim=8, lstm_hidden=8, **flags)
    ens = LangUNetEnsemble(c, 3).eval()
    with torch.no_grad():  # larger weights than the initialisation, so every path matters
        for p in ens.parameters():
            p.mul_(2.0)
    inputs = _inputs(c)
    assert stacked.supports(c)
    assert not stacked.supports(LangUNetConfig(**{**c.to_dict(), "tta_mirror": True}))  # left to the members
    got = ens(*inputs)
    one_by_one = LangUNetEnsemble(c, 3)
    one_by_one.load_state_dict(ens.state_dict())
    one_by_one.members.eval()  # members in eval mode, the ensemble itself not: the loop over members
    ref = one_by_one(*inputs)
    for a, b in zip(got, ref):
        if a is not None:
            assert torch.allclose(a, b, atol=1e-5)
    tokens, mask, *scene = inputs  # no padding: the encoders too run as one (model/stacked_encoder.py)
    full = torch.where(mask, tokens, 5), torch.ones_like(mask)
    for a, b in zip(ens(*full, *scene), one_by_one(*full, *scene)):
        if a is not None:
            assert torch.allclose(a, b, atol=1e-5)
    with torch.no_grad():  # weights changed in place: stacked again, not the stale copy
        ens.members[1].out.bias.add_(1.0)
        one_by_one.members[1].out.bias.add_(1.0)
    assert torch.allclose(ens(*inputs).heat_end, one_by_one(*inputs).heat_end, atol=1e-5)


def test_card_model_ensemble_side_by_side_gives_each_members_own_output():
    """The card model's ensemble (start relation, anchor end with named anchors and the moved card):
    the U-Nets and encoders run as one grouped pass, each member's heads on its share of it, the
    scene's card features made once; every member's output equals that member run alone, with and
    without padding (the encoders as one only without)."""
    from cardbot.model import stacked
    from cardbot.model.lang_unet import LangUNetEnsemble

    torch.manual_seed(4)
    flags = dict(second_anchor=True, heads=7, anchor_lines=True, end_anchor=True, anchor_named=True,
                 anchor_self=True, start_relation=True, end_offset=True, n_identities=20)
    c = LangUNetConfig(vocab_size=50, channels=8, embed_dim=8, lstm_hidden=8, **flags)
    assert stacked.supports(c, heads=True) and not stacked.supports(c)
    assert not stacked.supports(LangUNetConfig(**{**c.to_dict(), "tta_mirror": True}), heads=True)
    ens = LangUNetEnsemble(c, 3).eval()
    with torch.no_grad():  # every weight random, the heads' zero-initialised ones too, so every path counts
        for p in ens.parameters():
            p.normal_(0.0, 0.2)
    tokens, mask, *scene = _inputs(c)
    full = torch.where(mask, tokens, 5), torch.ones_like(mask)
    for inputs in ((tokens, mask, *scene), (*full, *scene)):
        got = ens.member_outputs(*inputs)
        ref = ens.member_outputs(*inputs, side_by_side=False)
        for g, r in zip(got, ref):
            assert torch.allclose(g.raw, r.raw, rtol=1e-4, atol=1e-4) and torch.allclose(g.end, r.end, atol=1e-5)
            for a, b in zip(g.anchor, r.anchor):
                assert torch.allclose(a.float(), b.float(), rtol=1e-4, atol=1e-5)
        assert not torch.allclose(got[0].raw, got[1].raw)  # members differ: each got its own share
    out = ens(*inputs)
    assert out.start.shape == out.end.shape == (3, 2) and out.anchor.gate_logit.shape == (3,)
