"""Phrase tables of the cards world: every way a description, target and sentence frame is said.

Each option is a template tagged train ("T") or held out ("H"). Held-out options never reach
train.jsonl or dev.jsonl; heldout.jsonl uses at least one of them in every sentence. A choice is
recorded as "slot:template", so a sentence's `template` list says exactly how it was made.
Slots in templates: {c} card, {t} target, {v} verb, {a} {b} anchors, {d} a distance phrase,
{r} a rank as said, {rs} its plural, {n} {w} {f} a rank as digits / number word / face word.
"""

from __future__ import annotations

T, H = False, True  # the held-out flag of an option

RANK_WORDS = {"A": "ace", "2": "two", "3": "three", "4": "four", "5": "five", "6": "six", "7": "seven",
              "8": "eight", "9": "nine", "10": "ten", "J": "jack", "Q": "queen", "K": "king"}
RANK_PLURAL_WORDS = {"six": "sixes"}  # the rest add "s"
SUIT_WORDS = {"c": "club", "d": "diamond", "h": "heart", "s": "spade"}
FACE = ("A", "J", "Q", "K")

RANK_REFS_NUMBER = [("card {n}", T), ("the {n}", T), ("the {w}", T), ("{n}", T), ("the {n} card", T),
                    ("card number {n}", H), ("the {w} card", H)]
RANK_REFS_FACE = [("the {f}", T), ("{f}", T), ("the {f} card", H)]
CODE_REFS = [("the {r} of {suits}", T), ("{r} of {suits}", T), ("the {code}", T), ("the {suit} {r}", H)]
RANK_COLOUR_REFS = [("the {colour} {r}", T), ("the {colour} {r} card", T), ("the {r} that is {colour}", H)]
SUIT_REFS = [("the only {suit}", T), ("the only {suit} card", T), ("the {suit} card", T),
             ("the card that is a {suit}", H)]
COLOUR_REFS = [("the only {colour} card", T), ("the {colour} card", T), ("the only card that is {colour}", H)]
EXTREME_REFS = {
    "left": [("the leftmost card", T), ("the card furthest to the left", T), ("the card on the far left", T),
             ("the left-most card", H), ("the card that is furthest to the left", H)],
    "right": [("the rightmost card", T), ("the card furthest to the right", T), ("the card on the far right", T),
              ("the right-most card", H), ("the card that is furthest to the right", H)],
    "top": [("the topmost card", T), ("the card at the very top", T), ("the card furthest up", T),
            ("the top-most card", H), ("the card that is furthest up", H)],
    "bottom": [("the bottommost card", T), ("the card at the very bottom", T), ("the card furthest down", T),
               ("the bottom-most card", H), ("the card that is furthest down", H)],
}
# rank_extreme; (template, held out, needs exactly two cards of the rank)
RANK_EXTREME_REFS = {
    "left": [("the leftmost {r}", T, False), ("the {r} furthest to the left", T, False),
             ("the {r} on the left", T, True),
             ("the left one of the two {rs}", T, True), ("the {r} that is furthest to the left", H, False)],
    "right": [("the rightmost {r}", T, False), ("the {r} furthest to the right", T, False),
              ("the {r} on the right", T, True), ("the right one of the two {rs}", T, True),
              ("the {r} that is furthest to the right", H, False)],
    "top": [("the topmost {r}", T, False), ("the upper {r}", T, True), ("the top {r}", T, True),
            ("the {r} at the top", T, True), ("the upper one of the two {rs}", H, True),
            ("the {r} that is furthest up", H, False)],
    "bottom": [("the bottommost {r}", T, False), ("the lower {r}", T, True), ("the bottom {r}", T, True),
               ("the {r} at the bottom", T, True), ("the lower one of the two {rs}", H, True),
               ("the {r} that is furthest down", H, False)],
}
ORDINALS = {1: ["first", "1st"], 2: ["second", "2nd"], 3: ["third", "3rd"], 4: ["fourth", "4th"]}
ROW_REFS = [("the {o} card from the {side} in the {row} row", T), ("the {o} card in the {row} row from the {side}", T),
            ("the {o} card from the {side} of the {row} row", T),
            ("the {o} card counting from the {side} in the {row} row", H)]
