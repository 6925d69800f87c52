"""Framing, checksum and parameter codecs; the command table checked against pydobot."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cardbot.arm import protocol as p


def test_checksum_makes_the_byte_sum_zero():
    for total in range(512):
        frame_id, ctrl = total % 256, 0
        params = bytes([total // 256])
        assert (frame_id + ctrl + sum(params) + p.checksum(frame_id, ctrl, params)) % 256 == 0


def test_encode_layout():
    data = p.Frame(p.Cmd.PTP_CMD, 3, p.pack_ptp(p.PTPMode.MOVL_XYZ, 200, 0, 50, 0)).encode()
    assert data[:2] == b"\xaa\xaa" and data[2] == 2 + 17 and data[3] == 84 and data[4] == 3
    assert data[5] == 2 and struct.unpack("<4f", data[6:22]) == (200.0, 0.0, 50.0, 0.0)
    assert (sum(data[3:-1]) + data[-1]) % 256 == 0
    with pytest.raises(p.FrameError):
        p.Frame(1, 0, bytes(254)).encode()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 255), st.integers(0, 3), st.binary(max_size=40)), min_size=1, max_size=5),
       st.integers(1, 7), st.binary(max_size=6))
def test_decoder_reassembles_any_split_and_skips_noise(frames, chunk, noise):
    wanted = [p.Frame(i, c, b) for i, c, b in frames]
    stream = noise.replace(b"\xaa", b"") + b"".join(f.encode() for f in wanted)
    decoder = p.FrameDecoder()
    got = []
    for i in range(0, len(stream), chunk):
        got.extend(decoder.feed(stream[i : i + chunk]))
    assert got == wanted


def test_decoder_rejects_a_bad_checksum_and_resyncs():
    good = p.Frame(10, 0).encode()
    bad = bytearray(p.Frame(20, 0, b"\x01\x02").encode())
    bad[-1] ^= 0xFF
    decoder = p.FrameDecoder()
    assert decoder.feed(bytes(bad) + good) == [p.Frame(10, 0)]
    assert decoder.rejected == 1


def test_codecs_are_little_endian_and_fixed_size():
    assert p.pack_index(2**40 + 3) == (2**40 + 3).to_bytes(8, "little")
    assert p.unpack_index(p.pack_index(2**63 + 1)) == 2**63 + 1
    with pytest.raises(p.FrameError):
        p.unpack_index(b"\x01\x02\x03\x04")
    assert p.unpack_alarms(p.pack_alarms({0x11, 0x50, 0})) == {0x11, 0x50, 0}
    assert len(p.pack_alarms(set())) == p.ALARM_STATE_BYTES
    assert p.unpack_ptp(p.pack_ptp(1, 1.5, -2.5, 3.0, 4.0)) == (1, 1.5, -2.5, 3.0, 4.0)
    assert "out of the workspace" in p.alarm_text(0x11) and p.alarm_text(0x99) == "0x99"


def test_ids_match_pydobot():
    from pydobot.enums.CommunicationProtocolIDs import CommunicationProtocolIDs as Ids

    pairs = {"GET_SET_DEVICE_SN": p.Cmd.GET_DEVICE_SN, "GET_SET_DEVICE_NAME": p.Cmd.DEVICE_NAME,
             "GET_POSE": p.Cmd.GET_POSE, "GET_ALARMS_STATE": p.Cmd.GET_ALARMS_STATE,
             "CLEAR_ALL_ALARMS_STATE": p.Cmd.CLEAR_ALL_ALARMS_STATE, "SET_GET_HOME_PARAMS": p.Cmd.HOME_PARAMS,
             "SET_HOME_CMD": p.Cmd.HOME_CMD, "SET_GET_END_EFFECTOR_SUCTION_CUP": p.Cmd.SUCTION_CUP,
             "SET_GET_END_EFFECTOR_GRIPPER": p.Cmd.GRIPPER, "SET_GET_PTP_JOINT_PARAMS": p.Cmd.PTP_JOINT_PARAMS,
             "SET_GET_PTP_COORDINATE_PARAMS": p.Cmd.PTP_COORDINATE_PARAMS,
             "SET_GET_PTP_JUMP_PARAMS": p.Cmd.PTP_JUMP_PARAMS, "SET_GET_PTP_COMMON_PARAMS": p.Cmd.PTP_COMMON_PARAMS,
             "SET_PTP_CMD": p.Cmd.PTP_CMD, "SET_QUEUED_CMD_START_EXEC": p.Cmd.QUEUED_CMD_START_EXEC,
             "SET_QUEUED_CMD_STOP_EXEC": p.Cmd.QUEUED_CMD_STOP_EXEC, "SET_QUEUED_CMD_CLEAR": p.Cmd.QUEUED_CMD_CLEAR,
             "GET_QUEUED_CMD_CURRENT_INDEX": p.Cmd.GET_QUEUED_CMD_CURRENT_INDEX}
    for name, cmd in pairs.items():
        assert Ids[name].value == int(cmd), name
    from pydobot.enums import PTPMode

    assert [PTPMode.JUMP_XYZ.value, PTPMode.MOVJ_XYZ.value, PTPMode.MOVL_XYZ.value] == [0, 1, 2]


class _Capture:
    """Stands in for pydobot's serial port to capture the exact bytes it would send."""

    def __init__(self):
        self.sent = []

    def write(self, data):
        self.sent.append(bytes(data))

    def read_all(self):
        return p.Frame(0, 0, bytes(32)).encode()  # any reply long enough; pydobot does not check it


