"""Every protocol command against the simulator, over a real pty with pyserial."""

from __future__ import annotations

import math
import time

import pytest
import serial

from cardbot.arm import protocol as p
from cardbot.arm.dobot import SerialLink
from cardbot.sim.dobot_sim import DobotSimulator

C = p.Cmd
Q = p.CTRL_RW | p.CTRL_QUEUED


WATCHDOG_S = 30  # a hang fails the test after this long (see conftest.py)


class Client:
    def __init__(self, port):
        self.ser = serial.Serial(port, 115200, timeout=0.02)
        self.link = SerialLink(self.ser, reply_timeout_s=1.0, retries=0)

    def ask(self, cmd, ctrl=0, params=b""):
        reply = self.link.exchange(p.Frame(int(cmd), ctrl, params))
        assert reply.id == int(cmd) and reply.ctrl == ctrl  # the arm echoes id and ctrl
        return reply.params

    def queue(self, cmd, params=b""):
        return p.unpack_index(self.ask(cmd, Q, params))

    def index(self):
        return p.unpack_index(self.ask(C.GET_QUEUED_CMD_CURRENT_INDEX))

    def pose(self):
        return p.unpack_floats(self.ask(C.GET_POSE), 8)

    def wait_index(self, index, limit_s=10.0):
        end = time.monotonic() + limit_s
        while self.index() < index:
            assert time.monotonic() < end, "queued command never finished"
            time.sleep(0.005)


@pytest.fixture
def sim():
    with DobotSimulator(time_scale=20.0) as s:
        yield s


@pytest.fixture
def client(sim):
    c = Client(sim.port)
    c.ask(C.QUEUED_CMD_START_EXEC, p.CTRL_RW)
    yield c
    c.ser.close()


def test_serial_number_and_name(sim, client):
    assert client.ask(C.GET_DEVICE_SN) == b"SIM-DOBOT-0001"
    assert client.ask(C.DEVICE_NAME) == b"cardbot-sim"
    assert client.ask(C.DEVICE_NAME, p.CTRL_RW, b"bench-arm") == b""
    assert client.ask(C.DEVICE_NAME) == b"bench-arm"


def test_get_pose_reports_position_and_joints(client):
    x, y, z, r, j1, j2, j3, j4 = client.pose()
    assert (x, y, z, r) == (200.0, 0.0, 50.0, 0.0)
    from cardbot.arm import kinematics as kin

    assert kin.forward(j1, j2, j3, j4)[:3] == pytest.approx((x, y, z), abs=1e-3)


def test_alarms_get_and_clear(sim, client):
    assert p.unpack_alarms(client.ask(C.GET_ALARMS_STATE)) == frozenset()
    client.queue(C.PTP_CMD, p.pack_ptp(p.PTPMode.MOVJ_XYZ, 500, 0, 0, 0))  # out of reach
    end = time.monotonic() + 5
    while not p.unpack_alarms(client.ask(C.GET_ALARMS_STATE)):
        assert time.monotonic() < end
        time.sleep(0.005)
    state = client.ask(C.GET_ALARMS_STATE)
    assert len(state) == p.ALARM_STATE_BYTES and p.unpack_alarms(state) == {p.Alarm.PLAN_INV_CALC}
    client.ask(C.CLEAR_ALL_ALARMS_STATE, p.CTRL_RW)
    assert p.unpack_alarms(client.ask(C.GET_ALARMS_STATE)) == frozenset()


def test_joint_limit_alarm_stops_the_queue(sim, client):
    client.queue(C.PTP_CMD, p.pack_ptp(p.PTPMode.MOVJ_XYZ, 90, 0, -60, 0))  # IK ok, j3 beyond 90
    later = client.queue(C.PTP_CMD, p.pack_ptp(p.PTPMode.MOVJ_XYZ, 250, 0, 30, 0))
    end = time.monotonic() + 5
    while not sim.alarms:
        assert time.monotonic() < end
        time.sleep(0.005)
    assert sim.alarms == {p.Alarm.PLAN_INV_LIMIT}
    assert client.index() < later and sim.queue_length == 1 and client.pose()[:3] == (200.0, 0.0, 50.0)


def test_home_params_and_home_command(sim, client):
    client.ask(C.HOME_PARAMS, p.CTRL_RW, p.pack_floats(240, 20, 40, 5))
    assert p.unpack_floats(client.ask(C.HOME_PARAMS), 4) == (240, 20, 40, 5)
    client.wait_index(client.queue(C.HOME_CMD, p.pack_u32(0)))
    assert client.pose()[:4] == pytest.approx((240, 20, 40, 5), abs=1e-3)


