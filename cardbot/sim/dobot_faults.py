"""Faults the Dobot simulator can inject, counted so that tests are deterministic.

Each counter is consumed by the next matching frame; `only_ids` restricts the frame-level
faults to some command ids (for example only the reply to SetPTPCmd)."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field


@dataclass
class Faults:
    latency_s: float = 0.0  # delay before every reply (sim time is not scaled for I/O)
    split_reply_bytes: int = 0  # send each reply in chunks of this size (0 = in one write)
    split_gap_s: float = 0.0  # pause between chunks
    drop_requests: int = 0  # next N matching requests are lost on the wire (never executed)
    drop_replies: int = 0  # next N matching requests run but their replies are lost
    corrupt_replies: int = 0  # next N matching replies get one byte flipped
    garbage_before_reply: bytes = b""  # noise written once before the next reply
    alarm_mid_move: int | None = None  # raise this alarm code halfway through the next move
    disconnect_mid_move: bool = False  # power and link drop halfway through the next move
    only_ids: frozenset[int] | None = None  # frame faults apply only to these command ids
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def _matches(self, frame_id: int) -> bool:
        return self.only_ids is None or frame_id in self.only_ids

    def take(self, counter: str, frame_id: int) -> bool:
        """Consume one unit of a counter for this frame id; True if the fault fires."""
        with self._lock:
            if getattr(self, counter) > 0 and self._matches(frame_id):
                setattr(self, counter, getattr(self, counter) - 1)
                return True
            return False

    def take_garbage(self) -> bytes:
        with self._lock:
            noise, self.garbage_before_reply = self.garbage_before_reply, b""
            return noise

    def take_move_fault(self) -> tuple[int | None, bool]:
        """(alarm code or None, disconnect?) for the move that is starting; consumed."""
        with self._lock:
            alarm, drop = self.alarm_mid_move, self.disconnect_mid_move
            self.alarm_mid_move, self.disconnect_mid_move = None, False
            return alarm, drop


def corrupt(data: bytes) -> bytes:
    """Flip bits of one byte inside the frame body so the checksum no longer matches: the top
    byte of the first 4-byte field when there is one (so a client that skips the checksum
    reads a visibly wrong value), else the ctrl byte."""
    if len(data) < 6:
        return bytes(b ^ 0xFF for b in data)
    params = len(data) - 6
    i = 5 + 3 if params >= 4 else 4
    return data[:i] + bytes([data[i] ^ 0x5A]) + data[i + 1 :]
