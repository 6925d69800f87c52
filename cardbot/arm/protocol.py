"""The Dobot Magician serial protocol: framing, checksums, command ids and parameter codecs.

A frame on the wire (all multi-byte values little-endian):

    0xAA 0xAA | len | id | ctrl | params ... | checksum
    len      = 2 + len(params)                 (id and ctrl count, header and checksum do not)
    ctrl     = bit0 rw (1 = write/set), bit1 isQueued (1 = goes into the arm's command queue)
    checksum = (256 - (id + ctrl + sum(params)) % 256) % 256

pydobot 1.3.2 computes the checksum as `(256 - s) % 255`, which is wrong when s % 256 is 0
(it sends 1 instead of 0) or 1 (it sends 0 instead of 255); see `checksum` below.

Command table (ids checked against pydobot's CommunicationProtocolIDs and against the bytes
pydobot sends, see tests/test_dobot_protocol.py; params are what the request carries, "->"
what the reply carries):

    id   name                       ctrl used   params
    0    GetDeviceSN                0           -> ASCII serial number
    1    SetGetDeviceName           0 / 1       name (ASCII) / -> name
    10   GetPose                    0           -> 8 x float32: x, y, z, r (mm, deg), j1..j4 (deg)
    20   GetAlarmsState             0           -> alarm bit field (16 bytes; bit n = alarm code n)
    21   ClearAllAlarmsState        1           (none)
    30   SetGetHOMEParams           1 / 0       4 x float32 x, y, z, r
    31   SetHOMECmd                 3           uint32 reserved -> uint64 queue index
    62   SetGetEndEffectorSuctionCup 1 / 3 / 0  uint8 isCtrlEnabled, uint8 isSucked
    63   SetGetEndEffectorGripper   1 / 3 / 0   uint8 isCtrlEnabled, uint8 isGripped
    80   SetGetPTPJointParams       1 / 3       8 x float32: velocity j1..j4, acceleration j1..j4
    81   SetGetPTPCoordinateParams  1 / 3       4 x float32: xyz velocity, r velocity, xyz acc, r acc
    82   SetGetPTPJumpParams        1 / 3       2 x float32: jump height, z limit
    83   SetGetPTPCommonParams      1 / 3       2 x float32: velocity ratio, acceleration ratio (%)
    84   SetPTPCmd                  3           uint8 ptpMode, 4 x float32 x, y, z, r -> uint64 index
    110  SetWAITCmd                 3           uint32 milliseconds -> uint64 index
    240  SetQueuedCmdStartExec      1           (none)
    241  SetQueuedCmdStopExec       1           (none)
    242  SetQueuedCmdForceStopExec  1           (none)
    245  SetQueuedCmdClear          1           (none)
    246  GetQueuedCmdCurrentIndex   0           -> uint64 index of the last finished queued command
    247  GetQueuedCmdLeftSpace      0           -> uint32 free queue slots

A queued command (ctrl bit1 set) is answered at once with the 8-byte queue index it was given;
the command runs later, in order, while the queue is started.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

HEADER = b"\xaa\xaa"
MAX_PARAMS = 253  # len is one byte and counts id + ctrl

CTRL_RW = 0x01  # write / set
CTRL_QUEUED = 0x02  # goes into the command queue


class Cmd(enum.IntEnum):
    GET_DEVICE_SN = 0
    DEVICE_NAME = 1
    GET_POSE = 10
    GET_ALARMS_STATE = 20
    CLEAR_ALL_ALARMS_STATE = 21
    HOME_PARAMS = 30
    HOME_CMD = 31
    SUCTION_CUP = 62
    GRIPPER = 63
    PTP_JOINT_PARAMS = 80
    PTP_COORDINATE_PARAMS = 81
    PTP_JUMP_PARAMS = 82
    PTP_COMMON_PARAMS = 83
    PTP_CMD = 84
    WAIT_CMD = 110
    QUEUED_CMD_START_EXEC = 240
    QUEUED_CMD_STOP_EXEC = 241
    QUEUED_CMD_FORCE_STOP_EXEC = 242
    QUEUED_CMD_CLEAR = 245
    GET_QUEUED_CMD_CURRENT_INDEX = 246
    GET_QUEUED_CMD_LEFT_SPACE = 247


class PTPMode(enum.IntEnum):
    JUMP_XYZ = 0  # lift, travel, descend
    MOVJ_XYZ = 1  # joint-interpolated
    MOVL_XYZ = 2  # straight line


class Alarm(enum.IntEnum):
    """The alarm codes cardbot names (the Magician's alarm table, a bit each in GetAlarmsState)."""

    RESET = 0x00
    PLAN_INV_SINGULARITY = 0x10
    PLAN_INV_CALC = 0x11  # target has no inverse-kinematics solution: out of the workspace
    PLAN_INV_LIMIT = 0x12  # solution exists but breaks a joint limit
    MOVE_INV_LIMIT = 0x22
    LOSE_STEP_AXIS1 = 0x50  # a motor lost steps (a collision, a stall)


ALARM_TEXT = {
    Alarm.RESET: "controller was reset",
    Alarm.PLAN_INV_SINGULARITY: "target is a kinematic singularity",
    Alarm.PLAN_INV_CALC: "target is out of the workspace (no inverse kinematics)",
    Alarm.PLAN_INV_LIMIT: "target breaks a joint limit",
    Alarm.MOVE_INV_LIMIT: "a joint limit was reached while moving",
    Alarm.LOSE_STEP_AXIS1: "base motor lost steps (collision or stall)",
}
ALARM_STATE_BYTES = 16


def alarm_text(code: int) -> str:
    try:
        return f"0x{code:02x} {ALARM_TEXT[Alarm(code)]}"
    except (ValueError, KeyError):
        return f"0x{code:02x}"


class FrameError(ValueError):
    """Bytes that cannot be a frame (used by the encoder for bad arguments)."""


def checksum(frame_id: int, ctrl: int, params: bytes) -> int:
    """The protocol's checksum: the two's complement of the byte sum, modulo 256."""
    return (256 - (frame_id + ctrl + sum(params)) % 256) % 256


@dataclass(frozen=True)
class Frame:
    id: int
    ctrl: int = 0
    params: bytes = b""

    @property
    def queued(self) -> bool:
        return bool(self.ctrl & CTRL_QUEUED)

    @property
    def write(self) -> bool:
        return bool(self.ctrl & CTRL_RW)

    def encode(self) -> bytes:
        if not 0 <= self.id <= 255 or not 0 <= self.ctrl <= 255:
            raise FrameError(f"id {self.id} / ctrl {self.ctrl} must each fit one byte")
        if len(self.params) > MAX_PARAMS:
            raise FrameError(f"{len(self.params)} parameter bytes; a frame holds at most {MAX_PARAMS}")
        body = bytes([self.id, self.ctrl]) + bytes(self.params)
        return HEADER + bytes([len(body)]) + body + bytes([checksum(self.id, self.ctrl, self.params)])

    def name(self) -> str:
        try:
            return Cmd(self.id).name
        except ValueError:
            return f"id{self.id}"

    def __str__(self) -> str:
        return f"{self.name()}(ctrl={self.ctrl}, params={self.params.hex(' ') or '-'})"


class FrameDecoder:
    """Incremental decoder: feed it bytes as they arrive (in any split), get whole frames out.

    Garbage, bad lengths and bad checksums are skipped by resynchronising on the next header;
    `rejected` counts the frames thrown away so callers can tell noise from silence.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.rejected = 0

    def feed(self, data: bytes) -> list[Frame]:
        self._buf.extend(data)
        frames: list[Frame] = []
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                # keep a trailing 0xAA: it may be the first half of a header
                del self._buf[: max(0, len(self._buf) - 1)]
                return frames
            del self._buf[:start]
            if len(self._buf) < 3:
                return frames
            length = self._buf[2]
            if length < 2:
                self.rejected += 1
                del self._buf[:1]
                continue
            total = 3 + length + 1
            if len(self._buf) < total:
                return frames
            frame_id, ctrl = self._buf[3], self._buf[4]
            params = bytes(self._buf[5 : 3 + length])
            if self._buf[total - 1] != checksum(frame_id, ctrl, params):
                self.rejected += 1
                del self._buf[:1]  # resync: the real frame may start inside this one
                continue
            del self._buf[:total]
            frames.append(Frame(frame_id, ctrl, params))

    def pending(self) -> int:
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()


# ---- parameter codecs (explicit little-endian, never platform-sized) ----

def pack_floats(*values: float) -> bytes:
    return struct.pack(f"<{len(values)}f", *values)


def unpack_floats(params: bytes, count: int) -> tuple[float, ...]:
    need = 4 * count
    if len(params) < need:
        raise FrameError(f"expected {need} bytes of floats, got {len(params)}")
    return struct.unpack_from(f"<{count}f", params, 0)


def pack_index(index: int) -> bytes:
    return struct.pack("<Q", index)


def unpack_index(params: bytes) -> int:
    """A queue index: uint64 little-endian (pydobot reads a platform-sized 'L')."""
    if len(params) < 8:
        raise FrameError(f"a queue index is 8 bytes, got {len(params)}")
    return struct.unpack_from("<Q", params, 0)[0]


def pack_ptp(mode: int, x: float, y: float, z: float, r: float) -> bytes:
    return bytes([int(mode)]) + pack_floats(x, y, z, r)


def unpack_ptp(params: bytes) -> tuple[int, float, float, float, float]:
    if len(params) < 17:
        raise FrameError(f"a PTP command is 17 bytes, got {len(params)}")
    return (params[0], *unpack_floats(params[1:], 4))


def pack_alarms(codes: set[int] | frozenset[int], size: int = ALARM_STATE_BYTES) -> bytes:
    field = bytearray(size)
    for code in codes:
        field[code // 8] |= 1 << (code % 8)
    return bytes(field)


def unpack_alarms(params: bytes) -> frozenset[int]:
    return frozenset(i * 8 + b for i, byte in enumerate(params) for b in range(8) if byte >> b & 1)


def pack_u32(value: int) -> bytes:
    return struct.pack("<I", value)


def unpack_u32(params: bytes) -> int:
    if len(params) < 4:
        raise FrameError(f"expected 4 bytes, got {len(params)}")
    return struct.unpack_from("<I", params, 0)[0]
