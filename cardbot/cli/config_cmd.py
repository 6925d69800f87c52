"""`cardbot config`: the resolved settings and where each came from."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.table import Table

from ..config import default_config_path
from ..paths import data_dir
from .common import out, settings_of


def register(app: typer.Typer) -> None:
    @app.command("config")
    def config(
        ctx: typer.Context,
        as_json: Annotated[bool, typer.Option("--json", help="Print JSON for scripts.")] = False,
    ) -> None:
        """Print the resolved settings and where each value came from."""
        settings = settings_of(ctx)
        rows = settings.items()
        if as_json:
            print(json.dumps({
                "data_dir": str(data_dir()),
                "settings": {n: {"value": v, "source": s} for n, v, s in rows},
            }, indent=2))
            return
        table = Table(title="cardbot settings")
        table.add_column("setting")
        table.add_column("value")
        table.add_column("from")
        for name, value, source in rows:
            table.add_row(name, repr(value) if value == "" else str(value), source)
        out.print(table)
        out.print(f"data directory: {data_dir()}  (move it with CARDBOT_HOME)")
        out.print(f"settings file:  {default_config_path()}")
