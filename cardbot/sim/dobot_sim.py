"""A Dobot Magician emulator on a pseudo-terminal, speaking the real serial protocol.

Any Dobot client (cardbot's backend, stock pydobot) opens `sim.port` like a USB serial port.
The emulator answers every frame as the Magician does (see cardbot/arm/protocol.py for the
command table), runs queued commands in order with motion that takes time (trapezoidal
profile from distance, speed and acceleration), refuses unreachable targets with the
out-of-workspace / joint-limit alarm and stops its queue, drops frames whose checksum is
wrong (silently, like the arm), and injects faults from cardbot/sim/dobot_faults.py.

Suction cup: isCtrlEnabled=0 turns the pump off; isCtrlEnabled=1 runs the pump and
isSucked picks the valve: 1 holds, 0 blows (releases) with the pump still running.
`on_suction_change(pose_mm, holding)` is called whenever holding starts or stops, with the
cup's pose (x, y, z, r) in the arm frame, so a virtual tabletop can pick up and drop cards
(it runs on the simulator's thread: keep it short). `suction_events` keeps the same history.

Queue index semantics: each queued command gets the next index (uint64) in its reply;
GetQueuedCmdCurrentIndex returns the index of the last queued command that finished.
"""

from __future__ import annotations

import collections
import math
import os
import select
import threading
import time
import tty
from dataclasses import dataclass
from typing import Callable

from ..arm import kinematics as kin
from ..arm import protocol as p
from ..arm.safety import motion_time_s
from .dobot_faults import Faults, corrupt

QUEUE_CAPACITY = 32


@dataclass(frozen=True)
class SuctionEvent:
    time_s: float  # simulator clock
    pose_mm: tuple[float, float, float, float]  # x, y, z (mm), r (deg) of the cup
    pump_on: bool
    holding: bool


@dataclass
class _Leg:
    start: tuple[float, float, float, float]
    end: tuple[float, float, float, float]
    duration_s: float
    joint_space: bool

    def at(self, t: float) -> tuple[float, float, float, float]:
        s = 1.0 if self.duration_s <= 0 else min(1.0, max(0.0, t / self.duration_s))
        if self.joint_space:
            ja, jb = kin.inverse(*self.start).as_tuple(), kin.inverse(*self.end).as_tuple()
            return kin.forward(*(a + (b - a) * s for a, b in zip(ja, jb)))
        return tuple(a + (b - a) * s for a, b in zip(self.start, self.end))  # type: ignore[return-value]


@dataclass
class _Running:
    index: int
    legs: list[_Leg]
    started_s: float
    fault_alarm: int | None = None
    fault_disconnect: bool = False

    @property
    def duration_s(self) -> float:
        return sum(leg.duration_s for leg in self.legs)

    def pose_at(self, now_s: float) -> tuple[float, float, float, float]:
        t = now_s - self.started_s
        for leg in self.legs:
            if t <= leg.duration_s:
                return leg.at(t)
            t -= leg.duration_s
        return self.legs[-1].end


