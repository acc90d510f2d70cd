"""Guidance steps of every phone on one shared pool of workers, fairly, newest frame first.

A guidance step (a new view's features, the planner, the transfer of the target: ~0.3-0.5 s of
CPU) is far dearer than a preview frame's overlay (the tracker: a few ms). The gateway answers
every frame from the preview tracker and takes a step only when a phone needs one
(peer.web.phone.PhoneGuidance decides when). StepScheduler runs those steps:

- one pool of ``workers`` threads for all phones (WebConfig.step_workers; the frame workers stay
  free for the overlays);
- at most one step waiting per phone: a phone asking again while its step waits replaces the
  frame (the newest frame wins; no per-phone queue grows behind a slow machine);
- phones are served in the order they first asked (FIFO of phones): a phone just served goes to
  the back, so ten phones share the pool evenly.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

log = logging.getLogger("havealook.web")

StepFn = Callable[[Any], None]  # called with the frame given to request (an image or its JPEG bytes)


@dataclass
class StepStats:
    """Counters of a StepScheduler (times in seconds)."""

    run: int = 0  # steps taken
    replaced: int = 0  # waiting frames replaced by a newer one of the same phone
    wait_s: list[float] = field(default_factory=list)  # request -> start, last 1000 steps
    step_s: list[float] = field(default_factory=list)  # start -> end, last 1000 steps


class StepScheduler:
    """A shared, fair pool of guidance steps (see module doc)."""

    def __init__(self, workers: int = 1, name: str = "web-step") -> None:
        if workers < 1:
            raise ValueError(f"step workers must be >= 1, got {workers}")
        self._cond = threading.Condition()
        self._waiting: OrderedDict[Any, tuple[Any, StepFn, float]] = OrderedDict()  # key -> (frame, fn, t)
        self._running: set[Any] = set()
        self._closed = False
        self.stats = StepStats()
        self._threads = [threading.Thread(target=self._work, name=f"{name}-{i}", daemon=True) for i in range(workers)]
        for t in self._threads:
            t.start()

    def request(self, key: Any, frame: Any, fn: StepFn) -> bool:
        """Ask for ``fn(frame)`` to run on a step worker for phone ``key``; whether it is (now) waiting.
        While a step of ``key`` waits, its frame is replaced by this one (its place in the queue kept);
        while one runs, nothing is asked (that step's result decides whether another is due)."""
        with self._cond:
            if self._closed or key in self._running:
                return False
            if key in self._waiting:
                t0 = self._waiting[key][2]
                self._waiting[key] = (frame, fn, t0)
                self.stats.replaced += 1
                return True
            self._waiting[key] = (frame, fn, time.monotonic())
            self._cond.notify()
            return True

    def cancel(self, key: Any) -> None:
        """Drop the waiting step of ``key`` (a running one finishes)."""
        with self._cond:
            self._waiting.pop(key, None)

    def pending(self, key: Any) -> bool:
        """Whether a step of ``key`` waits or runs."""
        with self._cond:
            return key in self._waiting or key in self._running

    def counts(self) -> dict[str, Any]:
        """{run, waiting, running, replaced, wait_p50_s, step_p50_s} for status and the bench."""
        with self._cond:
            s = self.stats
            return {
                "run": s.run,
                "waiting": len(self._waiting),
                "running": len(self._running),
                "replaced": s.replaced,
                "wait_p50_s": round(float(np.median(s.wait_s)), 3) if s.wait_s else None,
                "step_p50_s": round(float(np.median(s.step_s)), 3) if s.step_s else None,
            }

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop taking steps; wait up to timeout_s for the running ones."""
        with self._cond:
            self._closed = True
            self._waiting.clear()
            self._cond.notify_all()
        for t in self._threads:
            t.join(timeout_s)

    def _next(self) -> tuple[Any, Any, StepFn, float] | None:
        """Under the lock: the oldest waiting phone's step (a key never waits while it runs)."""
        if not self._waiting:
            return None
        key, (frame, fn, t0) = self._waiting.popitem(last=False)
        return key, frame, fn, t0

    def _work(self) -> None:
        while True:
            with self._cond:
                item = self._next()
                while item is None and not self._closed:
                    self._cond.wait()
                    item = self._next()
                if item is None:
                    return
                key, frame, fn, t0 = item
                self._running.add(key)
            t1 = time.monotonic()
            try:
                fn(frame)
            except Exception:  # a failing step must not kill the pool that serves every phone
                log.exception("guidance step of %s failed", key)
            finally:
                t2 = time.monotonic()
                with self._cond:
                    self._running.discard(key)
                    s = self.stats
                    s.run += 1
                    s.wait_s = (s.wait_s + [t1 - t0])[-1000:]
                    s.step_s = (s.step_s + [t2 - t1])[-1000:]
