"""Lang-FCNet (the object-list baseline): what its list reading guarantees, and that it learns to
find the named block and place beside the anchor in scenes it never saw."""

from __future__ import annotations

import random

import pytest
import torch

from cardbot.data import Example
from cardbot.errors import BadInput
from cardbot.evaluate import point_metrics
from cardbot.model.baselines import STEP_BOARD
from cardbot.model.baselines.data import build_vocab, encode, spec_for
from cardbot.model.baselines.pipelined import LangFCNet
from cardbot.model.grid import SceneObject

WATCHDOG_S = 240

# direction word -> (dx, dy) in card pitches (board axes: x right, y up)
DIRECTIONS = {"left": (-1, 0), "right": (1, 0), "above": (0, 1), "below": (0, -1)}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def random_scenes(n: int, seed: int, n_blocks: int = 8) -> list[Example]:
    """Blocks-like scenes: n_blocks numbered blocks (of 20 kinds) at random places, listed in a
    random order; "move block a <direction> block b": start at a, end one pitch from b."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        kinds = rng.sample(range(20), n_blocks)
        objs = tuple(SceneObject((rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8)),
                                 tuple(float(j == k) for j in range(20)), 0.1524, f"block {k + 1}") for k in kinds)
        a, b = rng.sample(range(n_blocks), 2)
        word = rng.choice(list(DIRECTIONS))
        dx, dy = DIRECTIONS[word]
        bx, by = objs[b].position_board
        end = (bx + dx * STEP_BOARD, by + dy * STEP_BOARD)
        out.append(Example(f"move block {kinds[a] + 1} {word} block {kinds[b] + 1}", objs,
                           objs[a].position_board, end, f"toy:{i}"))
    return out


@pytest.fixture(scope="module")
def toy():
    train_ex, test_ex = random_scenes(1500, seed=1), random_scenes(300, seed=2)
    vocab = build_vocab(train_ex)
    spec = spec_for("blocks", vocab)
    return spec, encode(train_ex, vocab, 20)[0], encode(test_ex, vocab, 20)[0]


def test_padding_and_list_order_change_nothing(toy):
    spec, _, data = toy
    torch.manual_seed(0)
    model = LangFCNet(spec).eval()
    batch = data.take(torch.arange(16))
    with torch.no_grad():
        ref = model(batch)
        perm = torch.randperm(batch.positions.shape[1])
        shuffled = type(batch)(**{**batch.__dict__, "positions": batch.positions[:, perm],
                                  "identities": batch.identities[:, perm], "sizes": batch.sizes[:, perm],
                                  "obj_mask": batch.obj_mask[:, perm]})
        padded = type(batch)(**{**batch.__dict__,  # two padding entries with junk in them
                                "positions": torch.cat([batch.positions, torch.full((16, 2, 2), 0.7)], 1),
                                "identities": torch.cat([batch.identities, torch.ones(16, 2, 20)], 1),
                                "sizes": torch.cat([batch.sizes, torch.ones(16, 2)], 1),
                                "obj_mask": torch.cat([batch.obj_mask, torch.zeros(16, 2, dtype=torch.bool)], 1)})
        for other in (model(shuffled), model(padded)):
            assert torch.allclose(other.start, ref.start, atol=1e-5)
            assert torch.allclose(other.end, ref.end, atol=1e-5)
    prob = ref.aux["objects"]  # (B, N, 2)
    assert torch.allclose(prob.sum(1), torch.ones(16, 2))
    start = torch.einsum("bn,bnc->bc", prob[..., 0], batch.positions)  # (B, 2)
    assert torch.allclose(start, ref.start, atol=1e-6)  # the start is read off the list, not regressed


def test_it_learns_to_pick_and_place_in_unseen_scenes(toy):
    """With the paper's MAE loss and Adam, a few hundred steps: the named block is found and the
    end lands one pitch beside the anchor in held-out scenes (random positions, random list order)."""
    spec, train, test = toy
    torch.manual_seed(0)
    model = LangFCNet(spec)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(500):
        batch = train.take(torch.randint(len(train), (64,), generator=gen))
        loss = model.loss(model(batch), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        out = model(test)
    start, end = point_metrics(out.start, test.start), point_metrics(out.end, test.end)
    assert start.ta > 0.9, f"start TA {start.ta:.2%}"
    assert end.ta > 0.5, f"end TA {end.ta:.2%}"


def test_a_scene_it_cannot_read_is_refused(toy):
    spec, _, data = toy
    model = LangFCNet(spec).eval()
    batch = data.take(torch.arange(2))
    too_many = type(batch)(**{**batch.__dict__, "positions": torch.zeros(2, 21, 2),
                              "identities": torch.zeros(2, 21, 20), "sizes": torch.zeros(2, 21),
                              "obj_mask": torch.ones(2, 21, dtype=torch.bool)})
    with pytest.raises(BadInput, match="sized for at most 20"):
        model(too_many)
    empty = type(batch)(**{**batch.__dict__, "obj_mask": torch.zeros_like(batch.obj_mask)})
    with pytest.raises(BadInput, match="no objects"):
        model(empty)
