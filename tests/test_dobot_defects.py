"""Each pydobot 1.3.2 defect, as one scenario run against stock pydobot (shown to fail) and
against cardbot's dobot backend (shown to pass), both talking to the simulator over a pty."""

from __future__ import annotations

import struct
import threading
import time

import pytest

from cardbot.arm import protocol as p
from cardbot.arm.base import ArmAlarm
from cardbot.arm.dobot import PYSERIAL_REQUIREMENT, DobotArm
from cardbot.sim.dobot_faults import Faults
from cardbot.sim.dobot_sim import DobotSimulator

pydobot = pytest.importorskip("pydobot")


WATCHDOG_S = 40  # a hang fails the test after this long (see conftest.py)


@pytest.fixture
def make_arm(tmp_path):
    arms = []

    def make(sim, **kw):
        arm = DobotArm(sim.port, lock_dir=tmp_path, **kw)
        arm.connect()
        arms.append(arm)
        return arm

    yield make
    for arm in arms:
        arm.disconnect()


def _until(condition, limit_s=5.0):
    end = time.monotonic() + limit_s
    while not condition():
        assert time.monotonic() < end, "condition never became true"
        time.sleep(0.005)


def _stock(sim):
    return pydobot.Dobot(sim.port)  # its constructor spends 1.4 s in fixed sleeps


# ---- 1. checksum wrong when the byte sum is 0 or 1 modulo 256 ----

def _pydobot_checksum(frame_id, ctrl, params):
    from pydobot.message import Message

    msg = Message()
    msg.id, msg.ctrl, msg.params = frame_id, ctrl, bytearray(params)
    return msg.bytes()[-1]


def test_checksum_defect_in_isolation():
    wrong = [s for s in range(256) if _pydobot_checksum(s, 0, b"") != p.checksum(s, 0, b"")]
    assert wrong == [0, 1]  # 2 sums in 256: about 1 frame in 128 is corrupted by pydobot


def _target_with_byte_sum(residue):
    for tenth in range(2000, 2600):
        x = tenth / 10
        if (84 + 3 + sum(p.pack_ptp(2, x, 0.0, 30.0, 0.0))) % 256 == residue:
            return x
    raise AssertionError("no such target")


@pytest.mark.parametrize("residue", [0, 1])
def test_checksum_stock_move_is_silently_dropped_cardbot_moves(make_arm, residue):
    x = _target_with_byte_sum(residue)
    frame = p.Frame(84, 3, p.pack_ptp(2, x, 0.0, 30.0, 0.0))
    assert _pydobot_checksum(frame.id, frame.ctrl, frame.params) != frame.encode()[-1]  # the wrong byte
    with DobotSimulator(time_scale=10) as sim:
        bot = _stock(sim)
        assert bot.move_to(x, 0.0, 30.0, 0.0) is None  # no error reported ...
        assert sim.rejected_frames == 1 and not sim.commands(84)  # ... yet the arm never got it
        assert bot.pose()[:3] == (200.0, 0.0, 50.0)
        bot.close()
    with DobotSimulator(time_scale=10) as sim:
        arm = make_arm(sim)
        pose = arm.move_to(x, 0.0, 30.0, 0.0, mode="movl")
        assert pose.x_mm == pytest.approx(x, abs=1e-3) and sim.rejected_frames == 0
        assert sim.commands(84)[-1] == frame


# ---- 2. replies read with read_all() after a fixed 0.1 s, unchecked ----

FOREIGN = p.Frame(p.Cmd.GET_ALARMS_STATE, 0, bytes(16)).encode()
READ_FAULTS = {
    "slow reply": Faults(latency_s=0.15),
    "split reply": Faults(split_reply_bytes=4, split_gap_s=0.04),
    "corrupted reply": Faults(corrupt_replies=1),
    "foreign frame first": Faults(garbage_before_reply=FOREIGN),
}


def _stock_pose_outcome(bot, true_pose):
    try:
        got = bot.pose()
    except (AttributeError, struct.error, IndexError, TypeError):
        return "crashed"
    return "ok" if got[:4] == pytest.approx(true_pose, abs=1e-3) else "wrong values"


@pytest.mark.parametrize("fault", list(READ_FAULTS))
def test_reads_stock_fails_cardbot_reads_the_reply(make_arm, fault):
    true_pose = (200.0, 0.0, 50.0, 0.0)
    with DobotSimulator() as sim:
        bot = _stock(sim)
        sim.faults = READ_FAULTS[fault]
        assert _stock_pose_outcome(bot, true_pose) in ("crashed", "wrong values")
        bot.close()
    with DobotSimulator() as sim:
        arm = make_arm(sim)
        sim.faults = READ_FAULTS[fault]
        assert (arm.pose().x_mm, arm.pose().y_mm, arm.pose().z_mm, arm.pose().r_deg) == true_pose


# ---- 3. move_to(wait=True) waits forever on an alarm ----

