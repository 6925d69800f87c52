"""`cardbot data blocks`: fetch the Blocks corpus or summarise a local copy."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..errors import BadInput
from .common import err, new_app, out

data_app = new_app("Training data for the language network.")


@data_app.command("blocks")
def blocks(
    download: Annotated[Optional[Path], typer.Option("--download", help="Fetch train/dev/test files into this folder.")] = None,
    base_url: Annotated[Optional[str], typer.Option("--base-url", envvar="CARDBOT_BLOCKS_URL", show_envvar=True,
                                                    help="Where the files are (default: the corpus's GitHub repository).")] = None,
    show: Annotated[Optional[Path], typer.Option("--show", help="Count the paper's selection in a local folder.")] = None,
) -> None:
    """Download the Blocks corpus (ybisk/GroundedLanguage) or count a local copy."""
    from ..data.blocks import SPLIT_FILES, load_blocks
    from ..data.download import base_url as resolve_url
    from ..data.download import download_blocks

    if download is None and show is None:
        raise BadInput("give --download DIR to fetch the corpus or --show DIR to count a local copy")
    if download is not None:
        err.print(f"downloading from {resolve_url(base_url)}")
        for p in download_blocks(download, base_url):
            out.print(f"{p}  ({p.stat().st_size} bytes)")
    if show is not None:
        for split, name in SPLIT_FILES.items():
            path = show / name
            if path.is_file():
                out.print(f"{split}: {len(load_blocks(path))} instructions ({path})")


def register(app: typer.Typer) -> None:
    app.add_typer(data_app, name="data")
