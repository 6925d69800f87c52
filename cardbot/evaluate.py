"""The paper's metrics (Section V-B) and batched prediction over a set of examples.

MSE: mean squared Euclidean distance (board units^2). TA: share with |dx| < tol and |dy| < tol
(tol = 0.05). mean_blocks: mean Euclidean distance in block lengths (/ 0.1524), as Bisk et al.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from .data import Example
from .language import Vocabulary
from .model.grid import rasterise
from .model.lang_unet import LangUNet

TOLERANCE = 0.05  # board units, in x and in y
BLOCK_LENGTH = 0.1524  # board units


@dataclass(frozen=True)
class PointMetrics:
    mse: float
    ta: float  # fraction in [0, 1]
    mean_blocks: float

    def to_dict(self) -> dict:
        return {"mse": self.mse, "ta": self.ta, "mean_blocks": self.mean_blocks}


def point_metrics(pred: torch.Tensor, gold: torch.Tensor, tol: float = TOLERANCE) -> PointMetrics:
    """pred, gold (N, 2) board units; N may be 0 (metrics are then NaN)."""
    if pred.shape != gold.shape or pred.ndim != 2 or pred.shape[-1] != 2:
        raise ValueError(f"pred {tuple(pred.shape)} and gold {tuple(gold.shape)} must both be (N, 2)")
    if pred.shape[0] == 0:
        nan = float("nan")
        return PointMetrics(nan, nan, nan)
    d = (pred.double() - gold.double())  # (N, 2)
    dist2 = (d ** 2).sum(1)  # (N,)
    ok = (d.abs() < tol).all(1)  # (N,)
    return PointMetrics(float(dist2.mean()), float(ok.double().mean()), float(dist2.sqrt().mean() / BLOCK_LENGTH))


@torch.no_grad()
def predict_encoded(model: LangUNet, data, batch_size: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
    """Start and end (N, 2) for an EncodedSet (cardbot.training.encode), in order."""
    was_training = model.training
    model.eval()
    grid = model.config.grid()
    device = next(model.parameters()).device
    starts, ends = [], []
    for i in range(0, len(data), batch_size):
        b = data.take(torch.arange(i, min(i + batch_size, len(data))))
        x, s, f = rasterise(grid, b.scene)
        out = model(b.tokens.to(device), b.token_mask.to(device), x.to(device), s.to(device), f.to(device))
        starts.append(out.start.cpu())
        ends.append(out.end.cpu())
    model.train(was_training)
    return torch.cat(starts), torch.cat(ends)


def _metrics(data, start: torch.Tensor, end: torch.Tensor) -> dict:
    has_end = data.has_end
    return {"n": len(data), "start": point_metrics(start, data.start).to_dict(),
            "end": point_metrics(end[has_end], data.end[has_end]).to_dict()}


def evaluate_encoded(model: LangUNet, data) -> dict:
    return _metrics(data, *predict_encoded(model, data))


def score_lines(model: LangUNet, vocab: Vocabulary, examples: Sequence[Example], tolerance: float = TOLERANCE,
                repair: bool = True) -> tuple[dict, list[str], tuple[list[bool], list[bool], list[bool]]]:
    """One prediction pass: the metrics dict {"n", "start": {...}, "end": {...}}, the words the
    vocabulary lacked, and per example (start within tolerance, end within tolerance, has an end).
    `repair`: read typos as `say` does (language/spelling.py); False reads them as <unk>."""
    from .training.encode import encode

    data, unknown = encode(examples, vocab, model.config.n_identities, repair=repair)
    start, end = predict_encoded(model, data)
    ok_start = ((start - data.start).abs() < tolerance).all(1).tolist()  # (N,)
    ok_end = ((end - data.end).abs() < tolerance).all(1).tolist()
    return _metrics(data, start, end), unknown, (ok_start, ok_end, data.has_end.tolist())


def evaluate_examples(model: LangUNet, vocab: Vocabulary, examples: Sequence[Example],
                      repair: bool = True) -> tuple[dict, list[str]]:
    """Metrics dict {"n", "start": {...}, "end": {...}} and the words the vocabulary lacked."""
    metrics, unknown, _ = score_lines(model, vocab, examples, repair=repair)
    return metrics, unknown


def correct_lines(model: LangUNet, vocab: Vocabulary, examples: Sequence[Example], tolerance: float = TOLERANCE,
                  repair: bool = True) -> tuple[list[bool], list[bool], list[bool]]:
    """Per example: (start within tolerance, end within tolerance, has an end)."""
    return score_lines(model, vocab, examples, tolerance, repair)[2]


def ta_by_group(model: LangUNet, vocab: Vocabulary, examples: Sequence[Example], start_groups: Sequence[str],
                end_groups: Sequence[str], tolerance: float = TOLERANCE) -> tuple[dict, dict]:
    """TA per group: ({start group: (n, right)}, {end group: (n, right)}), one group name per
    example for its start and one for its end (examples without an end are not counted there)."""
    ok_start, ok_end, has_end = correct_lines(model, vocab, examples, tolerance)
    by_start: dict[str, tuple[int, int]] = {}
    by_end: dict[str, tuple[int, int]] = {}
    for k in range(len(examples)):
        n, right = by_start.get(start_groups[k], (0, 0))
        by_start[start_groups[k]] = (n + 1, right + int(ok_start[k]))
        if has_end[k]:
            n, right = by_end.get(end_groups[k], (0, 0))
            by_end[end_groups[k]] = (n + 1, right + int(ok_end[k]))
    return by_start, by_end


def ta_by_tag(lines: tuple[Sequence[bool], Sequence[bool], Sequence[bool]],
              tags: Sequence[Sequence[str]]) -> dict[str, dict]:
    """TA of the lines carrying each tag (a line has several, e.g. the phrasings it was made of),
    from score_lines' per-line results (start right, end right, has an end):
    {tag: {"n", "start_ta", "n_end", "end_ta" (None without ends)}}."""
    ok_start, ok_end, has_end = lines
    counts: dict[str, list[int]] = {}
    for k, line_tags in enumerate(tags):
        for tag in dict.fromkeys(line_tags):  # a tag twice in one line counts once
            c = counts.setdefault(tag, [0, 0, 0, 0])
            c[0] += 1
            c[1] += ok_start[k]
            if has_end[k]:
                c[2] += 1
                c[3] += ok_end[k]
    return {tag: {"n": n, "start_ta": right / n, "n_end": n_end, "end_ta": right_end / n_end if n_end else None}
            for tag, (n, right, n_end, right_end) in counts.items()}


def metrics_json(metrics: dict) -> dict:
    """The metrics for printing as JSON: an end with no labelled lines (NaN) is null."""
    end = metrics["end"]
    has_end = end is not None and end["ta"] == end["ta"]  # NaN when no line had an end
    return {**metrics, "end": end if has_end else None}


def model_examples(loaded, records) -> tuple[list[Example], int]:
    """Scene-file records -> Examples in the loaded model's identity channels, the instruction
    read as the assistant reads it (a Blocks model gets "card" -> "block", "king" -> "13"; a
    card model the text as typed). Returns (examples, refusal lines skipped)."""
    from dataclasses import replace

    from .data.scenes import to_examples
    from .interpret import adapt_instruction, identity_encoding
    from .training.cards_data import CARD_SIZE_BOARD

    encoding = identity_encoding(loaded.meta, loaded.model.config.n_identities)
    examples = to_examples(records, CARD_SIZE_BOARD, encoding.vector)
    examples = [replace(e, instruction=adapt_instruction(e.instruction, encoding, loaded.vocab)) for e in examples]
    return examples, len(records) - len(examples)


def blocks_examples_for(loaded, path) -> list[Example]:
    """A Blocks file as the loaded model reads it: as is for a Blocks model; for a card model
    "block" read as "card" and each block on its number channel."""
    from .data.blocks import load_blocks
    from .model import card_identity

    if loaded.meta.get("identity_encoding") == card_identity.NAME:
        from .training.cards_data import blocks_as_card_examples

        return blocks_as_card_examples(path)
    return load_blocks(path)


def move_group(example: Example) -> str:
    """The lines that are not independent draws: a Blocks source "file:world/group/sentence" gives its
    world's move "file:world/group" (several people described each move); any other line is its own."""
    head = example.source.rpartition("/")[0]
    return head if head else example.source


