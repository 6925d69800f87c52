"""The held-out file's two halves: one to choose designs on (val), one to score once, after (test).

The held-out file is what the card-language goal is measured on, so a design chosen by its score
would flatter itself. Each held-out phrasing goes to one half by the first byte of the SHA-256 of
its id ("slot:template", cards_text.CATALOGUE): even to val, odd to test. A line belongs to a half
when all its held-out phrasings do; a line that mixes the halves is in neither. A design chosen on
val has then never been scored on a test phrasing. (Sessions 12-14 chose this way with a scratch
script; this is the same rule.)
"""

from __future__ import annotations

import hashlib
from typing import Iterable, Optional

from .cards_text import CATALOGUE

HALVES = ("val", "test")


def phrasing_half(phrase_id: str) -> str:
    """'val' or 'test' for one phrasing id, held out or not (the rule is only used on held-out ones)."""
    return "val" if hashlib.sha256(phrase_id.encode("utf-8")).digest()[0] % 2 == 0 else "test"


def line_half(template: Iterable[str]) -> Optional[str]:
    """The half of a line from its phrasing ids; None when it has no held-out phrasing or mixes both."""
    halves = {phrasing_half(t) for t in template if CATALOGUE.get(t, False)}
    return halves.pop() if len(halves) == 1 else None


def split_halves(records) -> dict[str, list]:
    """{"val": [...], "test": [...]} of held-out records (their extra["template"]); mixed lines dropped."""
    out: dict[str, list] = {h: [] for h in HALVES}
    for r in records:
        half = line_half(r.extra.get("template", ()))
        if half is not None:
            out[half].append(r)
    return out


def phrasings_by_half() -> dict[str, list[str]]:
    """Every held-out phrasing id, sorted, under its half."""
    out: dict[str, list[str]] = {h: [] for h in HALVES}
    for pid in sorted(k for k, held in CATALOGUE.items() if held):
        out[phrasing_half(pid)].append(pid)
    return out
