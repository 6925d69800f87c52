"""The `dobot` backend: a Dobot Magician through pydobot 1.3.2, without pydobot's defects.

pydobot builds the command messages (PTP moves, pose, queue control, speeds, waits); they go
through cardbot's own transport instead of pydobot's. What that fixes (tests/test_dobot_defects.py
shows each one failing against stock pydobot and passing here):
  - checksum: frames are re-encoded by cardbot.arm.protocol (pydobot's is wrong when the byte
    sum is 0 or 1 modulo 256, and the arm drops such frames);
  - replies: read with a deadline, assembled from any number of reads, checked for length,
    checksum and id (pydobot sleeps 0.1 s and parses whatever `read_all()` returned);
  - waits: poll the queue index and the alarms until a deadline from distance and speed; on an
    alarm, timeout, error or Ctrl-C: force-stop, clear the queue, pump off, raise;
  - suction off sends isCtrlEnabled = 0 (pydobot's suck(False) keeps the pump blowing);
  - queue indices are uint64 little-endian (pydobot unpacks a platform-sized 'L');
  - no fixed sleeps (pydobot sleeps 0.2 s per command) and no pyserial==3.4 requirement.
"""

from __future__ import annotations

import atexit
import math
import signal
import threading
import time
from pathlib import Path

from . import protocol as p
from . import safety
from .base import (Arm, ArmAlarm, ArmDisconnected, ArmError, ArmNotConnected, ArmTimeout, MoveMode, Pose,
                   PortUnavailable)
from .safety import DEFAULT_LIMITS, SafetyLimits

PYDOBOT_VERSION = "1.3.2"  # the adapter below overrides this version's internals
PYSERIAL_REQUIREMENT = ">=3.4"  # what cardbot needs (exclusive=True); pydobot pins ==3.4

_MODES = {"jump": p.PTPMode.JUMP_XYZ, "movj": p.PTPMode.MOVJ_XYZ, "movl": p.PTPMode.MOVL_XYZ}


def check_pydobot_version() -> None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        found = version("pydobot")
    except PackageNotFoundError:
        raise ArmError(f"pydobot is not installed; pip install pydobot=={PYDOBOT_VERSION} --no-deps") from None
    if found != PYDOBOT_VERSION:
        raise ArmError(f"pydobot {found} is installed but the dobot backend is written against "
                       f"{PYDOBOT_VERSION}; pip install pydobot=={PYDOBOT_VERSION} --no-deps")


def _io_errors() -> tuple[type[BaseException], ...]:
    """What a vanished serial device raises: pyserial's error, OS errors, and termios.error
    (pyserial's flush on a hung-up tty raises that one unwrapped)."""
    import serial

    errors: list[type[BaseException]] = [serial.SerialException, OSError]
    try:
        import termios

        errors.append(termios.error)
    except ImportError:
        pass
    return tuple(errors)


class SerialLink:
    """Request/reply over a serial object with deadlines. Thread-safe (one exchange at a time)."""

    def __init__(self, ser, reply_timeout_s: float = 0.5, retries: int = 2):
        self._ser = ser
        self._decoder = p.FrameDecoder()
        self._lock = threading.Lock()
        self.reply_timeout_s = reply_timeout_s
        self.retries = retries
        self.stray_frames = 0  # replies that did not match the request (late, foreign)

    def exchange(self, frame: p.Frame, *, retry: bool = True) -> p.Frame:
        """Send a frame and return its reply. Retries only when `retry` (idempotent commands)."""
        attempts = 1 + (self.retries if retry else 0)
        with self._lock:
            for _ in range(attempts):
                self._write(frame.encode())
                reply = self._read_reply(frame.id, time.monotonic() + self.reply_timeout_s)
                if reply is not None:
                    return reply
        raise ArmTimeout(f"no valid reply to {frame.name()} within {self.reply_timeout_s:.2f} s "
                         f"({attempts} attempt(s), {self._decoder.rejected} bad frame(s) so far); "
                         "check the cable and that the arm is switched on")

    def _write(self, data: bytes) -> None:
        try:
            self._ser.reset_input_buffer()  # stale bytes from an earlier, abandoned exchange
            self._decoder.reset()
            self._ser.write(data)
        except _io_errors() as e:
            raise ArmDisconnected(f"lost the arm while writing: {e}; reconnect the cable") from None

    def _read_reply(self, frame_id: int, deadline: float) -> p.Frame | None:
        while time.monotonic() < deadline:
            try:
                waiting = self._ser.in_waiting
                data = self._ser.read(max(1, waiting))  # returns at once when bytes are there
            except _io_errors() as e:
                raise ArmDisconnected(f"lost the arm while reading: {e}; reconnect the cable") from None
            for reply in self._decoder.feed(data):
                if reply.id == frame_id:
                    return reply
                self.stray_frames += 1
        return None

    def close(self) -> None:
        try:
            self._ser.close()
        except _io_errors():
            pass  # the device is already gone; closing cannot do more


