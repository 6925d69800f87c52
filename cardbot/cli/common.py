"""Shared CLI plumbing: consoles, the settings object on the context, error rendering."""

from __future__ import annotations

import os
import signal
import sys
import threading

import typer
from rich.console import Console
from typer.core import TyperGroup

try:  # typer >= 0.2x vendors click; older releases use the click package
    from typer._click.exceptions import ClickException
except ImportError:  # pragma: no cover
    from click.exceptions import ClickException

from ..config import Settings
from ..errors import CardbotError

# Results go to stdout; diagnostics (progress, warnings, errors) to stderr.
out = Console(soft_wrap=True, highlight=False)
err = Console(stderr=True, soft_wrap=True, highlight=False)


def debug_enabled() -> bool:
    return os.environ.get("CARDBOT_DEBUG", "") not in ("", "0")


def ctrl_c_interrupts() -> None:
    """Make Ctrl-C raise KeyboardInterrupt even where SIGINT was inherited as ignored (a job a
    non-interactive shell put in the background): Python keeps an ignored SIGINT, and then
    Ctrl-C would not stop the arm."""
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


class CardbotGroup(TyperGroup):
    """A command group that turns expected errors into one red line and an exit code."""

    def invoke(self, ctx: typer.Context):
        ctrl_c_interrupts()
        try:
            return super().invoke(ctx)
        except CardbotError as e:
            if debug_enabled():
                raise
            err.print(f"[bold red]error:[/] {e}", markup=True, highlight=False)
            sys.exit(e.exit_code)
        except (typer.Exit, typer.Abort, ClickException):
            raise
        except KeyboardInterrupt:
            err.print("[yellow]interrupted[/]")
            sys.exit(130)
        except Exception as e:  # a bug: still one line, unless debugging
            if debug_enabled():
                raise
            err.print(
                f"[bold red]internal error:[/] {type(e).__name__}: {e} "
                "(a bug in cardbot; rerun with CARDBOT_DEBUG=1 for the traceback and report it)"
            )
            sys.exit(70)


def settings_of(ctx: typer.Context) -> Settings:
    """The resolved settings the root callback put on the context."""
    root = ctx.find_root()
    if not isinstance(root.obj, Settings):
        from ..config import load_settings

        root.obj = load_settings()
    return root.obj


def new_app(help: str) -> typer.Typer:
    return typer.Typer(
        cls=CardbotGroup,
        help=help,
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
        context_settings={"help_option_names": ["-h", "--help"]},
    )