@pytest.mark.parametrize("cmd", [C.SUCTION_CUP, C.GRIPPER])
def test_end_effectors_set_get_immediate_and_queued(sim, client, cmd):
    for state in (b"\x01\x01", b"\x01\x00", b"\x00\x00"):
        assert client.ask(cmd, p.CTRL_RW, state) == b""
        assert client.ask(cmd) == state
    client.wait_index(client.queue(cmd, b"\x01\x01"))
    assert client.ask(cmd) == b"\x01\x01"


def test_suction_pump_and_hook(sim, client):
    seen = []
    sim.on_suction_change = lambda pose, holding: seen.append((pose, holding))
    client.ask(C.SUCTION_CUP, p.CTRL_RW, b"\x01\x01")
    assert sim.pump_on and sim.holding
    client.ask(C.SUCTION_CUP, p.CTRL_RW, b"\x01\x00")  # release: valve blows, pump still on
    assert sim.pump_on and not sim.holding
    client.ask(C.SUCTION_CUP, p.CTRL_RW, b"\x00\x00")
    assert not sim.pump_on
    assert seen == [((200.0, 0.0, 50.0, 0.0), True), ((200.0, 0.0, 50.0, 0.0), False)]
    assert [(e.pump_on, e.holding) for e in sim.suction_events] == [(True, True), (True, False), (False, False)]


@pytest.mark.parametrize("cmd,count", [(C.PTP_JOINT_PARAMS, 8), (C.PTP_COORDINATE_PARAMS, 4),
                                       (C.PTP_JUMP_PARAMS, 2), (C.PTP_COMMON_PARAMS, 2)])
def test_ptp_params_roundtrip(client, cmd, count):
    values = tuple(float(10 + i) for i in range(count))
    assert client.ask(cmd, p.CTRL_RW, p.pack_floats(*values)) == b""
    assert p.unpack_floats(client.ask(cmd), count) == values
    queued = tuple(v + 1 for v in values)
    client.wait_index(client.queue(cmd, p.pack_floats(*queued)))
    assert p.unpack_floats(client.ask(cmd), count) == queued


def _sample_move(client, sim, mode, target):
    """Send one PTP command and sample the pose while it runs."""
    index = client.queue(C.PTP_CMD, p.pack_ptp(mode, *target))
    samples = []
    while client.index() < index:
        samples.append(client.pose()[:3])
    samples.append(client.pose()[:3])
    return samples


def _off_line(point, a, b):
    ab = [q - p_ for p_, q in zip(a, b)]
    ap = [q - p_ for p_, q in zip(a, point)]
    t = max(0.0, min(1.0, sum(u * v for u, v in zip(ab, ap)) / sum(u * u for u in ab)))
    return math.dist(point, [p_ + t * u for p_, u in zip(a, ab)])


def test_movl_is_straight_movj_is_not_and_both_take_time():
    with DobotSimulator(time_scale=1.0) as sim:  # real speed, so there is time to sample
        client = Client(sim.port)
        client.ask(C.QUEUED_CMD_START_EXEC, p.CTRL_RW)
        a, b = (200.0, 0.0, 50.0), (200.0, 150.0, 50.0)
        line = _sample_move(client, sim, p.PTPMode.MOVL_XYZ, (*b, 0.0))
        assert len(line) > 5 and line[-1] == pytest.approx(b, abs=1e-3)
        assert max(_off_line(s, a, b) for s in line) < 0.01
        joint = _sample_move(client, sim, p.PTPMode.MOVJ_XYZ, (*a, 0.0))
        assert len(joint) > 5 and joint[-1] == pytest.approx(a, abs=1e-3)
        assert max(_off_line(s, b, a) for s in joint) > 5.0  # an arc around the base, not a chord
        client.ser.close()


def test_jump_lifts_to_the_jump_height():
    with DobotSimulator(time_scale=2.0) as sim:
        client = Client(sim.port)
        client.ask(C.QUEUED_CMD_START_EXEC, p.CTRL_RW)
        client.ask(C.PTP_JUMP_PARAMS, p.CTRL_RW, p.pack_floats(30.0, 200.0))
        path = _sample_move(client, sim, p.PTPMode.JUMP_XYZ, (250.0, 60.0, 20.0, 0.0))
        assert max(s[2] for s in path) == pytest.approx(80.0, abs=2.0)  # max(50, 20) + 30
        assert path[-1] == pytest.approx((250.0, 60.0, 20.0), abs=1e-3)
        client.ser.close()


