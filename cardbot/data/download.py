"""Fetch the public Blocks files (ybisk/GroundedLanguage, Data/*.json.gz) with urllib."""

from __future__ import annotations

import gzip
import os
import urllib.error
import urllib.request
from pathlib import Path

from ..errors import CardbotError
from .blocks import SPLIT_FILES

DEFAULT_BASE_URL = "https://raw.githubusercontent.com/ybisk/GroundedLanguage/master/Data/"
BASE_URL_ENV = "CARDBOT_BLOCKS_URL"


class DownloadError(CardbotError):
    """A corpus file could not be fetched or is not what it should be."""

    exit_code = 4


def base_url(override: str | None = None) -> str:
    url = override or os.environ.get(BASE_URL_ENV) or DEFAULT_BASE_URL
    return url if url.endswith("/") else url + "/"


def download_blocks(directory: Path, url: str | None = None, splits=("train", "dev", "test"),
                    timeout_s: float = 60.0, overwrite: bool = False) -> list[Path]:
    """Download each split's file into `directory`; returns the paths written (or already there)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for split in splits:
        name = SPLIT_FILES[split]
        target = directory / name
        if target.exists() and not overwrite:
            written.append(target)
            continue
        src = base_url(url) + name
        try:
            with urllib.request.urlopen(src, timeout=timeout_s) as r:
                body = r.read()
        except urllib.error.HTTPError as e:
            raise DownloadError(f"{src}: HTTP {e.code} {e.reason}; check --base-url / {BASE_URL_ENV}") from None
        except (urllib.error.URLError, OSError) as e:
            reason = getattr(e, "reason", e)
            raise DownloadError(f"{src}: cannot connect ({reason}); check the network or --base-url") from None
        try:
            first = gzip.decompress(body)[:1]
        except (OSError, EOFError):
            raise DownloadError(f"{src}: not a gzip file ({len(body)} bytes); is --base-url right?") from None
        if first != b"{":
            raise DownloadError(f"{src}: does not hold JSON lines; is --base-url right?")
        tmp = target.with_name(name + ".part")
        tmp.write_bytes(body)
        os.replace(tmp, target)
        written.append(target)
    return written
