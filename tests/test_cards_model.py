"""The card-language model: the card identity channels, how the assistant maps cards to them,
augmentation that spares generated scenes and suit channels, and a tiny joint run that learns."""

import pytest
import torch

from cardbot.cards import ALL_CODES, UNKNOWN
from cardbot.interpret import InterpretRefusal, adapt_instruction, identity_encoding
from cardbot.language import Vocabulary
from cardbot.model import card_identity as ci
from cardbot.model.grid import SceneTensors
from cardbot.model.lang_unet import LangUNet, LangUNetConfig
from cardbot.training.augment import AugmentConfig, Augmenter
from cardbot.training.encode import EncodedSet, encode_tokens


def test_card_vector_sets_number_suit_and_colour():
    v = ci.card_vector("7h")
    assert len(v) == ci.N_IDENTITIES == 26
    assert [k for k, x in enumerate(v) if x] == [6, ci.SUIT_BASE + 2, ci.COLOUR_BASE + ci.RED]
    v = ci.card_vector("Ks")
    assert [k for k, x in enumerate(v) if x] == [12, ci.SUIT_BASE + 3, ci.COLOUR_BASE + ci.BLACK]
    assert [k for k, x in enumerate(ci.card_vector("Ad")) if x] == [0, ci.SUIT_BASE + 1, ci.COLOUR_BASE + ci.RED]
    assert sum(ci.card_vector(UNKNOWN)) == 0  # unreadable: only an obstacle
    assert len({ci.card_vector(c) for c in ALL_CODES}) == 52  # every card its own vector
    assert len(ci.channel_names()) == 26


def test_blocks_get_only_their_number_channel():
    assert [k for k, x in enumerate(ci.block_vector(20)) if x] == [19]
    assert ci.block_vector(7)[:20] == ci.card_vector("7c")[:20]  # block 7 and a 7 share the number
    one_hot = tuple(1.0 if k == 4 else 0.0 for k in range(20))
    assert ci.widen_block_identity(one_hot) == ci.block_vector(5)
    with pytest.raises(ValueError):
        ci.block_vector(21)
    with pytest.raises(ValueError):
        ci.widen_block_identity((1.0,) * 26)


def _select(scene: list[str], channels: list[int]) -> str:
    """The card a linear selection (paper eq. 2, weight 1 on `channels`) scores highest; '' on a tie."""
    w = torch.zeros(ci.N_IDENTITIES)
    w[channels] = 1.0
    scores = {c: float(torch.tensor(ci.card_vector(c)) @ w) for c in scene}
    best = max(scores.values())
    winners = [c for c, s in scores.items() if s == best]
    return winners[0] if len(winners) == 1 else ""


def test_every_way_of_naming_a_card_is_one_linear_selection():
    scene = ["7h", "7c", "3h", "Qs", "Qd"]
    assert _select(scene, [6, ci.SUIT_BASE + 2]) == "7h"  # the 7 of hearts
    assert _select(scene, [11, ci.COLOUR_BASE + ci.RED]) == "Qd"  # the red queen
    assert _select(scene, [2]) == "3h"  # the 3
    assert _select(scene, [ci.SUIT_BASE + 3]) == "Qs"  # the only spade
    assert _select(scene, [6]) == ""  # "the 7" is ambiguous here: two cards tie


def test_assistant_encoding_for_a_card_model():
    enc = identity_encoding({"identity_encoding": ci.NAME}, 26)
    assert not enc.rank_only
    assert enc.vector("9d") == ci.card_vector("9d")
    assert enc.vector(UNKNOWN) == (0.0,) * 26
    vocab = Vocabulary(("<pad>", "<unk>", "block", "1", "13"))
    text = "move the king left of card 7"
    assert adapt_instruction(text, enc, vocab) == text  # a card model reads card words as typed
    blocks = identity_encoding({}, 20)
    assert adapt_instruction(text, blocks, vocab) == "move the 13 left of block 7"  # a Blocks model does not
    with pytest.raises(InterpretRefusal, match="26"):
        identity_encoding({"identity_encoding": ci.NAME}, 20)


def _batch(augmentable: list[bool]) -> tuple[EncodedSet, Vocabulary]:
    vocab = Vocabulary(("<pad>", "<unk>", "move", "card", "left", "right", "of", *[str(k) for k in range(1, 21)]))
    texts = ["move card 3 left of card 5"] * len(augmentable)
    tokens, mask, refs, _ = encode_tokens(texts, vocab)
    codes = ["3h", "5s", "Kd"]
    ident = torch.tensor([[ci.card_vector(c) for c in codes]] * len(augmentable))  # (B, 3, 26)
    pos = torch.tensor([[[0.0, 0.0], [0.5, 0.0], [-0.5, 1 / 6]]] * len(augmentable))  # (B, 3, 2)
    scene = SceneTensors(pos, ident, torch.full((len(augmentable), 3), 0.15), torch.ones(len(augmentable), 3, dtype=torch.bool))
    n = len(augmentable)
    batch = EncodedSet(tokens, mask, refs, scene, pos[:, 0].clone(), torch.tensor([[1 / 3, 0.0]] * n),
                       torch.ones(n, dtype=torch.bool), torch.tensor(augmentable))
    return batch, vocab