def _pydobot_adapter(link_exchange):
    """A pydobot.Dobot whose message transport is cardbot's. Built lazily (imports pydobot)."""
    from pydobot import Dobot
    from pydobot.message import Message

    class PydobotAdapter(Dobot):
        def __init__(self) -> None:  # no super().__init__: it opens the port and sleeps 1.4 s
            self.lock = threading.Lock()
            self.verbose = False
            self._on = True
            self.ser = None

        def _send_command(self, msg, wait=False):
            if wait:
                raise ArmError("pydobot's wait loop is not used by cardbot (it never times out)")
            msg.refresh()  # resolves enum ids/ctrl; its checksum is recomputed by cardbot
            reply = link_exchange(p.Frame(int(msg.id), int(msg.ctrl), bytes(msg.params)))
            return Message(reply.encode())

        def _send_message(self, msg):
            raise ArmError("pydobot's raw transport is disabled in cardbot")

        def _read_message(self):
            raise ArmError("pydobot's raw transport is disabled in cardbot")

        def _get_queued_cmd_current_index(self):
            reply = link_exchange(p.Frame(p.Cmd.GET_QUEUED_CMD_CURRENT_INDEX, 0))
            return p.unpack_index(reply.params)

    return PydobotAdapter()


class DobotArm(Arm):
    name = "dobot"

    def __init__(self, port: str, *, limits: SafetyLimits = DEFAULT_LIMITS, speed_mm_s: float = 100.0,
                 accel_mm_s2: float = 200.0, reply_timeout_s: float = 0.5, retries: int = 2,
                 poll_s: float = 0.02, lock_dir: Path | None = None, pose_tolerance_mm: float = 2.0):
        self.port = port
        self.limits = limits
        self.speed_mm_s, self.accel_mm_s2 = safety.check_speed(speed_mm_s, accel_mm_s2, limits)
        self.reply_timeout_s, self.retries, self.poll_s = reply_timeout_s, retries, poll_s
        self.lock_dir = lock_dir
        self.pose_tolerance_mm = pose_tolerance_mm
        self.serial_number = ""
        self.alarms_at_connect: frozenset[int] = frozenset()
        self.exit_problems: list[str] = []  # what went wrong while shutting down, for the caller
        self._link: SerialLink | None = None
        self._lock = None
        self._pd = None
        self._last_index: int | None = None

    # ---- connection ----
    @property
    def connected(self) -> bool:
        return self._link is not None

    def connect(self) -> None:
        if self._link is not None:
            return
        check_pydobot_version()
        from .ports import open_exclusive

        ser, self._lock = open_exclusive(self.port, self.lock_dir)
        self._link = SerialLink(ser, self.reply_timeout_s, self.retries)
        self._pd = _pydobot_adapter(self._exchange)
        atexit.register(self._atexit)
        try:
            self.serial_number = self._request(p.Frame(p.Cmd.GET_DEVICE_SN, 0)).params.decode("ascii", "replace")
        except ArmTimeout:
            self._close()
            raise PortUnavailable(f"{self.port} opened but no Dobot answered; is this the arm's port and is "
                                  "the arm switched on? see `cardbot arm ports`") from None
        try:
            self.alarms_at_connect = self.alarms()
            if self.alarms_at_connect:
                self.clear_alarms()
            # take over: whatever an earlier session left running or queued stops here
            self._request(p.Frame(p.Cmd.QUEUED_CMD_FORCE_STOP_EXEC, p.CTRL_RW))
            self._request(p.Frame(p.Cmd.QUEUED_CMD_CLEAR, p.CTRL_RW))
            self._request(p.Frame(p.Cmd.QUEUED_CMD_START_EXEC, p.CTRL_RW))
            self.suction_off()
            self._pd._set_ptp_common_params(velocity=100, acceleration=100)
            self._pd._set_ptp_coordinate_params(velocity=self.speed_mm_s, acceleration=self.accel_mm_s2)
        except BaseException:
            self._close()
            raise

    def disconnect(self) -> None:
        if self._link is None:
            return
        try:
            self.suction_off()
        except ArmError as e:
            self.exit_problems.append(f"could not turn the pump off: {e}")
        self._close()

    def _close(self) -> None:
        if self._link is not None:
            self._link.close()
        if self._lock is not None:
            self._lock.release()
        self._link, self._lock, self._pd = None, None, None
        atexit.unregister(self._atexit)

    def _atexit(self) -> None:
        self.disconnect()

    # ---- transport helpers ----
    def _need(self) -> SerialLink:
        if self._link is None:
            raise ArmNotConnected(f"the {self.name} arm is not connected; call connect() first")
        return self._link

    def _request(self, frame: p.Frame) -> p.Frame:
        """An immediate (not queued) command: idempotent, so retried on a lost reply."""
        return self._need().exchange(frame, retry=True)

    def _exchange(self, frame: p.Frame) -> p.Frame:
        """What pydobot's messages go through. Queued commands are never blindly resent: a lost
        reply is resolved with a probe (see `_enqueue`)."""
        if not frame.queued:
            return self._request(frame)
        return p.Frame(frame.id, frame.ctrl, p.pack_index(self._enqueue(frame)))

    def _enqueue(self, frame: p.Frame) -> int:
        """Queue a command exactly once; return its index. If the reply is lost, queue a 0 ms
        WAIT as a probe: the port is ours alone, so indices are consecutive and the probe's
        index says whether the lost command got in (last + 2) or not (last + 1)."""
        link = self._need()
        try:
            index = p.unpack_index(link.exchange(frame, retry=False).params)
        except ArmTimeout:
            if self._last_index is None:
                raise
            probe = p.unpack_index(link.exchange(p.Frame(p.Cmd.WAIT_CMD, p.CTRL_RW | p.CTRL_QUEUED,
                                                         p.pack_u32(0)), retry=False).params)
            if probe == self._last_index + 2:
                index = self._last_index + 1
            elif probe == self._last_index + 1:
                self._last_index = probe
                index = p.unpack_index(link.exchange(frame, retry=False).params)
            else:
                raise ArmTimeout(f"lost the reply to {frame.name()} and the queue index jumped from "
                                 f"{self._last_index} to {probe}; stop the arm and reconnect") from None
        self._last_index = index
        return index

    # ---- status ----
    def pose(self) -> Pose:
        self._need()
        msg = self._pd._get_pose()
        return Pose(*p.unpack_floats(bytes(msg.params), 8))

    def alarms(self) -> frozenset[int]:
        return p.unpack_alarms(self._request(p.Frame(p.Cmd.GET_ALARMS_STATE, 0)).params)

    def clear_alarms(self) -> None:
        self._request(p.Frame(p.Cmd.CLEAR_ALL_ALARMS_STATE, p.CTRL_RW))

    def queue_index(self) -> int:
        self._need()
        return self._pd._get_queued_cmd_current_index()

    # ---- end effector (immediate, so they work while the queue is stopped) ----
    def _suction(self, enabled: int, sucked: int) -> None:
        self._request(p.Frame(p.Cmd.SUCTION_CUP, p.CTRL_RW, bytes([enabled, sucked])))

    def suction_on(self) -> None:
        self._suction(1, 1)

    def release(self) -> None:
        self._suction(1, 0)

    def suction_off(self) -> None:
        self._suction(0, 0)

    # ---- motion ----
    def stop(self) -> None:
        self._need()
        problems = self._abort()
        if problems:
            raise ArmError("stop was incomplete: " + "; ".join(problems))

    def _abort(self) -> list[str]:
        """Force-stop, clear the queue, pump off, restart the (empty) queue. Best effort: every
        step is tried even if an earlier one failed; returns what failed."""
        problems = []
        steps = [(p.Cmd.QUEUED_CMD_FORCE_STOP_EXEC, b""), (p.Cmd.QUEUED_CMD_CLEAR, b""),
                 (p.Cmd.SUCTION_CUP, b"\x00\x00"), (p.Cmd.QUEUED_CMD_START_EXEC, b"")]
        for cmd, params in steps:
            try:
                self._request(p.Frame(cmd, p.CTRL_RW, params))
            except ArmError as e:
                problems.append(f"{cmd.name}: {e}")
                if isinstance(e, (ArmDisconnected, ArmNotConnected)):
                    break  # no link: the remaining steps cannot reach the arm either
        return problems

    def home(self, timeout_s: float | None = None) -> Pose:
        self._need()
        home = p.unpack_floats(self._request(p.Frame(p.Cmd.HOME_PARAMS, 0)).params, 4)
        here = self.pose()
        travel = math.dist(here.xyz_mm(), home[:3])
        deadline = self._deadline(travel, timeout_s, extra_s=30.0)  # homing also seeks the switches
        index = self._enqueue(p.Frame(p.Cmd.HOME_CMD, p.CTRL_RW | p.CTRL_QUEUED, p.pack_u32(0)))
        self._wait(index, deadline, "homing")
        return self.pose()

    def _deadline(self, distance_mm: float, timeout_s: float | None, extra_s: float = 0.0) -> float:
        if timeout_s is not None:
            return time.monotonic() + timeout_s
        expected = safety.motion_time_s(distance_mm, self.speed_mm_s, self.accel_mm_s2)
        return time.monotonic() + 1.5 * expected + 2.0 + extra_s

    def move_to(self, x_mm: float, y_mm: float, z_mm: float, r_deg: float | None = None, *,
                mode: MoveMode = "movj", timeout_s: float | None = None) -> Pose:
        if mode not in _MODES:
            raise ArmError(f"unknown move mode {mode!r}; use one of {', '.join(_MODES)}")
        here = self.pose()
        r_deg = here.r_deg if r_deg is None else r_deg
        start = (here.x_mm, here.y_mm, here.z_mm, here.r_deg)
        end = (x_mm, y_mm, z_mm, r_deg)
        top = None
        if mode == "jump":
            top = max(self.limits.travel_z_mm, here.z_mm, z_mm)
        safety.check_path(start, end, mode, self.limits, jump_top_z_mm=top)
        distance = math.dist(start[:3], end[:3])
        if top is not None:
            distance = (top - here.z_mm) + math.dist(start[:2], end[:2]) + (top - z_mm)
            height = max(top - max(here.z_mm, z_mm), 0.0)
            self._pd._set_ptp_jump_params(height, top)
        deadline = self._deadline(distance, timeout_s)
        index = None
        try:
            msg = self._pd._set_ptp_cmd(x_mm, y_mm, z_mm, r_deg, mode=_pydobot_mode(mode), wait=False)
            index = p.unpack_index(bytes(msg.params))
        finally:
            if index is None:  # the move may or may not be queued: make sure it does not run
                self._abort()
        self._wait(index, deadline, f"the move to ({x_mm:.1f}, {y_mm:.1f}, {z_mm:.1f})")
        final = self.pose()
        miss = math.dist(final.xyz_mm(), end[:3])
        if miss > self.pose_tolerance_mm:
            raise ArmError(f"the move finished {miss:.1f} mm from its target ({final}); "
                           "check for a collision, then home the arm")
        return final

    def _wait(self, index: int, deadline: float, what: str) -> None:
        """Poll the queue index and the alarms until the command is done or the deadline.
        Whatever ends the wait early (alarm, deadline, lost link, Ctrl-C) stops the arm first."""
        try:
            while True:
                if self.queue_index() >= index:
                    return
                codes = self.alarms()
                if codes:
                    problems = self._abort()
                    self._try_clear_alarms(problems)
                    text = ", ".join(p.alarm_text(c) for c in sorted(codes))
                    raise _Stopped(ArmAlarm(f"the arm raised an alarm during {what}: {text}; it was stopped, "
                                            "its queue cleared and the pump turned off" + _problems(problems),
                                            codes))
                if time.monotonic() > deadline:
                    problems = self._abort()
                    raise _Stopped(ArmTimeout(f"{what} did not finish before its deadline; the arm was "
                                              "stopped, its queue cleared and the pump turned off"
                                              + _problems(problems)))
                time.sleep(self.poll_s)
        except _Stopped as stopped:
            raise stopped.error from None
        except (ArmError, KeyboardInterrupt):
            self._abort()  # a status request failed, or Ctrl-C: stop as far as the link allows
            raise

    def _try_clear_alarms(self, problems: list[str]) -> None:
        try:
            self.clear_alarms()
        except ArmError as e:
            problems.append(f"clearing the alarms: {e}")


class _Stopped(Exception):
    """Carries an error out of the wait loop once the arm has already been stopped."""

    def __init__(self, error: ArmError):
        super().__init__(str(error))
        self.error = error


def _problems(problems: list[str]) -> str:
    return f" (but: {'; '.join(problems)})" if problems else ""


def _pydobot_mode(mode: str):
    from pydobot.enums import PTPMode

    return PTPMode(int(_MODES[mode]))


def exit_on_sigterm() -> None:
    """Make SIGTERM unwind like Ctrl-C does (finally blocks, context managers, atexit run), so
    the pump is turned off when cardbot is killed politely. SIGKILL cannot be caught."""

    def handler(signum, frame):
        raise SystemExit(128 + signum)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)