def test_alarm_stock_waits_forever_cardbot_raises_and_recovers(make_arm):
    target = (260.0, 0.0, 30.0, 0.0)  # inside cardbot's limits; this arm's tool only reaches 230 mm
    with DobotSimulator(time_scale=10, max_radius_mm=230) as sim:
        bot = _stock(sim)
        outcome = {}

        def run():
            try:
                bot.move_to(*target, wait=True)
                outcome["returned"] = True
            except Exception as e:  # the thread ends when the simulator goes away
                outcome["error"] = e

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        thread.join(3.0)
        assert thread.is_alive() and not outcome  # still waiting, 3 s after the alarm
        assert sim.alarms == {p.Alarm.PLAN_INV_CALC}
    thread.join(5.0)
    assert not thread.is_alive() and "returned" not in outcome
    with DobotSimulator(time_scale=10, max_radius_mm=230) as sim:
        arm = make_arm(sim)
        arm.suction_on()
        with pytest.raises(ArmAlarm, match="out of the workspace") as info:
            arm.move_to(*target)
        assert info.value.codes == {p.Alarm.PLAN_INV_CALC}
        assert not sim.moving and sim.queue_length == 0 and not sim.pump_on and not sim.alarms
        assert arm.move_to(220.0, 0.0, 30.0).x_mm == pytest.approx(220.0)  # usable afterwards


# ---- 4. suck(False) leaves the pump running ----

def test_suction_off_stock_leaves_pump_on_cardbot_turns_it_off(make_arm):
    with DobotSimulator(time_scale=10) as sim:
        bot = _stock(sim)
        bot.suck(True)
        bot.suck(False)
        _until(lambda: len(sim.suction_events) == 2)  # its commands are queued
        assert sim.pump_on and not sim.holding  # blowing, not off
        bot.close()
    with DobotSimulator(time_scale=10) as sim:
        arm = make_arm(sim)
        arm.suction_on()
        assert sim.pump_on and sim.holding
        arm.suction_off()
        assert not sim.pump_on
        arm.release()  # what suck(False) really does has its own name
        assert sim.pump_on and not sim.holding


# ---- 5. queue index read with a platform-sized 'L' ----

def _long_is_4_bytes(real_unpack_from):
    """struct.unpack_from as on a platform whose C long is 4 bytes (Windows, 32-bit Raspberry
    Pi OS): native formats with 'L' read 4 bytes. Explicit-size formats ('<Q') are unchanged."""

    def unpack_from(fmt, buffer, offset=0):
        if isinstance(fmt, str) and fmt[:1] not in "<>=!":
            fmt = fmt.replace("L", "I")
        return real_unpack_from(fmt, buffer, offset)

    return unpack_from


def test_queue_index_stock_truncates_cardbot_reads_uint64(make_arm, monkeypatch):
    start = 2**32 + 5
    monkeypatch.setattr(struct, "unpack_from", _long_is_4_bytes(struct.unpack_from))
    with DobotSimulator(time_scale=10, start_index=start) as sim:
        bot = _stock(sim)
        _until(lambda: sim.queue_length == 0)  # its constructor queued four settings
        truth = sim.current_index
        assert truth > 2**32 and bot._get_queued_cmd_current_index() == truth - 2**32  # high half lost
        bot.close()
    with DobotSimulator(time_scale=10, start_index=start) as sim:
        arm = make_arm(sim)
        assert arm.queue_index() >= start  # connect queued a few speed settings already
        arm.move_to(230.0, 0.0, 40.0)
        assert arm.queue_index() > start and sim.current_index == arm.queue_index()


# ---- 6. the pyserial==3.4 pin, and 0.2 s of sleeps per command ----

def test_pyserial_pin_stock_excludes_newer_pyserial_cardbot_does_not():
    from importlib.metadata import requires

    import serial
    from packaging.requirements import Requirement

    stock = next(Requirement(r) for r in requires("pydobot") if r.lower().startswith("pyserial"))
    assert not stock.specifier.contains("3.5")  # pip must downgrade pyserial to install it
    ours = Requirement("pyserial" + PYSERIAL_REQUIREMENT)
    assert ours.specifier.contains("3.5") and ours.specifier.contains("3.4")
    assert ours.specifier.contains(serial.__version__)


def test_sleeps_stock_sleeps_per_command_cardbot_does_not(make_arm, monkeypatch):
    real_sleep = time.sleep
    slept = []

    def recording_sleep(seconds):
        if threading.current_thread() is threading.main_thread():
            slept.append(seconds)
        real_sleep(seconds)

    with DobotSimulator(time_scale=10) as sim:
        bot = _stock(sim)
        monkeypatch.setattr(time, "sleep", recording_sleep)
        bot.pose()
        bot.suck(True)
        assert sum(slept) == pytest.approx(0.4)  # 0.2 s of fixed sleeps per command
        monkeypatch.setattr(time, "sleep", real_sleep)
        bot.close()
    slept.clear()
    with DobotSimulator(time_scale=10) as sim:
        arm = make_arm(sim)
        monkeypatch.setattr(time, "sleep", recording_sleep)
        arm.pose()
        arm.suction_on()
        assert slept == []
