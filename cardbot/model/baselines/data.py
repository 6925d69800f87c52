"""Datasets for the baselines: the synthetic scenes and the Blocks corpus as Examples, and
Examples -> one padded Batch (tokens, object list, labels, the NoGround models' labels).

Splits: synthetic train / dev / test (files of `cardbot data synthetic`). Blocks: its train file
less every 10th world ("val", for choosing the best epoch), dev, and test where a copy exists;
the project keeps the Blocks test file away from development, so the table reports Blocks dev.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import torch

from ...data import Example
from ...errors import BadInput
from ...language import Vocabulary, tokenize
from ..grid import SceneObject
from .common import OFFSETS, STEP_BOARD, Batch, ModelSpec


@dataclass(frozen=True)
class DatasetInfo:
    n_identities: int
    max_objects: int
    predicts_end: bool
    shape: str  # how the renderer draws an object
    splits: tuple[str, ...]


DATASETS = {"synthetic": DatasetInfo(12, 24, False, "disc", ("train", "dev", "test")),
            "blocks": DatasetInfo(20, 20, True, "square", ("train", "val", "dev", "test"))}


def dataset_info(name: str) -> DatasetInfo:
    if name not in DATASETS:
        raise BadInput(f"unknown dataset {name!r}; use one of {', '.join(DATASETS)}")
    return DATASETS[name]


def synthetic_examples(records) -> list[Example]:
    """The records as Examples, each scene's objects in a shuffled order (seeded by the record's
    index): the generator writes the answer first among the objects of its kind in about half of
    the scenes, which a model that reads the list in order (the NoGround decoders take the first
    object of the kind they name; Lang-FCNet) would otherwise learn instead of the instruction."""
    import numpy as np

    from ...data.synthetic_templates import KINDS

    out = []
    for k, r in enumerate(records):
        order = np.random.default_rng([k, 0x5CE4E]).permutation(len(r.objects))
        objs = tuple(SceneObject(o.position_board, tuple(1.0 if o.kind == kind else 0.0 for kind in KINDS),
                                 o.size, o.kind) for o in (r.objects[i] for i in order))
        out.append(Example(r.instruction, objs, r.start_board, None, f"{r.template}:{k}"))
    return out


def load_split(dataset: str, directory: Path, split: str) -> list[Example]:
    info = dataset_info(dataset)
    if split not in info.splits:
        raise BadInput(f"{dataset} has no split {split!r}; use one of {', '.join(info.splits)}")
    directory = Path(directory)
    if dataset == "synthetic":
        from ...data.synthetic import read_synthetic

        return synthetic_examples(read_synthetic(directory / f"{split}.jsonl"))
    from ...data.blocks import split_path

    if split in ("train", "val"):
        examples = _blocks(split_path(directory, "train"))
        world = lambda e: int(e.source.split(":")[1].split("/")[0])  # noqa: E731  "trainset.json.gz:W/G/S"
        return [e for e in examples if (world(e) % 10 == 0) == (split == "val")]
    return _blocks(split_path(directory, split))


_BLOCKS_CACHE: dict[tuple[str, float], list[Example]] = {}


def _blocks(path: Path) -> list[Example]:
    """load_blocks, read once per file (train and val are both cut from the train file)."""
    from ...data.blocks import load_blocks

    key = (str(path), path.stat().st_mtime)
    if key not in _BLOCKS_CACHE:
        _BLOCKS_CACHE[key] = load_blocks(path)
    return _BLOCKS_CACHE[key]


def build_vocab(examples: Sequence[Example]) -> Vocabulary:
    return Vocabulary.build([t.text for t in tokenize(e.instruction)] for e in examples)


def spec_for(dataset: str, vocab: Vocabulary) -> ModelSpec:
    info = dataset_info(dataset)
    return ModelSpec(vocab_size=len(vocab), n_identities=info.n_identities, max_objects=info.max_objects,
                     predicts_end=info.predicts_end, shape=info.shape)


def noground_labels(positions: torch.Tensor, mask: torch.Tensor, start: torch.Tensor, end: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(start object, anchor object, offset) per example: the object nearest start; the
    (anchor, offset) whose anchor + offset x 0.166 lands nearest end (the moved object excluded)."""
    d_start = ((positions - start[:, None]) ** 2).sum(-1).masked_fill(~mask, float("inf"))  # (B, N)
    start_obj = d_start.argmin(1)  # (B,)
    offsets = torch.tensor(OFFSETS, dtype=positions.dtype) * STEP_BOARD  # (8, 2)
    cand = positions[:, :, None] + offsets[None, None]  # (B, N, 8, 2)
    d_end = ((cand - end[:, None, None]) ** 2).sum(-1)  # (B, N, 8)
    blocked = ~mask.clone()
    blocked[torch.arange(len(start)), start_obj] = True
    d_end = d_end.masked_fill(blocked[..., None], float("inf")).flatten(1)  # (B, N * 8)
    best = d_end.argmin(1)  # (B,)
    return start_obj, best // len(OFFSETS), best % len(OFFSETS)


def encode(examples: Sequence[Example], vocab: Vocabulary, n_identities: int) -> tuple[Batch, list[str]]:
    """All examples as one Batch, and the words the vocabulary did not know."""
    if not examples:
        raise BadInput("no examples to encode; the data file selected nothing")
    toks = [[t.text for t in tokenize(e.instruction)] for e in examples]
    t_max = max(1, max(len(t) for t in toks))
    n_max = max(len(e.objects) for e in examples)
    b = len(examples)
    tokens = torch.zeros(b, t_max, dtype=torch.long)
    unknown: list[str] = []
    positions, identities = torch.zeros(b, n_max, 2), torch.zeros(b, n_max, n_identities)
    sizes, obj_mask = torch.zeros(b, n_max), torch.zeros(b, n_max, dtype=torch.bool)
    for i, (e, words) in enumerate(zip(examples, toks)):
        ids, unk = vocab.encode(words)
        unknown += unk
        tokens[i, :len(ids)] = torch.tensor(ids, dtype=torch.long)
        for j, o in enumerate(e.objects):
            if len(o.identity) != n_identities:
                raise BadInput(f"{e.source}: object {o.label} has {len(o.identity)} identity channels, not {n_identities}")
            positions[i, j] = torch.tensor(o.position_board)
            identities[i, j] = torch.tensor(o.identity)
            sizes[i, j], obj_mask[i, j] = o.size, True
    mask = tokens != 0
    mask[:, 0] = True  # an empty sentence still has one token to read
    tokens[:, 0] = torch.where(tokens[:, 0] == 0, torch.ones_like(tokens[:, 0]), tokens[:, 0])
    start = torch.tensor([e.start_board for e in examples], dtype=torch.float32)  # (B, 2)
    has_end = torch.tensor([e.end_board is not None for e in examples])  # (B,)
    end = torch.tensor([e.end_board or (0.0, 0.0) for e in examples], dtype=torch.float32)  # (B, 2)
    start_obj, anchor_obj, offset = noground_labels(positions, obj_mask, start, end)
    return Batch(tokens, mask, positions, identities, sizes, obj_mask, start, end, has_end,
                 start_obj, anchor_obj, offset), unknown
