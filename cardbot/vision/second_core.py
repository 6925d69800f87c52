"""One helper thread for the detector, so that a frame uses a second core.

torch's convolutions (the finder network's, the index reader's) and most OpenCV calls release
Python's GIL, so work handed to this thread runs beside the region stages on the caller's
thread: about a fifth less time per frame on a 2-core machine, the same results (see
benchmarks/results/detect_speed.md). With the numpy inference of one-shot commands it saves
nothing (numpy's many small steps hold the GIL), so it is used by default only with torch and
two cores or more; CARDBOT_DETECT_THREADS=1 keeps all the work on the caller's thread, =2 uses
the helper thread whatever the backend.
"""

from __future__ import annotations

import os
import sys
from concurrent.futures import Future, ThreadPoolExecutor

from .. import inference
from ..errors import ConfigError

ENV = "CARDBOT_DETECT_THREADS"
_POOL: dict[int, ThreadPoolExecutor] = {}  # by process: a forked child has no thread of its parent's


def enabled() -> bool:
    """Whether work may go to the helper thread: as CARDBOT_DETECT_THREADS says (1 or 2), else
    with torch inference on two cores or more."""
    value = os.environ.get(ENV, "").strip()
    if value not in ("", "1", "2"):
        raise ConfigError(f"{ENV}={value!r}: use 1 (all detection work on one thread) or 2")
    if value:
        return value == "2"
    return (os.cpu_count() or 1) >= 2 and inference.backend() == "torch"


def submit(fn, *args) -> Future:
    """fn(*args) started on the helper thread; when that is not enabled, run here and now (its
    result or error in the Future all the same, so callers never need a second code path)."""
    if not enabled():
        done: Future = Future()
        try:
            done.set_result(fn(*args))
        except Exception as exc:  # raised by .result(), as from the helper thread
            done.set_exception(exc)
        return done
    pool = _POOL.get(os.getpid())
    if pool is None:
        pool = _POOL[os.getpid()] = ThreadPoolExecutor(max_workers=1, thread_name_prefix="cardbot detect")
    return pool.submit(_one_torch_thread, fn, *args)


def _one_torch_thread(fn, *args):
    # torch's thread count is per thread (OpenMP): a new thread would start one per core and
    # fight the caller's thread for them; this thread is the second core's work
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    return fn(*args)