ROW_FIRST_REFS = [("the {side}most card in the {row} row", T), ("the card on the far {side} of the {row} row", H)]
NEAREST_REFS = [("the card nearest {a}", T), ("the card nearest to {a}", T), ("the card closest to {a}", T),
                ("the card that is closest to {a}", H)]
ADJACENT_REFS = {
    "above": [("the card just above {a}", T), ("the card right above {a}", T), ("the card directly above {a}", T),
              ("the card above {a}", T), ("the card sitting just above {a}", H)],
    "below": [("the card just below {a}", T), ("the card right below {a}", T), ("the card directly under {a}", T),
              ("the card below {a}", T), ("the card sitting just below {a}", H)],
    "left": [("the card just left of {a}", T), ("the card to the left of {a}", T),
             ("the card immediately to the left of {a}", T), ("the card sitting just left of {a}", H)],
    "right": [("the card just right of {a}", T), ("the card to the right of {a}", T),
              ("the card immediately to the right of {a}", T), ("the card sitting just right of {a}", H)],
}
CORNER_REFS = [("the card in the {v} {h} corner", T), ("the card nearest the {v} {h} corner", T),
               ("the card closest to the {v} {h} corner of the table", H)]

# ---- targets
REL_PLAIN = {
    "left": [("to the left of {a}", T), ("left of {a}", T), ("on the left side of {a}", T), ("on the left of {a}", T),
             ("just left of {a}", T), ("immediately to the left of {a}", T), ("one space to the left of {a}", T),
             ("on the left-hand side of {a}", H), ("west of {a}", H), ("directly to the left of {a}", H)],
    "right": [("to the right of {a}", T), ("right of {a}", T), ("on the right side of {a}", T),
              ("on the right of {a}", T), ("just right of {a}", T), ("immediately to the right of {a}", T),
              ("one space to the right of {a}", T), ("on the right-hand side of {a}", H), ("east of {a}", H),
              ("directly to the right of {a}", H)],
    "above": [("above {a}", T), ("directly above {a}", T), ("just above {a}", T), ("north of {a}", T),
              ("one space above {a}", T), ("right above {a}", T), ("directly over {a}", H),
              ("immediately above {a}", H)],
    "below": [("below {a}", T), ("under {a}", T), ("beneath {a}", T), ("just below {a}", T), ("south of {a}", T),
              ("directly below {a}", T), ("one space below {a}", T), ("underneath {a}", H),
              ("immediately below {a}", H)],
}
REL_TOUCH = {
    "left": [("next to {a} on the left", T), ("beside {a} on its left", T), ("touching the left side of {a}", T),
             ("next to {a}, on its left side", T), ("against the left side of {a}", H),
             ("beside {a} on the left-hand side", H)],
    "right": [("next to {a} on the right", T), ("beside {a} on its right", T), ("touching the right side of {a}", T),
              ("next to {a}, on its right side", T), ("against the right side of {a}", H),
              ("beside {a} on the right-hand side", H)],
    "above": [("touching the top of {a}", T), ("touching the top edge of {a}", T), ("against the top edge of {a}", H)],
    "below": [("touching the bottom of {a}", T), ("touching the bottom edge of {a}", T),
              ("against the bottom edge of {a}", H)],
}
LINEUP_REL = {"left": [("to the left of", T), ("left of", T)], "right": [("to the right of", T), ("right of", T)],
              "above": [("above", T)], "below": [("below", T), ("under", T)]}