class DobotSimulator:
    """Start with `start()` (or as a context manager); `port` is then the pty path to open."""

    def __init__(self, *, time_scale: float = 1.0, faults: Faults | None = None,
                 serial_number: str = "SIM-DOBOT-0001", device_name: str = "cardbot-sim",
                 home_mm: tuple[float, float, float, float] = (200.0, 0.0, 50.0, 0.0),
                 start_index: int = 0, max_radius_mm: float | None = None,
                 on_suction_change: Callable[[tuple[float, float, float, float], bool], None] | None = None):
        self.time_scale = time_scale  # >1 runs motion faster than the real arm
        self.faults = faults or Faults()
        self.serial_number = serial_number
        self.device_name = device_name
        self.max_radius_mm = max_radius_mm  # emulate a longer tool / an obstacle: refuse beyond it
        self.on_suction_change = on_suction_change
        self.suction_events: list[SuctionEvent] = []
        self.log: list[tuple[float, p.Frame]] = []  # every valid frame received, with sim time
        self.received = bytearray()  # every byte received, valid or not
        self.port = ""
        self.disconnected = False
        self._lock = threading.RLock()
        self._pose = home_mm
        self._home_params = home_mm
        self._alarms: set[int] = set()
        self._queue: collections.deque[tuple[int, p.Frame]] = collections.deque()
        self._exec = False  # the queue runs only after StartExec, as on the arm
        self._stop_after_current = False
        self._running: _Running | None = None
        self._wait_until: tuple[int, float] | None = None
        self._next_index = start_index
        self._current_index = start_index
        self._suction = (0, 0)  # (isCtrlEnabled, isSucked)
        self._gripper = (0, 0)
        self._joint_params = p.pack_floats(*([200.0] * 8))
        self._coord_params = (200.0, 200.0, 200.0, 200.0)  # xyz v, r v, xyz a, r a
        self._jump_params = (20.0, 100.0)  # jump height, z limit
        self._common_params = (100.0, 100.0)  # velocity %, acceleration %
        self._decoder = p.FrameDecoder()
        self._outbox: list[tuple[float, bytes]] = []  # (monotonic due time, bytes)
        self._master = -1
        self._slave = -1
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._t0 = time.monotonic()

    # ---- lifecycle ----
    def start(self) -> "DobotSimulator":
        """Open a fresh pty and run. After stop() it may start again (state is kept, like an
        arm that stays powered while its cable is replugged); the port path changes."""
        self._stopping.clear()
        self.disconnected = False
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line editing, 8-bit clean
        self.port = os.ttyname(self._slave)
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._loop, name="dobot-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for fd in (self._master, self._slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass  # already closed by a simulated disconnect
        self._master = self._slave = -1
        self.port = ""

    def __enter__(self) -> "DobotSimulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- state seen from outside (tests, the virtual tabletop) ----
    def now_s(self) -> float:
        return (time.monotonic() - self._t0) * self.time_scale

    @property
    def pose_mm(self) -> tuple[float, float, float, float]:
        with self._lock:
            return self._current_pose()

    @property
    def pump_on(self) -> bool:
        with self._lock:
            return bool(self._suction[0])

    @property
    def holding(self) -> bool:
        with self._lock:
            return self._suction == (1, 1)

    @property
    def alarms(self) -> frozenset[int]:
        with self._lock:
            return frozenset(self._alarms)

    @property
    def moving(self) -> bool:
        with self._lock:
            return self._running is not None

    @property
    def queue_length(self) -> int:
        with self._lock:
            return len(self._queue)

    @property
    def current_index(self) -> int:
        with self._lock:
            return self._current_index

    @property
    def rejected_frames(self) -> int:
        return self._decoder.rejected

    def commands(self, cmd_id: int | None = None) -> list[p.Frame]:
        with self._lock:
            return [f for _, f in self.log if cmd_id is None or f.id == cmd_id]

    # ---- the loop: I/O, replies due, motion ----
    def _loop(self) -> None:
        while not self._stopping.is_set() and not self.disconnected:
            timeout = 0.005
            with self._lock:
                if self._outbox:
                    timeout = max(0.0, min(timeout, min(d for d, _ in self._outbox) - time.monotonic()))
            try:
                readable, _, _ = select.select([self._master], [], [], timeout)
                if readable:
                    data = os.read(self._master, 4096)
                    self._on_bytes(data)
            except OSError:
                # the client side went away while we held no slave (cannot happen while
                # we keep our own slave fd open) or a simulated disconnect closed the master
                if self.disconnected or self._stopping.is_set():
                    return
                time.sleep(0.01)
            with self._lock:
                self._tick()
                self._flush_outbox()

    def _on_bytes(self, data: bytes) -> None:
        with self._lock:
            self.received.extend(data)
            for frame in self._decoder.feed(data):
                if self.faults.take("drop_requests", frame.id):
                    continue
                self.log.append((self.now_s(), frame))
                reply = self._handle(frame)
                if reply is None or self.faults.take("drop_replies", frame.id):
                    continue
                self._send(reply.encode(), frame.id)

    def _send(self, data: bytes, frame_id: int) -> None:
        if self.faults.take("corrupt_replies", frame_id):
            data = corrupt(data)
        data = self.faults.take_garbage() + data
        due = time.monotonic() + self.faults.latency_s
        size = self.faults.split_reply_bytes
        if size <= 0:
            self._outbox.append((due, data))
            return
        for i in range(0, len(data), size):
            self._outbox.append((due + (i // size) * self.faults.split_gap_s, data[i : i + size]))

    def _flush_outbox(self) -> None:
        now = time.monotonic()
        due = [item for item in self._outbox if item[0] <= now]
        if not due:
            return
        self._outbox = [item for item in self._outbox if item[0] > now]
        for _, chunk in sorted(due, key=lambda item: item[0]):
            try:
                os.write(self._master, chunk)
            except OSError:
                return

    # ---- command handling ----
    def _handle(self, frame: p.Frame) -> p.Frame | None:
        C = p.Cmd
        echo = lambda params=b"": p.Frame(frame.id, frame.ctrl, params)  # noqa: E731
        if frame.queued:
            if len(self._queue) >= QUEUE_CAPACITY:
                return None  # the arm does not answer while its queue is full
            self._next_index += 1
            self._queue.append((self._next_index, frame))
            return echo(p.pack_index(self._next_index))
        fid = frame.id
        if fid == C.GET_DEVICE_SN:
            return echo(self.serial_number.encode("ascii"))
        if fid == C.DEVICE_NAME:
            if frame.write:
                self.device_name = frame.params.decode("ascii", "replace")
                return echo()
            return echo(self.device_name.encode("ascii"))
        if fid == C.GET_POSE:
            pose = self._current_pose()
            try:
                joints = kin.inverse(*pose).as_tuple()
            except kin.NoSolution:
                joints = (0.0, 0.0, 0.0, 0.0)
            return echo(p.pack_floats(*pose, *joints))
        if fid == C.GET_ALARMS_STATE:
            return echo(p.pack_alarms(self._alarms))
        if fid == C.CLEAR_ALL_ALARMS_STATE:
            self._alarms.clear()
            return echo()
        if fid == C.QUEUED_CMD_START_EXEC:
            self._exec, self._stop_after_current = True, False
            return echo()
        if fid == C.QUEUED_CMD_STOP_EXEC:
            self._stop_after_current = True  # finish the running command, then pause
            if self._running is None:
                self._exec = False
            return echo()
        if fid == C.QUEUED_CMD_FORCE_STOP_EXEC:
            self._halt()
            self._exec = False
            return echo()
        if fid == C.QUEUED_CMD_CLEAR:
            self._queue.clear()
            return echo()
        if fid == C.GET_QUEUED_CMD_CURRENT_INDEX:
            return echo(p.pack_index(self._current_index))
        if fid == C.GET_QUEUED_CMD_LEFT_SPACE:
            return echo(p.pack_u32(QUEUE_CAPACITY - len(self._queue)))
        if fid in (C.HOME_PARAMS, C.SUCTION_CUP, C.GRIPPER, C.PTP_JOINT_PARAMS, C.PTP_COORDINATE_PARAMS,
                   C.PTP_JUMP_PARAMS, C.PTP_COMMON_PARAMS):
            if frame.write:
                self._apply_setting(frame)
                return echo()
            return echo(self._read_setting(fid))
        return echo()  # an id the emulator does not model: acknowledged, no effect

    def _apply_setting(self, frame: p.Frame) -> None:
        C, fid, params = p.Cmd, frame.id, frame.params
        if fid == C.HOME_PARAMS:
            self._home_params = p.unpack_floats(params, 4)
        elif fid == C.SUCTION_CUP:
            self._set_suction((params[0], params[1]) if len(params) >= 2 else (0, 0))
        elif fid == C.GRIPPER:
            self._gripper = (params[0], params[1]) if len(params) >= 2 else (0, 0)
        elif fid == C.PTP_JOINT_PARAMS:
            self._joint_params = bytes(params[:32])
        elif fid == C.PTP_COORDINATE_PARAMS:
            self._coord_params = p.unpack_floats(params, 4)
        elif fid == C.PTP_JUMP_PARAMS:
            self._jump_params = p.unpack_floats(params, 2)
        elif fid == C.PTP_COMMON_PARAMS:
            self._common_params = p.unpack_floats(params, 2)

    def _read_setting(self, fid: int) -> bytes:
        C = p.Cmd
        return {
            C.HOME_PARAMS: lambda: p.pack_floats(*self._home_params),
            C.SUCTION_CUP: lambda: bytes(self._suction),
            C.GRIPPER: lambda: bytes(self._gripper),
            C.PTP_JOINT_PARAMS: lambda: self._joint_params,
            C.PTP_COORDINATE_PARAMS: lambda: p.pack_floats(*self._coord_params),
            C.PTP_JUMP_PARAMS: lambda: p.pack_floats(*self._jump_params),
            C.PTP_COMMON_PARAMS: lambda: p.pack_floats(*self._common_params),
        }[fid]()

    def _set_suction(self, state: tuple[int, int]) -> None:
        state = (1 if state[0] else 0, 1 if state[1] else 0)
        was_holding = self._suction == (1, 1)
        self._suction = state
        holding = state == (1, 1)
        pose = self._current_pose()
        self.suction_events.append(SuctionEvent(self.now_s(), pose, bool(state[0]), holding))
        if holding != was_holding and self.on_suction_change is not None:
            self.on_suction_change(pose, holding)

    # ---- the queue and motion ----
    def _current_pose(self) -> tuple[float, float, float, float]:
        if self._running is not None:
            return self._running.pose_at(self.now_s())
        return self._pose

    def _halt(self) -> None:
        """Stop where the arm is now (force-stop, alarm, power loss)."""
        if self._running is not None:
            self._pose = self._running.pose_at(self.now_s())
        self._running = None
        self._wait_until = None

    def _tick(self) -> None:
        now = self.now_s()
        running = self._running
        if running is not None:
            elapsed = now - running.started_s
            if (running.fault_alarm is not None or running.fault_disconnect) and elapsed >= running.duration_s / 2:
                self._halt()
                self._exec = False
                if running.fault_disconnect:
                    self._power_loss()
                    return
                self._alarms.add(running.fault_alarm)
                return
            if elapsed >= running.duration_s:
                self._pose = running.legs[-1].end
                self._running = None
                self._finish(running.index)
        if self._wait_until is not None and now >= self._wait_until[1]:
            index, self._wait_until = self._wait_until[0], None
            self._finish(index)
        while self._exec and self._running is None and self._wait_until is None and self._queue:
            index, frame = self._queue.popleft()
            self._execute(index, frame, now)

    def _finish(self, index: int) -> None:
        self._current_index = index
        if self._stop_after_current:
            self._exec, self._stop_after_current = False, False

    def _power_loss(self) -> None:
        self._set_suction((0, 0))  # no power, no pump
        self.disconnected = True
        try:
            os.close(self._master)
        except OSError:
            pass
        self._master = -1

    def _execute(self, index: int, frame: p.Frame, now: float) -> None:
        C = p.Cmd
        if frame.id == C.PTP_CMD:
            mode, *target = p.unpack_ptp(frame.params)
            self._start_motion(index, int(mode), tuple(target), now)
        elif frame.id == C.HOME_CMD:
            self._start_motion(index, p.PTPMode.MOVJ_XYZ, tuple(self._home_params), now)
        elif frame.id == C.WAIT_CMD:
            self._wait_until = (index, now + p.unpack_u32(frame.params) / 1000.0)
        else:  # settings and end effectors can be queued too: they take effect in order
            if frame.write and frame.id in (C.HOME_PARAMS, C.SUCTION_CUP, C.GRIPPER, C.PTP_JOINT_PARAMS,
                                            C.PTP_COORDINATE_PARAMS, C.PTP_JUMP_PARAMS, C.PTP_COMMON_PARAMS):
                self._apply_setting(frame)
            self._finish(index)

    def _reach_alarm(self, target: tuple[float, float, float, float]) -> int | None:
        if self.max_radius_mm is not None and math.hypot(target[0], target[1]) > self.max_radius_mm:
            return p.Alarm.PLAN_INV_CALC
        try:
            joints = kin.inverse(*target)
        except kin.NoSolution:
            return p.Alarm.PLAN_INV_CALC
        return p.Alarm.PLAN_INV_LIMIT if kin.joint_violation(joints) else None

    def _start_motion(self, index: int, mode: int, target: tuple[float, ...], now: float) -> None:
        start = self._pose
        target = tuple(float(v) for v in target)  # type: ignore[assignment]
        if mode not in (p.PTPMode.JUMP_XYZ, p.PTPMode.MOVJ_XYZ, p.PTPMode.MOVL_XYZ):
            self._alarms.add(p.Alarm.PLAN_INV_CALC)  # modes in joint space are not emulated
            self._exec = False
            return
        alarm = self._reach_alarm(target)  # type: ignore[arg-type]
        if alarm is not None:
            self._alarms.add(alarm)
            self._exec = False  # the arm stops its queue on a planning alarm
            return
        speed = self._coord_params[0] * self._common_params[0] / 100.0
        accel = self._coord_params[2] * self._common_params[1] / 100.0
        speed, accel = max(speed, 1e-3), max(accel, 1e-3)

        def leg(a, b, joint_space=False):
            return _Leg(a, b, motion_time_s(math.dist(a[:3], b[:3]), speed, accel), joint_space)

        if mode == p.PTPMode.JUMP_XYZ:
            height, z_limit = self._jump_params
            top = max(start[2], target[2]) + height
            top = max(min(top, z_limit), start[2], target[2])
            up, over = (start[0], start[1], top, start[3]), (target[0], target[1], top, target[3])
            legs = [leg(start, up), leg(up, over), leg(over, target)]
        else:
            joint_space = mode == p.PTPMode.MOVJ_XYZ and self._reach_alarm(start) is None
            legs = [leg(start, target, joint_space)]
        alarm_code, drop = self.faults.take_move_fault()
        self._running = _Running(index, legs, now, alarm_code, drop)


def run_standalone(sim: DobotSimulator, announce: Callable[[str], None], link: str | None = None) -> None:
    """Run until interrupted (Ctrl-C / SIGTERM raising KeyboardInterrupt or SystemExit)."""
    sim.start()
    try:
        if link:
            if os.path.islink(link):
                os.unlink(link)
            os.symlink(sim.port, link)
        announce(sim.port)
        while not sim.disconnected:
            time.sleep(0.2)
    finally:
        if link and os.path.islink(link):
            os.unlink(link)
        sim.stop()
