"""The cards-world corpus: train / dev / held-out / refusal files of scene records.

train and dev use train phrasings only (dev on new scenes); heldout uses at least one held-out
phrasing in every sentence; refusals name a card that is ambiguous or not on the table.
heldout-val and heldout-test are the held-out lines in each half of the held-out phrasings
(heldout_halves.py): choose designs on val, score test once.
Each split has its own seed stream, so the files are the same for the same --seed and --size.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path

import numpy as np

from ..cards import RANKS, SUITS
from .cards_intents import pick_ref, sample_intent
from .cards_text import CATALOGUE, Chooser, add_noise, finish, sentence
from .cards_world import Intent, Ref, Target, label, resolve, sample_scene, target_ok, target_point
from .heldout_halves import phrasings_by_half, split_halves
from .scenes import SceneRecord, write_scenes

MAX_WORDS = 38  # the paper keeps sentences under 40 tokens; stay below with room for "6th" -> "6 th"
PER_SCENE = 4  # instructions per scene (Blocks has about nine)
SPLIT_STREAMS = {"train": 0, "dev": 1, "heldout": 2, "refusals": 3}


@dataclass(frozen=True)
class CorpusSizes:
    train: int = 40000
    dev: int = 2000
    heldout: int = 2000
    refusals: int = 1000

    @classmethod
    def from_train(cls, n_train: int) -> "CorpusSizes":
        small = max(1, round(n_train / 20))
        return cls(n_train, small, small, max(1, small // 2))


def intent_json(intent) -> dict:
    """An intent (or a Ref / Target in it) as a JSON object without its unset fields."""
    return {f.name: (intent_json(v) if is_dataclass(v) else v) for f in fields(intent)
            if (v := getattr(intent, f.name)) is not None}


def intent_from_json(d: dict) -> Intent:
    """intent_json's inverse: the "intent" object of a corpus line."""
    def ref(r):
        return None if r is None else Ref(**{**r, "anchor": ref(r.get("anchor"))})
    t = d.get("target")
    target = None if t is None else Target(**{**t, "anchor": ref(t.get("anchor")), "anchor2": ref(t.get("anchor2"))})
    return Intent(ref(d["card"]), target)


def _words(text: str) -> int:
    return len(re.findall(r"[A-Za-z0-9]+", text))


def realise(rng, intent: Intent, cards, heldout: bool) -> tuple[str, Chooser] | None:
    for _ in range(12):
        ch = Chooser(rng, heldout)
        text = sentence(intent, cards, ch)
        if ch.used_heldout == heldout and _words(text) <= MAX_WORDS:
            return text, ch
    return None


def make_records(n: int, seed: int, split: str) -> list[SceneRecord]:
    """n labelled records of one split ("train", "dev" or "heldout")."""
    rng = np.random.default_rng([seed, SPLIT_STREAMS[split]])
    heldout = split == "heldout"
    out: list[SceneRecord] = []
    while len(out) < n:
        cards = sample_scene(rng)
        for _ in range(PER_SCENE):
            intent = sample_intent(rng, cards)
            made = None if intent is None else realise(rng, intent, cards, heldout)
            if made is None or len(out) >= n:
                continue
            text, ch = made
            text, noise = add_noise(text, rng)
            start, end = label(intent, cards)
            out.append(SceneRecord(finish(text, rng), cards, start, end, extra={
                "split": split, "heldout": heldout, "template": ch.used, "noise": noise,
                "intent": intent_json(intent)}))
    return out


def bad_ref(rng, cards) -> tuple[Ref, str] | None:
    """A description of a card that is ambiguous here, or of one that is not on the table."""
    ranks = [c.code[:-1] for c in cards]
    repeated = sorted({r for r in ranks if ranks.count(r) >= 2})
    if repeated and rng.random() < 0.6:
        rank = repeated[int(rng.integers(len(repeated)))]
        ref = Ref("rank", rank=rank)
        colours = {("red" if c.code[-1] in "dh" else "black") for c in cards if c.code[:-1] == rank}
        if rng.random() < 0.3 and len(colours) == 1:
            ref = Ref("rank_colour", rank=rank, colour=colours.pop())
        return ref, f"ambiguous: {len(resolve(ref, cards))} cards fit"
    present = {c.code for c in cards}
    for _ in range(20):
        rank, suit = RANKS[int(rng.integers(13))], SUITS[int(rng.integers(4))]
        if rank + suit not in present:
            if rank not in ranks and rng.random() < 0.5:
                return Ref("rank", rank=rank), "no card fits"
            return Ref("code", rank=rank, suit=suit), "no card fits"
    return None


def make_refusals(n: int, seed: int) -> list[SceneRecord]:
    rng = np.random.default_rng([seed, SPLIT_STREAMS["refusals"]])
    out: list[SceneRecord] = []
    while len(out) < n:
        cards = sample_scene(rng, int(rng.integers(3, 21)))
        bad = bad_ref(rng, cards)
        if bad is None:
            continue
        ref, why = bad
        target = None
        if rng.random() < 0.7:  # a move whose target is itself fine, the card is not
            a = int(rng.integers(len(cards)))
            anchor = pick_ref(rng, cards, a, anchor=True)
            if anchor is None or a in resolve(ref, cards):
                continue
            target = Target("rel", direction=str(rng.choice(["left", "right", "above", "below"])), anchor=anchor)
            if not target_ok(target_point(target, cards, a), cards, a):
                target = Target("place", place="center")
        made = realise(rng, Intent(ref, target), cards, False)
        if made is None:
            continue
        text, ch = made
        out.append(SceneRecord(finish(text, rng), cards, None, None, refuse=why, extra={
            "split": "refusals", "template": ch.used, "intent": intent_json(Intent(ref, target))}))
    return out


def heldout_catalogue() -> list[str]:
    return sorted(k for k, held in CATALOGUE.items() if held)


def write_corpus(out_dir: Path, seed: int = 0, sizes: CorpusSizes = CorpusSizes()) -> dict:
    """Write train/dev/heldout(-val, -test)/refusals .jsonl and manifest.json; returns the manifest."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.perf_counter(), time.process_time()
    counts = {}
    for split in ("train", "dev", "heldout"):
        records = make_records(getattr(sizes, split), seed, split)
        counts[split] = write_scenes(out_dir / f"{split}.jsonl", records)
        if split == "heldout":
            for half, part in split_halves(records).items():
                counts[f"heldout-{half}"] = write_scenes(out_dir / f"heldout-{half}.jsonl", part)
    counts["refusals"] = write_scenes(out_dir / "refusals.jsonl", make_refusals(sizes.refusals, seed))
    manifest = {"generator": "cardbot.data.cards_corpus", "seed": seed, "counts": counts,
                "seconds": round(time.perf_counter() - t0, 2), "cpu_seconds": round(time.process_time() - c0, 2),
                "frame": "board, pitch 1/6, y up",
                "n_phrasings": len(CATALOGUE), "heldout_phrasings": heldout_catalogue(),
                "heldout_halves": phrasings_by_half()}
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest
