"""The Assistant pipeline in process: stages, the SimWorld loop, an arm alarm mid-move."""

import dataclasses

import numpy as np

import pytest

from cardbot.arm import protocol as p
from cardbot.arm.base import ArmAlarm
from cardbot.assistant import Assistant, AssistantConfig, default_weights_path, virtual_calibration
from cardbot.errors import BadInput
from cardbot.sim.dobot_faults import Faults
from cardbot.sim.tabletop import default_camera, reachable_deal
from test_say_cli import WEIGHTS, needs_weights

INSTRUCTION = "move the 5 a little to the right"


@pytest.fixture()
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("CARDBOT_HOME", str(tmp_path))
    monkeypatch.delenv("CARDBOT_CALIBRATION", raising=False)


def test_default_weights_prefer_the_cards_model(tmp_path, monkeypatch):
    import cardbot.assistant as a

    monkeypatch.setattr(a, "weights_dir", lambda: tmp_path)
    assert default_weights_path().name == "blocks-lang-unet.pt"
    (tmp_path / "cardbot-lang-unet.pt").write_bytes(b"x")
    assert default_weights_path().name == "cardbot-lang-unet.pt"


def test_virtual_calibration_matches_the_camera():
    cam = default_camera()
    cal = virtual_calibration(cam)
    pts_mm = [[0.0, 0.0], [100.0, -50.0], [-200.0, 120.0]]
    assert cal.px_to_table(cam.table_to_image(pts_mm)).ravel() == pytest.approx(np.ravel(pts_mm), abs=0.05)
    # the arm stands 225 mm below the table centre, facing +y: table (0, 0) is arm (225, 0)
    assert cal.table_to_arm_mm([[0.0, 0.0]])[0] == pytest.approx([225.0, 0.0])


def test_reachable_deal_stays_in_the_task_area():
    cam = default_camera()
    cal = virtual_calibration(cam)
    for seed in (1, 2, 3):
        scene = reachable_deal(seed, cal, cam)
        assert scene.cards
        for c in scene.cards:
            assert abs(c.center_mm[0]) <= 110 + 15 and abs(c.center_mm[1]) <= 60 + 15


def _chosen_move(bot):
    """A card of the deal and a free, reachable spot chosen here (not by the model): one of the
    deal's layout slots no card lies on, so plan -> execute -> verify is tested whatever the
    weights predict."""
    from cardbot.assistant import Pick, Place

    dets = [d for d in bot.detect(bot.capture()) if d.card != "unknown"]
    i = 0
    pick = Pick(dets[i].card, dets[i].center_px, dets[i].center_mm, 1.0, i)
    px, py = bot.calibration.pitch_mm
    slots = [(x * px, y * py / 2) for x in (-1, 0, 1) for y in (-1, 1)]
    target_mm = next(s for s in slots if all(np.hypot(*np.subtract(s, d.center_mm)) > 40 for d in dets))
    tpx = bot.calibration.table_to_px([target_mm])[0]
    return dets, pick, Place((0.0, 0.0), target_mm, (float(tpx[0]), float(tpx[1])), 1.0)


@needs_weights
def test_stages_in_dry_run(home):
    with Assistant(AssistantConfig(camera="sim:8", weights=str(WEIGHTS))) as bot:
        with pytest.raises(BadInput):
            bot.say("   ")
        from cardbot.planner import card_name

        code = next(d.card for d in bot.detect(bot.capture()) if d.card != "unknown")
        r = bot.say(f"move the {card_name(code)} up")
        assert r.pick is None or r.pick.card == code
        assert r.model.heat_start.shape == (13, 13)
        assert r.model.attention.shape[0] == bot.loaded.model.config.heads == len(r.model.head_names)
        assert ("second anchor" in r.model.head_names) == bot.loaded.model.config.second_anchor
        assert r.result["moved"] is False and any("dry run" in n for n in r.notes)
        with pytest.raises(dataclasses.FrozenInstanceError):
            r.refusal = "x"