def clustered_se(values: Sequence[float], groups: Sequence[str]) -> float:
    """Standard error of the mean of per-line values (1.0 right, 0.0 wrong; or a paired difference of
    two models) when lines of one group are correlated: the cluster-robust estimate
    G/(G-1) * sum over groups of (their summed deviations from the mean)^2 / N^2. NaN below 2 groups."""
    if len(values) != len(groups):
        raise ValueError(f"{len(values)} values but {len(groups)} groups")
    n = len(values)
    sums: dict[str, float] = {}
    mean = sum(values) / n if n else 0.0
    for v, g in zip(values, groups):
        sums[g] = sums.get(g, 0.0) + (v - mean)
    g_count = len(sums)
    if g_count < 2:
        return float("nan")
    return (g_count / (g_count - 1) * sum(s * s for s in sums.values())) ** 0.5 / n


def paired_comparison(ok: Sequence[bool], ok_other: Sequence[bool], groups: Sequence[str]) -> dict:
    """Two models on the same lines: {"ta", "ta_other", "diff" (ta - ta_other), "diff_se", "ta_se"}.
    Paired, so the hard lines both miss cancel: the difference's error is far below either TA's."""
    if not ok or len(ok) != len(ok_other):
        raise ValueError(f"{len(ok)} and {len(ok_other)} lines: compare two models on the same, non-empty lines")
    a = [float(v) for v in ok]
    b = [float(v) for v in ok_other]
    d = [x - y for x, y in zip(a, b)]
    return {"ta": sum(a) / len(a), "ta_other": sum(b) / len(b), "diff": sum(d) / len(d),
            "diff_se": clustered_se(d, groups), "ta_se": clustered_se(a, groups)}
