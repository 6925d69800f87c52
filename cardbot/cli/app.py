"""The `cardbot` command: the root callback and the registration of every command group."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .. import __version__
from ..config import load_settings
from .common import CardbotGroup, out

app = typer.Typer(
    cls=CardbotGroup,
    help="cardbot: tell a robot arm what to do with the playing cards on the table.",
    add_completion=False,
    pretty_exceptions_enable=False,
    invoke_without_command=True,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        out.print(f"cardbot {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    ctx: typer.Context,
    config: Annotated[
        Optional[Path],
        typer.Option("--config", help="Settings file (TOML); default: cardbot.toml in the data directory.",
                     envvar="CARDBOT_CONFIG", show_envvar=True),
    ] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Say more about what happens.")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    settings = load_settings(config)
    if verbose:
        settings = settings.with_flags(verbose=True)
    ctx.obj = settings
    if ctx.invoked_subcommand is None:  # bare `cardbot`: the REPL with the settings' defaults
        from .repl_cmd import run_repl

        raise typer.Exit(run_repl(ctx))


from . import (arm_cmd, baselines_cmd, bench_cmd, calibrate_cmd, config_cmd, data_cards_cmd,  # noqa: E402
               data_cmd, data_synthetic_cmd, detect, eval_cmd, face_cmd, finder_cmd, repl_cmd, replay_cmd, say_cmd,
               train_cmd, train_identifier_cmd)

config_cmd.register(app)
bench_cmd.register(app)
detect.register(app)
arm_cmd.register(app)
calibrate_cmd.register(app)
train_identifier_cmd.add_to(train_cmd.train_app)
finder_cmd.add_train(train_cmd.train_app)
face_cmd.add_train(train_cmd.train_app)
baselines_cmd.add_train(train_cmd.train_app)
train_cmd.register(app)
baselines_cmd.add_eval(eval_cmd.eval_app)
eval_cmd.register(app)
data_cards_cmd.add_to(data_cmd.data_app)
data_synthetic_cmd.add_to(data_cmd.data_app)
finder_cmd.add_data(data_cmd.data_app)
face_cmd.add_data(data_cmd.data_app)
data_cmd.register(app)
say_cmd.register(app)
repl_cmd.register(app)
replay_cmd.register(app)


def main() -> None:
    app()
