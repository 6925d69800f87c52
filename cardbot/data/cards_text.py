"""Intent -> instruction text, from the phrase tables of cards_phrases.py, plus human noise.

A `Chooser` makes every wording choice with a seeded generator and records it; in "train" mode
it only sees train options, in "heldout" mode it takes a held-out option 30 % of the time
where a slot has one (the caller keeps a sentence only if it used at least one). Noise comes
after: "block" for "card", and typos that a reader can still undo (the typo is no lexicon word
and has one lexicon word one edit away).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from ..language.spelling import one_edit
from . import cards_phrases as P
from .cards_world import Intent, Ref, Target

_SUIT_PLURAL = {k: v + "s" for k, v in P.SUIT_WORDS.items()}


@dataclass
class Chooser:
    rng: np.random.Generator
    heldout: bool  # False: train options only; True: held-out options preferred
    used: list[str] = field(default_factory=list)  # "slot:template" of every choice made

    def pick(self, slot: str, options):
        """One option (a tuple whose [0] is the template and [1] the held-out flag)."""
        pool = [o for o in options if not o[1]] if not self.heldout else list(options)
        if self.heldout and any(o[1] for o in pool) and self.rng.random() < 0.3:
            pool = [o for o in pool if o[1]]
        choice = pool[int(self.rng.integers(len(pool)))]
        self.used.append(f"{slot}:{choice[0]}")
        return choice

    def text(self, slot: str, options, **values) -> str:
        return self.pick(slot, options)[0].format(**values)

    @property
    def used_heldout(self) -> bool:
        return any(_HELDOUT_IDS.get(u, False) for u in self.used)


def _catalogue() -> dict[str, bool]:
    """slot:template -> held out, for every option of every table (what Chooser.used refers to)."""
    out: dict[str, bool] = {}

    def add(slot, options):
        for o in options:
            out[f"{slot}:{o[0]}"] = o[1]
    for slot, table in (("rank_n", P.RANK_REFS_NUMBER), ("rank_f", P.RANK_REFS_FACE), ("code", P.CODE_REFS),
                        ("rank_colour", P.RANK_COLOUR_REFS), ("suit", P.SUIT_REFS), ("colour", P.COLOUR_REFS),
                        ("row", P.ROW_REFS), ("row_first", P.ROW_FIRST_REFS), ("nearest", P.NEAREST_REFS),
                        ("corner_ref", P.CORNER_REFS), ("units_x", P.UNITS_X), ("units_y", P.UNITS_Y),
                        ("between", P.BETWEEN), ("center", P.CENTER), ("corner", P.CORNER_PLACES),
                        ("edge", P.EDGE_PLACES), ("frame", P.MOVE_FRAMES), ("lineup", P.LINEUP_FRAMES),
                        ("select", P.SELECT_FRAMES), ("verb", P.MOVE_VERBS), ("self_verb", P.SELF_VERBS),
                        ("polite", P.POLITE_IMP), ("polite_decl", P.POLITE_DECL), ("filler", P.FILLERS)):
        add(slot, table)
    for name, tables in (("extreme", P.EXTREME_REFS), ("rank_extreme", P.RANK_EXTREME_REFS),
                         ("adjacent", P.ADJACENT_REFS), ("rel", P.REL_PLAIN), ("touch", P.REL_TOUCH),
                         ("lineup_rel", P.LINEUP_REL), ("rel_dist", P.REL_DISTANCE), ("diag", P.REL_DIAGONAL),
                         ("self", P.SELF_MOVES)):
        for key, options in tables.items():
            add(f"{name}.{key}", options)
    for amount, options in P.AMOUNTS.items():
        add(f"amount.{amount}", options)
    return out


_HELDOUT_IDS = _catalogue()
CATALOGUE = _HELDOUT_IDS  # public: every phrase id and whether it is held out


def _rank_said(rank: str, ch: Chooser) -> str:
    if rank in P.FACE:
        return P.RANK_WORDS[rank]
    return ch.text("rank_form", [("{n}", False), ("{w}", False)], n=rank, w=P.RANK_WORDS[rank])


def _plural(said: str) -> str:
    return P.RANK_PLURAL_WORDS.get(said, said + "s")


def _code_said(rank: str, suit: str, rng) -> str:
    text = rank + suit
    return text.upper() if rng.random() < 0.4 else (text[0].upper() + text[1:] if rng.random() < 0.5 else text)


def ref_text(ref: Ref, cards, ch: Chooser) -> str:
    k = ref.kind
    if k == "rank":
        if ref.rank in P.FACE:
            return ch.text("rank_f", P.RANK_REFS_FACE, f=P.RANK_WORDS[ref.rank])
        return ch.text("rank_n", P.RANK_REFS_NUMBER, n=ref.rank, w=P.RANK_WORDS[ref.rank])
    if k == "code":
        options = P.CODE_REFS if ref.rank != "A" else [o for o in P.CODE_REFS if "{code}" not in o[0]]
        return ch.text("code", options, r=_rank_said(ref.rank, ch), suits=_SUIT_PLURAL[ref.suit],
                       suit=P.SUIT_WORDS[ref.suit], code=_code_said(ref.rank, ref.suit, ch.rng))
    if k == "rank_colour":
        return ch.text("rank_colour", P.RANK_COLOUR_REFS, r=_rank_said(ref.rank, ch), colour=ref.colour)
    if k == "suit":
        return ch.text("suit", P.SUIT_REFS, suit=P.SUIT_WORDS[ref.suit])
    if k == "colour":
        return ch.text("colour", P.COLOUR_REFS, colour=ref.colour)
    if k == "extreme":
        return ch.text(f"extreme.{ref.side}", P.EXTREME_REFS[ref.side])
    if k == "rank_extreme":
        n_same = sum(c.code[:-1] == ref.rank for c in cards)
        options = [o for o in P.RANK_EXTREME_REFS[ref.side] if n_same == 2 or not o[2]]
        said = _rank_said(ref.rank, ch)  # plurals as words: "7s" would read as the seven of spades
        return ch.text(f"rank_extreme.{ref.side}", options, r=said, rs=_plural(P.RANK_WORDS[ref.rank]))
    if k == "row_ordinal":
        if ref.ordinal == 1 and ch.rng.random() < 0.4:
            return ch.text("row_first", P.ROW_FIRST_REFS, side=ref.side, row=ref.row)
        o = P.ORDINALS[ref.ordinal][int(ch.rng.random() < 0.3)]
        return ch.text("row", P.ROW_REFS, o=o, side=ref.side, row=ref.row)
    if k == "nearest":
        return ch.text("nearest", P.NEAREST_REFS, a=ref_text(ref.anchor, cards, ch))
    if k == "adjacent":
        return ch.text(f"adjacent.{ref.side}", P.ADJACENT_REFS[ref.side], a=ref_text(ref.anchor, cards, ch))
    if k == "corner":
        v, h = ref.side.split("_")
        return ch.text("corner_ref", P.CORNER_REFS, v=v, h=h)
    raise ValueError(f"unknown description kind {k!r}")


def _distance_text(distance: float, direction: str, ch: Chooser) -> str:
    units = P.UNITS_X if direction in ("left", "right") else P.UNITS_Y
    u = ch.pick("units_x" if direction in ("left", "right") else "units_y", units)[0]
    plural = " ".join(u.split()[:-1] + [u.split()[-1] + "s"])
    return ch.text(f"amount.{distance}", P.AMOUNTS[distance], u=u, us=plural)


def target_text(t: Target, cards, ch: Chooser) -> str:
    if t.kind == "place":
        if t.place == "center":
            return ch.text("center", P.CENTER)
        if t.place.endswith("_edge"):
            return ch.text("edge", P.EDGE_PLACES, e=t.place[:-5])
        v, h = t.place.split("_")
        return ch.text("corner", P.CORNER_PLACES, v=v, h=h, v2={"top": "upper", "bottom": "lower"}[v])
    if t.kind == "self":
        return ch.text(f"self.{t.direction}", P.SELF_MOVES[t.direction], d=_distance_text(t.distance, t.direction, ch))
    a = ref_text(t.anchor, cards, ch)
    if t.kind == "between":
        return ch.text("between", P.BETWEEN, a=a, b=ref_text(t.anchor2, cards, ch))
    if "_" in t.direction:
        return ch.text(f"diag.{t.direction}", P.REL_DIAGONAL[t.direction], a=a)
    if t.style == "touch":
        return ch.text(f"touch.{t.direction}", P.REL_TOUCH[t.direction], a=a)
    if t.distance != 1.0 or ch.rng.random() < 0.1:
        return ch.text(f"rel_dist.{t.direction}", P.REL_DISTANCE[t.direction], a=a,
                       d=_distance_text(t.distance, t.direction, ch))
    return ch.text(f"rel.{t.direction}", P.REL_PLAIN[t.direction], a=a)


def _gerund(sentence: str) -> str:
    """ "take the 7 and put it ..." -> "taking the 7 and putting it ..."; "" if it has no leading verb."""
    first, _, rest = sentence.partition(" ")
    if first not in P.GERUNDS:
        return ""
    rest = re.sub(r"\band (\w+) it\b", lambda m: f"and {P.GERUNDS.get(m.group(1), m.group(1))} it", rest)
    return f"{P.GERUNDS[first]} {rest}"


def sentence(intent: Intent, cards, ch: Chooser) -> str:
    """The instruction, lower case, before noise and capitals."""
    c = ref_text(intent.card, cards, ch)
    t = intent.target
    if t is None:
        frame, _, kind = ch.pick("select", P.SELECT_FRAMES)
        core = frame.format(c=c)
    elif t.kind == "rel" and t.style == "lineup":
        frame, _, kind = ch.pick("lineup", P.LINEUP_FRAMES)
        rel = ch.pick(f"lineup_rel.{t.direction}", P.LINEUP_REL[t.direction])[0]
        v = ch.pick("verb", P.MOVE_VERBS)[0] if "{v}" in frame else ""
        core = frame.format(c=c, v=v, rel=rel, a=ref_text(t.anchor, cards, ch))
    else:
        frames = [f for f in P.MOVE_FRAMES if not (t.kind == "self" and f[0] in P.STATIC_FRAMES)]
        frame, _, kind = ch.pick("frame", frames)
        v = ""
        if "{v}" in frame:
            v = ch.pick("self_verb", P.SELF_VERBS)[0] if t.kind == "self" else ch.pick("verb", P.MOVE_VERBS)[0]
        core = frame.format(c=c, v=v, t=target_text(t, cards, ch))
    if kind == "imp":
        polite = ch.pick("polite", P.POLITE_IMP)[0]
        if "{g}" in polite and not _gerund(core):
            polite = "{s}"
        text = polite.format(s=core, g=_gerund(core))
    else:
        text = ch.text("polite_decl", P.POLITE_DECL, s=core)
    asks = text.startswith(("could", "can", "would", "please", "i'd", "if", "kindly"))  # no "carefully could you"
    fillers = P.FILLERS if kind == "imp" and not asks else [f for f in P.FILLERS if f[0] != "carefully "]
    return ch.text("filler", fillers) + text if ch.rng.random() < 0.25 else text


# ---------------------------------------------------------------- noise

_WORD = re.compile(r"[a-z]+")


def lexicon() -> frozenset[str]:
    """Every word the tables can produce (what a typo must not turn into)."""
    words: set[str] = set()
    for template in CATALOGUE:
        words.update(_WORD.findall(template.split(":", 1)[1]))
    for table in (P.RANK_WORDS, P.SUIT_WORDS, P.GERUNDS):
        for k, v in table.items():
            words.update(_WORD.findall(f"{k} {v} {v}s"))
    words.update(w for ws in P.ORDINALS.values() for w in ws)
    for table in (P.UNITS_X, P.UNITS_Y):
        words.update(w + "s" for unit, _ in table for w in unit.split())
    words.update({"sixes", "block", "blocks", "cards", "red", "black", "left", "right", "top", "bottom"})
    return frozenset(words)


LEXICON = lexicon()
def typo(word: str, rng) -> str | None:
    """A swap, drop or doubled letter inside `word` that can be undone unambiguously; None if none."""
    for _ in range(6):
        i = int(rng.integers(1, len(word) - 1))
        kind = rng.integers(3)
        bad = (word[:i] + word[i + 1] + word[i] + word[i + 2:] if kind == 0 else
               word[:i] + word[i + 1:] if kind == 1 else word[:i] + word[i] + word[i:])
        if bad != word and bad not in LEXICON and (one_edit(bad) & LEXICON) == {word}:
            return bad
    return None


def add_noise(text: str, rng, typo_rate: float = 0.15, block_rate: float = 0.15) -> tuple[str, list[str]]:
    """("card" -> "block" sometimes, typos sometimes); returns the text and what was done."""
    done = []
    if rng.random() < block_rate and re.search(r"\bcards?\b", text):
        text = re.sub(r"\bcard(s?)\b", r"block\1", text)
        done.append("block")
    n_typos = int(rng.random() < typo_rate) + int(rng.random() < typo_rate / 5)
    for _ in range(n_typos):
        words = [m for m in _WORD.finditer(text) if len(m.group()) >= 4]
        if not words:
            break
        m = words[int(rng.integers(len(words)))]
        bad = typo(m.group(), rng)
        if bad is not None:
            text = text[:m.start()] + bad + text[m.end():]
            done.append(f"typo:{m.group()}>{bad}")
    return text, done


def finish(text: str, rng) -> str:
    """Capitals and end punctuation as people type them."""
    if rng.random() < 0.6:
        text = text[0].upper() + text[1:]
    question = text.lower().startswith(("could", "can", "would"))
    r = rng.random()
    if question and r < 0.5:
        return text + "?"
    return text + ("." if r < 0.45 else "!" if r < 0.5 else "")
