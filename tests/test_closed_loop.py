"""The closed loop: trials the arm can reach, the whole chain with the simulated Dobot, honest scoring."""

import dataclasses

import numpy as np
import pytest

from cardbot.closed_loop import ClosedLoop, TrialResult, summarise

WATCHDOG_S = 240


@pytest.fixture(scope="module")
def loop():
    with ClosedLoop(seed=3) as cl:
        yield cl


def test_trials_are_reachable_visible_and_deterministic(loop):
    trials = [loop.maker.make(i, loop.seed) for i in range(12) if i % 10 != 9]
    assert [t.instruction for t in trials] == [loop.maker.make(i, loop.seed).instruction for i in range(12) if i % 10 != 9]
    for t in trials:
        assert 2 <= len(t.cards) <= 6 and t.moved in [c.code for c in t.cards]
        start = next(c.position_board for c in t.cards if c.code == t.moved)
        assert loop.maker.reachable(start) and loop.maker.reachable(t.end_board)
        assert all(loop.maker.in_view(c.position_board) for c in t.cards)
        assert max(abs(np.subtract(start, t.end_board))) >= 0.05  # a real move
    assert len({t.instruction for t in trials}) == len(trials)


def test_blocks_sentences_come_on_their_own_world_moved_into_the_task_area(loop, shared_dir):
    """A Blocks world is shifted by whole pitches so its move fits the task area; the cards in view
    are dealt (apart enough to be told apart), and every card the sentence names is among them."""
    from cardbot.data.cards_blocks import blocks_as_cards
    from cardbot.data.cards_world import PITCH
    from cardbot.language import tokenize

    records, _ = blocks_as_cards(shared_dir / "data" / "blocks" / "trainset.json.gz")
    saved, loop.maker.blocks = loop.maker.blocks, records
    try:
        trials = [loop.maker.make(i, loop.seed) for i in range(3, 80, 4) if i % 10 != 9]
    finally:
        loop.maker.blocks = saved
    blocks = [t for t in trials if t.source == "blocks"]
    assert len(blocks) >= 5, [t.source for t in trials]
    for t in blocks:
        start = next(c.position_board for c in t.cards if c.code == t.moved)
        shifts = [np.subtract(start, r.start_board) for r in records if r.instruction == t.instruction
                  and np.allclose(np.subtract(t.end_board, r.end_board), np.subtract(start, r.start_board), atol=1e-5)]
        assert shifts, t.instruction  # its world's move, shifted
        assert np.allclose(shifts[0] / PITCH, np.round(shifts[0] / PITCH), atol=1e-4)  # by whole pitches
        assert loop.maker.reachable(start) and loop.maker.reachable(t.end_board)
        assert all(loop.maker.in_view(c.position_board) for c in t.cards)
        assert not loop.maker._crowded([c.position_board for c in t.cards])
        named = {x.number for x in tokenize(t.instruction) if x.is_reference and x.number is not None}
        assert named <= {int(c.code[:-1]) for c in t.cards if c.code[:-1].isdigit()}


def test_the_dealt_cards_are_where_the_calibration_says(loop):
    """Dealing goes board -> calibrated table -> arm -> true table: the detector, through the
    calibration, must see each card at its board position (a frame mix-up would show here)."""
    trial = loop.maker.make(0, loop.seed)
    loop._deal(trial)
    frame = loop.assistant.capture()
    dets = loop.assistant.detect(frame)
    pitch = np.asarray(loop.calibration.pitch_mm)
    for c in trial.cards:
        want_mm = np.asarray(c.position_board) * 6.0 * pitch
        near = min(dets, key=lambda d: np.hypot(*(np.asarray(d.center_mm) - want_mm)))
        assert np.hypot(*(np.asarray(near.center_mm) - want_mm)) < 2.0


def test_a_trial_runs_the_whole_chain_and_is_scored_from_the_truth(loop):
    r = loop.run_trial(loop.maker.make(1, loop.seed))
    assert r.outcome in ("placed", "refused")
    if r.outcome == "placed":
        final = next(c for c in reversed(loop.world.scene.cards) if c.code == r.trial.moved) if r.right_card else None
        if final is not None:
            target = loop._true_table(r.trial.end_board)[0]
            assert r.error_mm == pytest.approx(float(np.hypot(*(np.asarray(final.center_mm) - target))))
    else:
        assert r.refusal and r.refusal_kind
    assert r.trial.kind in ("rel", "between", "place", "self")


def test_impossible_instructions_are_refused(loop):
    """Trial 9 names a card that is not on the table, or one that two cards fit: say must refuse it."""
    trial = loop.maker.make(9, loop.seed)
    assert trial.impossible and trial.moved == ""
    r = loop.run_trial(trial)
    assert r.outcome == "refused", (trial.instruction, r)
    assert not r.right_card and trial.kind == "impossible"
    assert r.refusal_kind in ("card_not_seen", "ambiguous", "pick_unsure"), r


def test_summary_counts():
    from cardbot.closed_loop import Trial

    t = Trial(0, "cards-heldout", "x", (), "3h", (0.0, 0.0))
    between = dataclasses.replace(t, kind="between")
    rs = [TrialResult(t, "placed", picked="3h", error_mm=2.0), TrialResult(t, "placed", picked="3h", error_mm=12.0),
          TrialResult(between, "placed", picked="4h", error_mm=1.0),
          TrialResult(between, "refused", refusal="no", refusal_kind="pick_unsure"),
          TrialResult(t, "refused", picked="3h", refusal="that spot is outside the task area",  # chose, never picked
                      refusal_kind="plan:task_area"),
          TrialResult(dataclasses.replace(t, source="blocks"), "fault", fault="arm"),
          TrialResult(dataclasses.replace(t, moved="", impossible="no card fits"), "refused", refusal="not there",
                      refusal_kind="card_not_seen"),
          TrialResult(dataclasses.replace(t, moved="", impossible="two fit"), "refused", refusal="too far",
                      refusal_kind="plan:task_area")]  # refused, but not because two cards fit
    s = summarise(rs)
    assert (s.trials, s.refusals, s.faults, s.moved_wrongly) == (6, 2, 1, 2)  # 12 mm off, and the wrong card
    assert s.pick_rate == pytest.approx(2 / 6) and s.place_within_10mm == pytest.approx(1 / 6)
    assert s.median_error_mm == pytest.approx(7.0)  # right card only: 2 and 12
    assert s.by_source["blocks"]["trials"] == 1 and (s.impossible, s.impossible_refused) == (2, 2)
    assert s.impossible_refused_rightly == 1
    assert s.by_kind["between"] == {"trials": 2, "right_card": 0, "within_10mm": 0, "refused": 1}
    assert s.refusal_kinds == {"pick_unsure": 1, "plan:task_area": 1}  # the impossible one's refusal is not counted