def test_wait_command_holds_the_queue(sim, client):
    wait = client.queue(C.WAIT_CMD, p.pack_u32(2000))  # 2 s of arm time = 0.1 s at 20x
    after = client.queue(C.PTP_CMD, p.pack_ptp(p.PTPMode.MOVL_XYZ, 210, 0, 50, 0))
    assert after == wait + 1
    assert client.index() < wait
    client.wait_index(after)
    assert client.pose()[0] == pytest.approx(210.0)


def test_queue_start_stop_clear_and_left_space(sim):
    client = Client(sim.port)  # the queue starts stopped, as on the arm
    space = p.unpack_u32(client.ask(C.GET_QUEUED_CMD_LEFT_SPACE))
    first = client.queue(C.PTP_CMD, p.pack_ptp(p.PTPMode.MOVL_XYZ, 220, 0, 50, 0))
    second = client.queue(C.PTP_CMD, p.pack_ptp(p.PTPMode.MOVL_XYZ, 240, 0, 50, 0))
    assert second == first + 1
    assert p.unpack_u32(client.ask(C.GET_QUEUED_CMD_LEFT_SPACE)) == space - 2
    assert client.index() < first and not sim.moving
    client.ask(C.QUEUED_CMD_STOP_EXEC, p.CTRL_RW)
    client.ask(C.QUEUED_CMD_START_EXEC, p.CTRL_RW)
    client.wait_index(second)
    assert client.pose()[0] == pytest.approx(240.0)
    # StopExec lets the running command finish and holds the rest
    third = client.queue(C.PTP_CMD, p.pack_ptp(p.PTPMode.MOVL_XYZ, 250, 50, 50, 0))
    fourth = client.queue(C.PTP_CMD, p.pack_ptp(p.PTPMode.MOVL_XYZ, 250, -50, 50, 0))
    while not sim.moving and client.index() < third:
        time.sleep(0.001)
    client.ask(C.QUEUED_CMD_STOP_EXEC, p.CTRL_RW)
    client.wait_index(third)
    assert sim.queue_length == 1 and client.index() == third and client.index() < fourth
    client.ask(C.QUEUED_CMD_CLEAR, p.CTRL_RW)
    assert sim.queue_length == 0 and p.unpack_u32(client.ask(C.GET_QUEUED_CMD_LEFT_SPACE)) == space
    client.ser.close()


def test_force_stop_halts_mid_motion():
    with DobotSimulator(time_scale=1.0) as sim:
        client = Client(sim.port)
        client.ask(C.QUEUED_CMD_START_EXEC, p.CTRL_RW)
        index = client.queue(C.PTP_CMD, p.pack_ptp(p.PTPMode.MOVL_XYZ, 200, 150, 50, 0))
        while client.pose()[1] < 20:
            time.sleep(0.002)
        client.ask(C.QUEUED_CMD_FORCE_STOP_EXEC, p.CTRL_RW)
        stopped = client.pose()[:3]
        assert not sim.moving and 20 <= stopped[1] < 150
        assert client.index() < index and client.pose()[:3] == stopped
        client.ser.close()


def test_current_index_is_uint64():
    sim = DobotSimulator(time_scale=20.0, start_index=2**40).start()  # as after a very long uptime
    client = Client(sim.port)
    client.ask(C.QUEUED_CMD_START_EXEC, p.CTRL_RW)
    index = client.queue(C.WAIT_CMD, p.pack_u32(0))
    assert index == 2**40 + 1
    client.wait_index(index)
    assert len(client.ask(C.GET_QUEUED_CMD_CURRENT_INDEX)) == 8 and client.index() == 2**40 + 1
    client.ser.close()
    sim.stop()


def test_bad_checksum_is_dropped_silently(sim, client):
    bad = bytearray(p.Frame(C.GET_POSE, 0).encode())
    bad[-1] ^= 1
    client.ser.write(bytes(bad))
    time.sleep(0.05)
    assert client.ser.in_waiting == 0 and sim.rejected_frames == 1
    assert client.pose()[0] == 200.0  # and the next good frame is answered
