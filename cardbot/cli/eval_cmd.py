"""`cardbot eval ...`: score a model on a labelled file with the paper's metrics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import err, new_app, out, settings_of

eval_app = new_app("Score a model on labelled data.")

DEFAULT_BLOCKS_WEIGHTS = "blocks-lang-unet.pt"


def resolve_weights(flag: Optional[Path], settings_weights: str) -> Path:
    from ..paths import weights_dir

    if flag is not None:
        return flag
    if settings_weights:
        return Path(settings_weights)
    return weights_dir() / DEFAULT_BLOCKS_WEIGHTS


@eval_app.command("blocks")
def blocks(
    ctx: typer.Context,
    file: Annotated[Path, typer.Argument(help="A file in the Blocks format (.json.gz).")],
    weights: Annotated[Optional[Path], typer.Option("--weights", help="Checkpoint (default: the shipped one).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
) -> None:
    """Start/end MSE, tolerable accuracy (|dx|, |dy| < 0.05) and mean distance in block lengths."""
    from rich.table import Table

    from ..data.blocks import load_blocks
    from ..evaluate import evaluate_examples
    from ..model.checkpoint import load_model

    import torch

    torch.set_num_threads(1)
    path = resolve_weights(weights, settings_of(ctx).weights)
    loaded = load_model(path)
    examples = load_blocks(file)
    metrics, unknown = evaluate_examples(loaded.model, loaded.vocab, examples)
    if unknown:
        err.print(f"{len(unknown)} unknown word(s) became <unk>: {', '.join(sorted(set(unknown))[:12])}"
                  f"{' ...' if len(set(unknown)) > 12 else ''}")
    if as_json:
        print(json.dumps(metrics))
        return
    table = Table(title=f"{file.name}: {metrics['n']} instructions ({path.name})")
    for col in ("point", "MSE", "TA", "mean dist (blocks)"):
        table.add_column(col)
    for point in ("start", "end"):
        m = metrics[point]
        table.add_row(point, f"{m['mse']:.4f}", f"{m['ta']:.2%}", f"{m['mean_blocks']:.3f}")
    out.print(table)


def register(app: typer.Typer) -> None:
    app.add_typer(eval_app, name="eval")