@needs_weights
def test_plan_execute_verify_in_the_sim_world(home):
    with Assistant(AssistantConfig(camera="sim:8", arm="sim", weights=str(WEIGHTS))) as bot:
        dets, pick, place = _chosen_move(bot)
        bot.connect_arm()
        plan = bot.plan(pick, place, dets, "move the 5 there")
        assert plan.place_mm == pytest.approx(place.target_mm)
        res = bot.execute(plan)
        assert res.ok and res.steps_done == 7
        truth = {c.code: c.center_mm for c in bot.world.scene.cards}
        assert truth[pick.card] == pytest.approx(place.target_mm, abs=1.5)  # the card really is there
        v = bot.verify(plan)
        # verify measures with the detector, so its error includes the detector's (a few mm here)
        assert v.found and v.error_mm == pytest.approx(np.hypot(*np.subtract(v.center_mm, place.target_mm)))
        assert v.error_mm < 10.0, v


@needs_weights
def test_a_corner_of_the_table_is_the_corner_of_the_task_area_and_the_arm_puts_the_card_there(home):
    """The model's "top left corner" is the corner of its 12-pitch board, half a metre past the arm's
    reach; the assistant puts it in the corner of the calibration's task area (less its margin), and
    the simulated arm really moves the card there."""
    from cardbot.interpret import PLACE_MARGIN_MM
    from cardbot.planner import card_name

    with Assistant(AssistantConfig(camera="sim", weights=str(WEIGHTS))) as bot:  # dry run: every card
        area = np.asarray(bot.calibration.task_area_mm)
        lo, hi = area.min(axis=0), area.max(axis=0)
        codes = [d.card for d in bot.detect(bot.capture()) if d.card != "unknown"]
        results = [bot.say(f"put the {card_name(c)} in the top left corner") for c in codes]
    assert all(r.place is not None and r.place.on_table and r.place.by_anchor for r in results), \
        [r.refusal for r in results]
    for r in results:
        assert r.place.target_mm == pytest.approx((lo[0] + PLACE_MARGIN_MM, hi[1] - PLACE_MARGIN_MM), abs=1e-6)
        assert r.refusal is None or r.refusal_kind == "plan:stack", r.refusal  # never "outside the task area"
    planned = next((r for r in results if r.refusal is None), None)
    assert planned is not None, "the corner is covered on this deal for every card"
    with Assistant(AssistantConfig(camera="sim", arm="sim", weights=str(WEIGHTS))) as bot:  # the same deal
        done = bot.say(planned.instruction)
        assert done.result["moved"] is True and done.result["ok"], (done.refusal, done.result)
        truth = {c.code: c.center_mm for c in bot.world.scene.cards}
    assert truth[planned.pick.card] == pytest.approx(planned.place.target_mm, abs=1.5)


@needs_weights
def test_alarm_mid_move_stops_and_reports(home):
    with Assistant(AssistantConfig(camera="sim:8", arm="sim", weights=str(WEIGHTS))) as bot:
        dets, pick, place = _chosen_move(bot)
        bot.connect_arm()
        plan = bot.plan(pick, place, dets, "move the 5 there")
        bot.world.simulator.faults = Faults(alarm_mid_move=p.Alarm.LOSE_STEP_AXIS1)
        res = bot.execute(plan)
        assert not res.ok and res.error_type == "ArmAlarm" and "alarm" in res.error
        assert not bot.world.simulator.pump_on  # stopped, pump off


def test_alarm_at_connect_refuses_before_anything(home, monkeypatch):
    """Isolates connect_arm's check (the real backend clears alarms it finds at connect)."""
    bot = Assistant(AssistantConfig(arm="dobot"))

    class AlarmedArm:
        connected = True

        def alarms(self):
            return frozenset({p.Alarm.LOSE_STEP_AXIS1})

    bot.arm = AlarmedArm()
    with pytest.raises(ArmAlarm, match="in alarm"):
        bot.connect_arm()


@needs_weights
def test_camera_gone_mid_run_is_one_clear_error_and_nothing_moves(home, tmp_path):
    """A folder camera whose images vanish between two instructions (a camera unplugged)."""
    import cv2

    from cardbot.calibration import virtual_tabletop_calibration_path
    from cardbot.camera import CameraUnavailable
    from cardbot.sim.tabletop import random_scene, render

    folder = tmp_path / "frames"
    folder.mkdir()
    cam = default_camera()
    for k in range(2):
        cv2.imwrite(str(folder / f"{k}.png"), render(random_scene(8, layout="scatter"), cam, seed=k).image_bgr)
    cfg = AssistantConfig(camera=str(folder), weights=str(WEIGHTS),
                          calibration=str(virtual_tabletop_calibration_path()))
    with Assistant(cfg) as bot:
        first = bot.say(INSTRUCTION)
        assert first.detections and first.result["moved"] is False
        for image in folder.iterdir():
            image.unlink()
        with pytest.raises(CameraUnavailable, match=str(folder.name)):
            bot.say(INSTRUCTION)