REL_DISTANCE = {
    "left": [("{d} to the left of {a}", T), ("{d} left of {a}", T), ("to the left of {a} by {d}", H),
             ("{d} west of {a}", H)],
    "right": [("{d} to the right of {a}", T), ("{d} right of {a}", T), ("to the right of {a} by {d}", H),
              ("{d} east of {a}", H)],
    "above": [("{d} above {a}", T), ("{d} north of {a}", T), ("above {a} by {d}", H), ("{d} up from {a}", H)],
    "below": [("{d} below {a}", T), ("{d} under {a}", T), ("{d} south of {a}", T), ("below {a} by {d}", H),
              ("{d} down from {a}", H)],
}
REL_DIAGONAL = {}
for _v, _vw, _vv, _vc in (("above", "above", "up", "upper"), ("below", "below", "down", "lower")):
    for _h in ("left", "right"):
        _compass = ("north" if _v == "above" else "south") + ("west" if _h == "left" else "east")
        _corner = "top" if _v == "above" else "bottom"
        REL_DIAGONAL[f"{_v}_{_h}"] = [
            (f"{_vw} and to the {_h} of {{a}}", T), (f"diagonally {_vw} and to the {_h} of {{a}}", T),
            (f"{_vv} and to the {_h} of {{a}}", T), (f"to the {_vc} {_h} of {{a}}", T),
            (f"diagonally {_vv} and {_h} of {{a}}", T), (f"{_compass} of {{a}}", H),
            (f"to the {_h} of and {_vw} {{a}}", H), (f"to the {_corner} {_h} of {{a}}", H)]
SELF_MOVES = {
    "left": [("{d} to the left", T), ("{d} left", T), ("left by {d}", T), ("{d} over to the left", T),
             ("to the left by {d}", H), ("{d} further to the left", H)],
    "right": [("{d} to the right", T), ("{d} right", T), ("right by {d}", T), ("{d} over to the right", T),
              ("to the right by {d}", H), ("{d} further to the right", H)],
    "above": [("{d} up", T), ("up {d}", T), ("up by {d}", T), ("{d} upward", T), ("{d} further up", H),
              ("{d} towards the top", H)],
    "below": [("{d} down", T), ("down {d}", T), ("down by {d}", T), ("{d} downward", T), ("{d} lower", H),
              ("{d} towards the bottom", H)],
}
UNITS_X = [("space", T), ("card", T), ("card width", T), ("position", T), ("spot", T), ("column", T),
           ("place", H), ("slot", H)]
UNITS_Y = [("space", T), ("card", T), ("card length", T), ("position", T), ("spot", T), ("row", T),
           ("place", H), ("card height", H)]
AMOUNTS = {0.5: [("half a {u}", T)], 1.0: [("one {u}", T), ("1 {u}", T), ("a {u}", T)],
           1.5: [("one and a half {us}", T), ("1 and a half {us}", T), ("a {u} and a half", H)],
           2.0: [("two {us}", T), ("2 {us}", T)], 2.5: [("two and a half {us}", T), ("2 and a half {us}", T)],
           3.0: [("three {us}", T), ("3 {us}", T)]}
BETWEEN = [("between {a} and {b}", T), ("halfway between {a} and {b}", T), ("midway between {a} and {b}", T),
           ("in between {a} and {b}", T), ("in the middle between {a} and {b}", T), ("centered between {a} and {b}", T),
           ("in the gap between {a} and {b}", H), ("right in between {a} and {b}", H),
           ("exactly halfway between {a} and {b}", H)]
CENTER = [("to the middle of the table", T), ("in the middle of the table", T), ("in the center of the table", T),
          ("to the centre of the board", T), ("at the center of the board", T), ("in the middle of the board", T),
          ("in the very middle of the table", H), ("to the dead center of the board", H)]
CORNER_PLACES = [("in the {v} {h} corner", T), ("to the {v} {h} corner", T),
                 ("into the {v} {h} corner of the table", T),
                 ("in the {v2} {h} corner of the board", T), ("to the {v}-{h} corner", T),
                 ("in the corner at the {v} {h}", H), ("in the {v} {h}-hand corner", H),
                 ("to the {v} {h} corner of the workspace", H)]
EDGE_PLACES = [("at the middle of the {e} edge", T), ("to the middle of the {e} edge of the table", T),
               ("in the center of the {e} edge of the board", T), ("halfway along the {e} edge", H),
               ("at the {e} edge, in the middle", H)]