def test_augmenter_keeps_suits_and_spares_generated_scenes():
    batch, vocab = _batch([True] * 32 + [False] * 32)
    aug = Augmenter(vocab, 26, AugmentConfig(), n_numbers=20)
    out = aug(batch, torch.Generator().manual_seed(3))
    # suit and colour channels never move
    assert torch.equal(out.scene.identities[..., 20:], batch.scene.identities[..., 20:])
    # augmentable rows: the number named in the text follows its card's number channel
    changed = 0
    for i in range(32):
        words = [vocab.words[t] for t in out.tokens[i] if t]
        n_start = int(words[2])
        ch = out.scene.identities[i, 0, :20].argmax().item() + 1
        assert ch == n_start  # card 3 (the 3h) renumbered together with its token
        changed += n_start != 3 or not torch.equal(out.scene.positions[i], batch.scene.positions[i])
    assert changed > 20
    # generated rows: untouched
    for field in ("tokens", "start", "end"):
        assert torch.equal(getattr(out, field)[32:], getattr(batch, field)[32:])
    assert torch.equal(out.scene.positions[32:], batch.scene.positions[32:])
    assert torch.equal(out.scene.identities[32:], batch.scene.identities[32:])


def test_end_offset_moves_end_points_within_their_cell():
    cfg = LangUNetConfig(vocab_size=10, n_identities=26, channels=8, embed_dim=16, lstm_hidden=16, end_offset=True)
    m = LangUNet(cfg).eval()
    tokens = torch.tensor([[2, 3, 4]])
    x, s, f = torch.zeros(1, 26, 13, 13), torch.zeros(1, 1, 13, 13), torch.zeros(1, 2, 13, 13)
    out = m(tokens, tokens > 0, x, s, f)
    centres = m.centres  # (2, H, W)
    delta = out.end_coords[0] - centres  # (2, H, W)
    assert delta.abs().max() <= cfg.grid_cell / 2 + 1e-6
    assert delta.abs().max() > 0  # learned: not the cell centre
    assert out.end_coords.shape == (1, 2, 13, 13)
    # the end point decoded is the end-coordinate of the peak cell
    peak = out.heat_end[0].flatten().argmax()
    assert torch.allclose(out.end[0], out.end_coords[0].flatten(1)[:, peak])


@pytest.mark.slow
def test_tiny_joint_run_learns_cards(tmp_path):
    """Generated card scenes + tiny Blocks files, a small net, a few epochs: the start card is
    found far above chance and the loss falls."""
    from test_train import make_files

    from cardbot.data.cards_corpus import make_records
    from cardbot.data.scenes import write_scenes
    from cardbot.training.cards_data import blocks_as_card_examples, card_examples, joint_train_set
    from cardbot.training.loop import TrainConfig, train

    write_scenes(tmp_path / "train.jsonl", make_records(1200, 0, "train"))
    write_scenes(tmp_path / "dev.jsonl", make_records(150, 1, "dev"))
    train_file, dev_file = make_files(tmp_path, n_train=2, n_dev=1)
    cards, dev = card_examples(tmp_path / "train.jsonl"), card_examples(tmp_path / "dev.jsonl")
    examples, flags = joint_train_set(cards, blocks_as_card_examples(train_file), 1)
    cfg = TrainConfig(epochs=6, batch_size=32, lr=5e-3, warmup_epochs=0.2, seed=0, vocab_min_count=2,
                      model=dict(channels=16, embed_dim=32, lstm_hidden=32, n_identities=26, end_offset=True))
    r = train(examples, dev, tmp_path / "m.pt", cfg, progress=False, augmentable=flags,
              extra_dev={"blocks": blocks_as_card_examples(dev_file)}, n_numbers=20,
              checkpoint_meta={"identity_encoding": ci.NAME})
    losses = [h["loss"] for h in r["history"]]
    assert losses[-1] < 0.6 * losses[0]
    chance = sum(1 / len(e.objects) for e in dev) / len(dev)
    best = max(h["dev"]["start"]["ta"] for h in r["history"])
    assert best > chance + 0.25, (best, chance)
    ck = torch.load(tmp_path / "m.pt", weights_only=True)
    assert ck["identity_encoding"] == ci.NAME and ck["model_config"]["n_identities"] == 26
    assert "blocks" in ck["extra_dev_metrics"]