@needs_weights
def test_an_anchor_end_place_is_used_as_it_is_and_an_end_map_place_is_squared_up(home):
    """A point 0.15 pitch off "one space left of card 0": from the end map (a cell plus an offset) it
    is squared up to that spot; from the anchor end (cards' positions plus steps, exact) it stands."""
    from dataclasses import replace

    from cardbot import interpret as ip
    from cardbot.assistant import ModelOutput

    with Assistant(AssistantConfig(camera="sim", weights=str(WEIGHTS))) as bot:
        dets = bot.detect(bot.capture())
        pitch_mm = bot.calibration.pitch_mm
        centers_mm = np.array([d.center_mm for d in dets])
        positions = ip.board_positions(centers_mm, pitch_mm)
        grid = bot.loaded.model.config.grid()

        def peak(xy_board):  # a heat map with all its mass on the cell nearest the point
            ys, xs = grid.centres_y_np(), grid.centres_x_np()
            heat = np.zeros((len(ys), len(xs)))
            heat[np.abs(ys - xy_board[1]).argmin(), np.abs(xs - xy_board[0]).argmin()] = 1.0
            return heat

        spot_mm = centers_mm[0] - [pitch_mm[0], 0.0]
        near_mm = spot_mm + [0.15 * pitch_mm[0], 0.0]
        near_board = tuple(ip.board_positions(near_mm[None], pitch_mm)[0])
        by_anchor = ModelOutput(tuple(positions[1]), near_board, np.zeros((7, 3)), peak(positions[1]),
                                peak(near_board), positions, end_mass=0.95)
        _, exact = bot.interpret(by_anchor, dets)
        _, squared = bot.interpret(replace(by_anchor, end_mass=None), dets)
    assert exact.by_anchor and exact.aligned_mm == 0.0 and exact.target_mm == pytest.approx(tuple(near_mm), abs=1e-6)
    assert not squared.by_anchor and 0.0 < squared.aligned_mm <= 0.15 * pitch_mm[0] + 1e-6
    assert squared.target_mm == pytest.approx(tuple(spot_mm), abs=1e-6)


@needs_weights
def test_an_unsure_place_is_refused_with_the_models_own_confidence(home):
    """The anchor end's confidence reaches interpret: the same instruction plans with the threshold at
    0 and is refused as place_unsure with it above 1, nothing moved."""
    from cardbot.planner import card_name

    with Assistant(AssistantConfig(camera="sim:8", weights=str(WEIGHTS), min_place_confidence=0.0)) as bot:
        codes = [d.card for d in bot.detect(bot.capture()) if d.card != "unknown"]
        tries = [f"move the {card_name(c)} one space {way}" for c in codes for way in ("up", "down", "left", "right")]
        results = ((t, bot.say(t)) for t in tries)
        instruction, sure = next(((t, r) for t, r in results if r.refusal is None), (None, None))
    assert sure is not None, "no one-space move on this deal plans at all"
    assert sure.place is not None and sure.place.by_anchor
    with Assistant(AssistantConfig(camera="sim:8", weights=str(WEIGHTS), min_place_confidence=1.01)) as bot:
        unsure = bot.say(instruction)
    assert unsure.refusal_kind == "place_unsure" and "sure of its best spot" in unsure.refusal
    assert unsure.result["moved"] is False


def test_head_names_follow_the_second_anchor():
    from cardbot.model.runtime import head_names
    from cardbot.ui import attention_text

    assert head_names(4) == ("start object", "anchor object", "relation 1", "relation 2")
    assert head_names(7, second_anchor=True) == ("start object", "anchor object", "second anchor", "relation 1",
                                                 "relation 2", "relation 3", "relation 4")
    att = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=float)  # (heads, T)
    shown = attention_text(["move", "the", "5"], att, head_names(5, second_anchor=True)).plain
    assert "second anchor: '5'" in shown and "relation 2: 'the'" in shown