# ---- sentence frames: (template, held out, kind) with kind "imp" (takes "could you ...") or "decl"
MOVE_FRAMES = [("{v} {c} {t}", T, "imp"), ("{v} {c} so that it is {t}", T, "imp"), ("{v} {c} so it sits {t}", T, "imp"),
               ("{v} {c} so it's {t}", T, "imp"),
               ("take {c} and {v} it {t}", T, "imp"), ("pick up {c} and {v} it {t}", T, "imp"),
               ("{c} should go {t}", T, "decl"), ("{c} should be {t}", T, "decl"), ("i want {c} {t}", T, "decl"),
               ("grab {c} and {v} it {t}", H, "imp"), ("{v} {c} so that it ends up {t}", H, "imp"),
               ("{c} needs to go {t}", H, "decl"), ("{c} {t}", H, "decl")]
STATIC_FRAMES = {"{v} {c} so that it is {t}", "{v} {c} so it sits {t}", "{v} {c} so it's {t}", "{c} should be {t}",
                 "i want {c} {t}",
                 "{v} {c} so that it ends up {t}"}  # read oddly with "two spaces up": not for self moves
LINEUP_FRAMES = [("line up {c} squarely {rel} {a}", T, "imp"), ("line {c} up squarely {rel} {a}", T, "imp"),
                 ("{v} {c} squarely {rel} {a}", T, "imp"), ("align {c} squarely {rel} {a}", H, "imp"),
                 ("line up {c} so it is squarely {rel} {a}", H, "imp")]
SELECT_FRAMES = [("pick up {c}", T, "imp"), ("select {c}", T, "imp"), ("grab {c}", T, "imp"), ("take {c}", T, "imp"),
                 ("lift {c}", T, "imp"), ("point to {c}", T, "imp"), ("touch {c}", T, "imp"),
                 ("show me {c}", T, "imp"), ("find {c}", T, "imp"), ("choose {c}", T, "imp"), ("get {c}", T, "imp"),
                 ("pick {c}", T, "imp"), ("pick {c} up", T, "imp"), ("i want {c}", T, "decl"), ("point at {c}", H, "imp"),
                 ("pick out {c}", H, "imp"), ("lift up {c}", H, "imp"), ("{c} is the one i want", H, "decl")]
MOVE_VERBS = [("move", T), ("put", T), ("place", T), ("slide", T), ("shift", T), ("set", T), ("drag", T),
              ("bring", T), ("position", H), ("relocate", H)]
SELF_VERBS = [("move", T), ("slide", T), ("shift", T), ("nudge", T), ("drag", T), ("push", H)]
POLITE_IMP = [("{s}", T), ("{s}", T), ("{s}", T), ("{s}", T), ("please {s}", T), ("{s} please", T),
              ("could you please {s}", T), ("can you {s}", T), ("would you please {s}", T),
              ("please could you {s}", T), ("i'd like you to {s}", T), ("could you {s}", T), ("{s}, thanks", T),
              ("{s}, thank you", T), ("would you mind {g}", H), ("kindly {s}", H),
              ("if you could {s}, that would be great", H), ("can you please {s} for me", H)]
POLITE_DECL = [("{s}", T), ("{s}", T), ("{s}", T), ("{s}, please", T), ("{s} please", T), ("{s}, thanks", T),
               ("{s}, thank you very much", H)]
FILLERS = [("", T)] * 12 + [("now ", T), ("ok, ", T), ("okay ", T), ("then ", T), ("next, ", T),
                            ("alright, ", T), ("carefully ", T), ("um, ", H), ("hey robot, ", H), ("so, ", H)]
GERUNDS = {"move": "moving", "put": "putting", "place": "placing", "slide": "sliding", "shift": "shifting",
           "set": "setting", "drag": "dragging", "bring": "bringing", "position": "positioning",
           "relocate": "relocating", "take": "taking", "pick": "picking", "grab": "grabbing", "line": "lining",
           "align": "aligning", "select": "selecting", "lift": "lifting", "point": "pointing",
           "touch": "touching", "show": "showing", "find": "finding", "choose": "choosing", "get": "getting",
           "nudge": "nudging", "push": "pushing"}
