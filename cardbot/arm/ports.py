"""Serial ports: list them, open one exclusively (pyserial's flock + a lock file in the data
directory, so a second cardbot cannot drive the same arm), and probe whether a Dobot answers."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from ..paths import data_dir
from .base import PortUnavailable

BAUDRATE = 115200
# USB-serial bridges the Magician ships with (Silicon Labs CP210x; CH340 on some boards)
DOBOT_USB_IDS = {(0x10C4, 0xEA60), (0x1A86, 0x7523)}


@dataclass(frozen=True)
class PortInfo:
    device: str
    description: str
    usb_id: str  # "VID:PID" or ""
    likely_dobot: bool  # by USB id only; `probe` asks the device itself


def list_ports() -> list[PortInfo]:
    from serial.tools import list_ports as lp  # lazy: keep pyserial out of non-arm imports

    found = []
    for info in sorted(lp.comports(), key=lambda i: i.device):
        vid, pid = getattr(info, "vid", None), getattr(info, "pid", None)
        usb = f"{vid:04X}:{pid:04X}" if vid is not None and pid is not None else ""
        found.append(PortInfo(info.device, info.description or "", usb, (vid, pid) in DOBOT_USB_IDS))
    return found


class PortLock:
    """An advisory lock file per port in <data dir>/locks, held while the port is open.
    flock is released by the OS however the process ends, so a crash leaves no stale lock."""

    def __init__(self, device: str, lock_dir: Path | None = None):
        name = re.sub(r"[^A-Za-z0-9_.-]", "_", os.path.realpath(device).strip("/")) or "port"
        self.path = (lock_dir or data_dir() / "locks") / f"{name}.lock"
        self._fd: int | None = None

    def acquire(self) -> None:
        try:
            import fcntl
        except ImportError:  # Windows: COM ports are exclusive already
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise PortUnavailable(f"port is busy: another cardbot (pid {holder}) holds {self.path}; "
                                  "stop it first") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock; the file stays for the next user
            self._fd = None


def open_exclusive(device: str, lock_dir: Path | None = None, read_timeout_s: float = 0.02):
    """Open `device` at the Dobot's settings, exclusively. Returns (serial, PortLock)."""
    import serial  # lazy

    if not device:
        raise PortUnavailable("no serial port given; pass --port (see `cardbot arm ports`) or set `port` in settings")
    if not device.upper().startswith("COM") and not os.path.exists(device):
        raise PortUnavailable(f"port {device} not found; is the arm plugged in? see `cardbot arm ports`")
    lock = PortLock(device, lock_dir)
    lock.acquire()
    try:
        ser = serial.Serial(device, baudrate=BAUDRATE, bytesize=serial.EIGHTBITS, parity=serial.PARITY_NONE,
                            stopbits=serial.STOPBITS_ONE, timeout=read_timeout_s, write_timeout=1.0,
                            exclusive=True)
    except (serial.SerialException, OSError, ValueError) as e:
        lock.release()
        busy = "lock" in str(e).lower() or "busy" in str(e).lower()
        what = "is busy (another program holds it)" if busy else "cannot be opened"
        raise PortUnavailable(f"port {device} {what}: {e}") from None
    return ser, lock
