"""The Blocks corpus (Bisk et al. 2016) in its published format: gzipped JSON lines of worlds.

Each world has `states` (lists of [x, height, z] per block; block i carries the number i+1)
and `notes` groups (type, start, finish, sentences). The board frame is x = x, y = z: "above
block 8" in the sentences means a larger z (checked on the corpus: the median z step is +1/6).
"""

from __future__ import annotations

import gzip
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

from ..errors import BadInput
from ..language import tokenize
from ..model.grid import SceneObject
from ..paths import PROJECT_ROOT
from . import Example

SPLIT_FILES = {"train": "trainset.json.gz", "dev": "devset.json.gz", "test": "testset.json.gz"}
N_BLOCKS = 20  # the paper keeps worlds whose start state holds all 20 blocks
MAX_TOKENS = 40  # ... and sentences with fewer than 40 tokens


class BlocksDataError(BadInput):
    """A Blocks file is missing or not in the corpus format."""


@dataclass(frozen=True)
class Selection:
    decoration: str = "digit"
    note_type: str = "A0"
    n_blocks: int = N_BLOCKS
    max_tokens: int = MAX_TOKENS  # keep sentences with fewer tokens than this


def default_blocks_dir() -> Path:
    """../shared/data/blocks next to the repository; CARDBOT_BLOCKS_DIR moves it."""
    env = os.environ.get("CARDBOT_BLOCKS_DIR")
    return Path(env) if env else Path(PROJECT_ROOT).parent / "shared" / "data" / "blocks"


def split_path(directory: Path, split: str) -> Path:
    path = Path(directory) / SPLIT_FILES[split]
    if not path.is_file():
        raise BlocksDataError(
            f"{path} not found; pass a folder holding {SPLIT_FILES[split]} "
            "(get it with `cardbot data blocks --download DIR`)")
    return path


def file_hash(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def block_identity(number: int, n_identities: int = N_BLOCKS) -> tuple[float, ...]:
    """One-hot identity channel vector of block `number` (1-based)."""
    return tuple(1.0 if k == number - 1 else 0.0 for k in range(n_identities))


def _read_worlds(path: Path) -> list[dict]:
    try:
        with gzip.open(path, "rt", encoding="utf-8") as f:
            return [json.loads(line) for line in f if line.strip()]
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BlocksDataError(f"{path}: not a gzipped JSON-lines Blocks file ({e})") from None


def _board(block: list) -> tuple[float, float]:
    return float(block[0]), float(block[2])  # [x, height, z] -> board (x, y)


def load_blocks(path: Path, selection: Selection = Selection()) -> list[Example]:
    """Every sentence of the selection as an Example, in file order."""
    path = Path(path)
    if not path.is_file():
        raise BlocksDataError(f"{path} not found; give the path of a Blocks .json.gz file")
    examples: list[Example] = []
    for w, world in enumerate(_read_worlds(path)):
        try:
            if world["decoration"] != selection.decoration:
                continue
            side = float(world["side_length"])
            for g, group in enumerate(world["notes"]):
                if group["type"] != selection.note_type:
                    continue
                before = world["states"][group["start"]]
                after = world["states"][group["finish"]]
                if len(before) != selection.n_blocks:
                    continue
                moved = _moved_block(before, after, path, w, g)
                objects = tuple(
                    SceneObject(_board(b), block_identity(i + 1, selection.n_blocks), side, f"block {i + 1}")
                    for i, b in enumerate(before))
                for s, sentence in enumerate(group["notes"]):
                    if len(tokenize(sentence)) >= selection.max_tokens:
                        continue
                    examples.append(Example(sentence, objects, _board(before[moved]), _board(after[moved]),
                                            f"{path.name}:{w}/{g}/{s}"))
        except (KeyError, IndexError, TypeError, ValueError) as e:
            raise BlocksDataError(f"{path}: world {w} is not in the Blocks format ({type(e).__name__}: {e})") from None
    return examples


def _moved_block(before: list, after: list, path: Path, w: int, g: int) -> int:
    """The one block whose position differs between the two states."""
    moved = [i for i, (a, b) in enumerate(zip(before, after))
             if max(abs(float(p) - float(q)) for p, q in zip(a, b)) > 1e-6]
    if len(moved) != 1 or len(before) != len(after):
        raise BlocksDataError(f"{path}: world {w} group {g} moves {len(moved)} blocks; A0 moves exactly one")
    return moved[0]
