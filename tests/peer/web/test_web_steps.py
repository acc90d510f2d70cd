"""The shared pool of guidance steps (peer.web.steps): newest frame wins, fair across phones, a
phone whose step runs is not queued again, a failing step does not stop the pool."""

from __future__ import annotations

import threading
import time

import numpy as np

from peer.web.steps import StepScheduler


def _frame(v: int) -> np.ndarray:
    return np.full((2, 2), v, np.uint8)


def test_newest_frame_wins_and_phones_are_served_in_turn() -> None:
    gate = threading.Event()
    done: list[tuple[str, int]] = []
    lock = threading.Lock()

    def step(name: str):
        def fn(frame: np.ndarray) -> None:
            if name == "block":
                gate.wait(10)
            with lock:
                done.append((name, int(frame[0, 0])))
        return fn

    s = StepScheduler(workers=1)
    try:
        s.request("block", _frame(0), step("block"))  # occupies the only worker
        assert _until(lambda: s.counts()["running"] == 1)
        assert s.request("block", _frame(9), step("block")) is False  # running: not queued again
        for v in range(1, 4):  # phone a asks three times while waiting: only its newest frame is stepped
            s.request("a", _frame(v), step("a"))
        s.request("b", _frame(7), step("b"))
        s.request("a", _frame(4), step("a"))
        assert s.pending("a") and s.pending("b")
        gate.set()
        assert _until(lambda: len(done) == 3)
        time.sleep(0.2)
    finally:
        s.close()
    assert done == [("block", 0), ("a", 4), ("b", 7)]  # a asked first, b second; a's newest frame
    c = s.counts()
    assert c["run"] == 3 and c["replaced"] == 3 and c["waiting"] == 0


def test_a_failing_step_is_logged_and_the_pool_goes_on(caplog) -> None:
    got = []

    def bad(frame: np.ndarray) -> None:
        raise ValueError("broken step")

    s = StepScheduler(workers=1)
    try:
        s.request("x", _frame(1), bad)
        s.request("y", _frame(2), lambda f: got.append(int(f[0, 0])))
        assert _until(lambda: got == [2])
    finally:
        s.close()
    assert any("guidance step of x failed" in r.getMessage() for r in caplog.records)


def _until(cond, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return cond()
