"""`cardbot eval ...`: score a model on a labelled file with the paper's metrics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import err, new_app, out, settings_of

eval_app = new_app("Score a model on labelled data.")
NoRepairOpt = Annotated[bool, typer.Option("--no-repair", help="Read typos as <unk> (the paper's tokenisation) "
                                           "instead of repairing them as `say` does.")]
AgainstOpt = Annotated[Optional[Path], typer.Option(
    "--against", help="A second checkpoint to compare on the same lines: the TA difference with its standard "
    "error, paired by line and clustered by move (a Blocks move's sentences are not independent).")]

DEFAULT_BLOCKS_WEIGHTS = "blocks-lang-unet.pt"
DEFAULT_CARDS_WEIGHTS = "cardbot-lang-unet.pt"


def resolve_weights(flag: Optional[Path], settings_weights: str, default: str = DEFAULT_BLOCKS_WEIGHTS) -> Path:
    """--weights, else the configured weights, else weights/<default>; for card scenes the card
    model when it is shipped (as the assistant does), else the Blocks model."""
    from ..paths import weights_dir

    if flag is not None:
        return flag
    if settings_weights:
        return Path(settings_weights)
    if default == DEFAULT_CARDS_WEIGHTS and not (weights_dir() / default).is_file():
        default = DEFAULT_BLOCKS_WEIGHTS
    return weights_dir() / default


@eval_app.command("blocks")
def blocks(
    ctx: typer.Context,
    file: Annotated[Path, typer.Argument(help="A file in the Blocks format (.json.gz).")],
    weights: Annotated[Optional[Path], typer.Option("--weights", help="Checkpoint (default: the shipped one).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
    no_repair: NoRepairOpt = False,
    against: AgainstOpt = None,
) -> None:
    """Start/end MSE, tolerable accuracy (|dx|, |dy| < 0.05) and mean distance in block lengths."""
    from ..evaluate import blocks_examples_for

    path = resolve_weights(weights, settings_of(ctx).weights)
    _score(path, lambda loaded: blocks_examples_for(loaded, file), file, as_json, no_repair,  # "block" -> "card" for a card model
           against=against)


@eval_app.command("scenes")
def scenes(
    ctx: typer.Context,
    file: Annotated[Path, typer.Argument(help="A JSON-lines scene file (cardbot/data/scenes.py), e.g. from `cardbot data cards`.")],
    weights: Annotated[Optional[Path], typer.Option("--weights", help="Checkpoint (default: the shipped card model, else the Blocks one).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
    no_repair: NoRepairOpt = False,
    by_phrasing: Annotated[bool, typer.Option(
        "--by-phrasing", help="Also the TA of the lines made with each phrasing (the lines' \"template\", as "
        "`cardbot data cards` writes it), worst end first.")] = False,
    against: AgainstOpt = None,
) -> None:
    """The same metrics on card scenes; refusal lines are skipped, selections score the start only."""
    from ..data.scenes import SceneFileError, is_scored, read_scenes
    from ..evaluate import model_examples

    records = read_scenes(file)  # SceneFileError (file:line: what is wrong) before any model loads
    scored = [r for r in records if is_scored(r)]  # the lines the examples are made of, in order
    if by_phrasing:
        missing = next((k for k, r in enumerate(records, 1) if is_scored(r) and "template" not in r.extra), None)
        if missing is not None:
            raise SceneFileError(f"{file}:{missing}: no \"template\" (the phrasings a line was made of); "
                                 "--by-phrasing needs lines from `cardbot data cards`")

    def examples_of(loaded):
        examples, skipped = model_examples(loaded, records)
        if not examples:
            raise SceneFileError(f"{file}: every line is a refusal line; nothing to score (give lines with a start)")
        if skipped:
            err.print(f"skipped {skipped} refusal line(s): they have no start or end to score")
        return examples

    def phrasings(lines) -> dict:
        from ..data.cards_text import CATALOGUE
        from ..evaluate import ta_by_tag

        rows = ta_by_tag(lines, [r.extra["template"] for r in scored])
        return {pid: {**row, "heldout": CATALOGUE.get(pid, False)} for pid, row in
                sorted(rows.items(), key=lambda kv: (_worst_first(kv[1]), kv[0]))}

    path = resolve_weights(weights, settings_of(ctx).weights, DEFAULT_CARDS_WEIGHTS)
    _score(path, examples_of, file, as_json, no_repair, ("by_phrasing", phrasings) if by_phrasing else None,
           against=against)


def _worst_first(row: dict) -> tuple:
    end = row["end_ta"]
    return (end if end is not None else 2.0, row["start_ta"])


def _score(path: Path, examples_of, file: Path, as_json: bool, no_repair: bool, more=None,
           against: Optional[Path] = None) -> None:
    """Load the checkpoint, make its examples (examples_of(loaded)), score and print them; more:
    (key, f(per-line results of score_lines) -> {name: row}) adds a breakdown (JSON key, else a table after);
    against: a second checkpoint scored on the same lines, compared pair by pair (JSON key "against")."""
    import torch

    from ..evaluate import score_lines
    from ..model.checkpoint import load_model

    torch.set_num_threads(1)
    loaded = load_model(path)
    other = load_model(against) if against is not None else None  # a bad second file fails before any scoring
    examples = examples_of(loaded)
    metrics, unknown, lines = score_lines(loaded.model, loaded.vocab, examples, repair=not no_repair)
    extra = {more[0]: more[1](lines)} if more is not None else {}  # from the same pass: no second prediction
    if other is not None:
        extra["against"] = _compare(examples, lines, other, examples_of(other), against, no_repair)
    show_metrics(metrics, unknown, as_json, f"{file.name}: {metrics['n']} instructions ({path.name})",
                 extra)
    if not as_json:
        for key, rows in extra.items():
            if key == "against":
                _comparison_table(rows, path.name)
            else:
                _breakdown_table(key, rows)


def _compare(examples, lines, other, other_examples, other_path: Path, no_repair: bool) -> dict:
    """{"weights": name, "groups": moves, "start"/"end": paired_comparison} of the first model's lines
    (score_lines' per-example results) against the other model's on the same examples."""
    from ..errors import BadInput
    from ..evaluate import correct_lines, move_group, paired_comparison

    if [e.source for e in examples] != [e.source for e in other_examples]:
        raise BadInput(f"{other_path} reads this file as other lines than the first weights do; "
                       "compare two models of one kind (two card models, or two Blocks models)")
    groups = [move_group(e) for e in examples]
    ok_start, ok_end, has_end = lines
    o_start, o_end, _ = correct_lines(other.model, other.vocab, other_examples, repair=not no_repair)
    ends = [k for k, h in enumerate(has_end) if h]

    def finite(row: dict) -> dict:  # one move has no standard error: null in JSON, not NaN
        return {k: (None if v != v else v) for k, v in row.items()}
    return {"weights": other_path.name, "groups": len(set(groups)),
            "start": finite(paired_comparison(ok_start, o_start, groups)),
            "end": finite(paired_comparison([ok_end[k] for k in ends], [o_end[k] for k in ends],
                                            [groups[k] for k in ends])) if ends else None}  # selections only


def _comparison_table(c: dict, name: str) -> None:
    from rich.table import Table

    table = Table(title=f"{name} against {c['weights']}: TA, paired by line; standard errors over "
                        f"{c['groups']} moves")
    for col in ("point", name, c["weights"], "difference", "its s.e."):
        table.add_column(col, justify="right")
    for point in ("start", "end"):
        r = c[point]
        if r is None:  # no line has an end
            table.add_row(point, "-", "-", "-", "-")
            continue
        ta_se = "" if r["ta_se"] is None else f" ± {100 * r['ta_se']:.1f}"
        diff_se = "-" if r["diff_se"] is None else f"{100 * r['diff_se']:.2f}"
        table.add_row(point, f"{r['ta']:.2%}{ta_se}", f"{r['ta_other']:.2%}", f"{100 * r['diff']:+.2f} points", diff_se)
    out.print(table)


def _breakdown_table(key: str, rows: dict) -> None:
    from rich.table import Table

    table = Table(title="TA " + key.replace("_", " ") + " (held: held out of training; ends: lines with an end)")
    table.add_column("phrasing", ratio=1)
    for col in ("held", "lines", "start", "ends", "end"):
        table.add_column(col, justify="right", no_wrap=True)
    for name, r in rows.items():
        end = "-" if r["end_ta"] is None else f"{r['end_ta']:.1%}"
        table.add_row(name, "yes" if r.get("heldout") else "no",
                      str(r["n"]), f"{r['start_ta']:.1%}", str(r["n_end"]), end)
    out.print(table)


def show_metrics(metrics: dict, unknown: list[str], as_json: bool, title: str, extra: Optional[dict] = None) -> None:
    """The unknown words (stderr), then the metrics as JSON (with extra's keys) or a table; an end no
    line has is '-'."""
    from rich.table import Table

    from ..evaluate import metrics_json

    if unknown:
        err.print(f"{len(unknown)} unknown word(s) became <unk>: {', '.join(sorted(set(unknown))[:12])}"
                  f"{' ...' if len(set(unknown)) > 12 else ''}")
    shown = metrics_json(metrics)
    if as_json:
        print(json.dumps({**shown, **(extra or {})}))
        return
    table = Table(title=title)
    for col in ("point", "MSE", "TA", "mean dist (blocks)"):
        table.add_column(col)
    for point in ("start", "end"):
        m = shown[point]
        if m is None:
            table.add_row(point, "-", "-", "-")  # no line has an end (selections only)
            continue
        table.add_row(point, f"{m['mse']:.4f}", f"{m['ta']:.2%}", f"{m['mean_blocks']:.3f}")
    out.print(table)


def register(app: typer.Typer) -> None:
    app.add_typer(eval_app, name="eval")