def _pydobot_bytes(call):
    from pydobot import Dobot
    import pydobot.dobot as pd

    bot = Dobot.__new__(Dobot)
    bot.ser, bot.verbose, bot.lock = _Capture(), False, __import__("threading").Lock()
    saved = pd.time.sleep
    pd.time.sleep = lambda s: None  # pydobot's fixed sleeps are irrelevant to the bytes
    try:
        call(bot)
    finally:
        pd.time.sleep = saved
    return bot.ser.sent


def test_pydobot_messages_match_the_table_when_its_checksum_is_right():
    from pydobot.enums import PTPMode

    cases = [
        (lambda b: b._get_pose(), p.Frame(10, 0)),
        (lambda b: b._set_queued_cmd_start_exec(), p.Frame(240, 1)),
        (lambda b: b._set_queued_cmd_stop_exec(), p.Frame(241, 1)),
        (lambda b: b._set_queued_cmd_clear(), p.Frame(245, 1)),
        (lambda b: b._get_queued_cmd_current_index(), p.Frame(246, 0)),
        (lambda b: b._set_end_effector_suction_cup(True), p.Frame(62, 3, b"\x01\x01")),
        (lambda b: b._set_end_effector_gripper(True), p.Frame(63, 3, b"\x01\x01")),
        (lambda b: b._set_ptp_coordinate_params(200, 150), p.Frame(81, 3, p.pack_floats(200, 200, 150, 150))),
        (lambda b: b._set_ptp_jump_params(10, 200), p.Frame(82, 3, p.pack_floats(10, 200))),
        (lambda b: b._set_ptp_common_params(100, 90), p.Frame(83, 3, p.pack_floats(100, 90))),
        (lambda b: b._set_ptp_joint_params(*[200.0] * 8), p.Frame(80, 3, p.pack_floats(*[200.0] * 8))),
        (lambda b: b._set_ptp_cmd(210, 5, 20, 0, PTPMode.MOVJ_XYZ, False),
         p.Frame(84, 3, p.pack_ptp(1, 210, 5, 20, 0))),
        (lambda b: b._set_wait_cmd(250), p.Frame(110, 3, p.pack_u32(250))),
    ]
    for call, frame in cases:
        sent = _pydobot_bytes(call)
        assert sent[0] == frame.encode(), frame
