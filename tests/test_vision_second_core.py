"""The detector's second thread: when it is used, that it changes no result, that its errors
reach the caller, and that a forked process gets a working thread of its own."""

from __future__ import annotations

import multiprocessing
import threading

import numpy as np
import pytest

from cardbot.errors import ConfigError
from cardbot.vision import second_core
from cardbot.vision.detector import detect
from nets import dev_frame


@pytest.mark.parametrize("value,cores,backend,want", [
    ("1", 8, "torch", False), ("2", 1, "numpy", True), ("", 2, "torch", True), ("", 1, "torch", False),
    ("", 2, "numpy", False), (" 2 ", 4, "torch", True)])
def test_the_setting_the_cores_and_the_backend_decide(monkeypatch, value, cores, backend, want):
    monkeypatch.setenv(second_core.ENV, value)
    monkeypatch.setenv("CARDBOT_INFERENCE", backend)
    monkeypatch.setattr(second_core.os, "cpu_count", lambda: cores)
    assert second_core.enabled() is want
    assert second_core.submit(sum, [1, 2, 3]).result(timeout=10) == 6
    ran_on = second_core.submit(threading.get_ident).result(timeout=10)
    assert (ran_on != threading.get_ident()) is want  # not enabled: run on the caller's thread


def test_a_bad_setting_says_what_to_use(monkeypatch):
    monkeypatch.setenv(second_core.ENV, "4")
    with pytest.raises(ConfigError, match="CARDBOT_DETECT_THREADS='4': use 1"):
        second_core.submit(sum, [1])


@pytest.mark.parametrize("threads", ["1", "2"])
def test_an_error_on_either_thread_reaches_the_caller_at_result(monkeypatch, threads):
    monkeypatch.setenv(second_core.ENV, threads)
    fut = second_core.submit(divmod, 1, 0)
    with pytest.raises(ZeroDivisionError):
        fut.result(timeout=10)


def _child(q):
    q.put(second_core.submit(sum, [4, 5]).result(timeout=10))


def test_a_forked_child_gets_its_own_thread(monkeypatch):
    monkeypatch.setenv(second_core.ENV, "2")
    assert second_core.submit(sum, [1]).result(timeout=10) == 1  # the parent's thread exists
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q,))
    p.start()
    p.join(timeout=60)
    assert p.exitcode == 0 and q.get(timeout=5) == 9  # not stuck on the parent's (absent) thread


@pytest.mark.parametrize("seed,layout", [(900002, "touching"), (900005, "grid")])
@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_one_thread_or_two_detect_the_same(monkeypatch, seed, layout, backend):
    monkeypatch.setenv("CARDBOT_INFERENCE", backend)
    image, truth, h = dev_frame(seed, layout)
    got = {}
    for threads in ("1", "2"):
        monkeypatch.setenv(second_core.ENV, threads)
        got[threads] = detect(image, h)
    one, two = got["1"], got["2"]
    assert len(one) >= 0.8 * len(truth) and len(one) == len(two)  # (confidences: BLAS rounds by batch size)
    for a, b in zip(one, two):
        assert a.card == b.card and a.flags == b.flags
        assert np.allclose(a.corners_px, b.corners_px) and a.confidence == pytest.approx(b.confidence, abs=1e-6)
