"""The requester's side of a look request: the answers as they come, per responder."""

from __future__ import annotations

import queue
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from peer.net.responder import ACCEPTED
from peer.net.wire import Wire
from protocol import GuidanceDone, GuidanceUpdate, LookRequest

if TYPE_CHECKING:  # the handle's peer; node imports this module
    from peer.net.node import Peer


@dataclass
class LookHandle:
    """The requester's view of one look request: answers as they come, per responder."""

    request: LookRequest
    peer: Peer
    expected: set[str]  # peers present when the request was published (they should all answer)
    t0: float = field(default_factory=time.monotonic)  # monotonic time of the put
    inbox: queue.Queue = field(default_factory=queue.Queue)  # (t_recv, message)
    updates: dict[str, list[GuidanceUpdate]] = field(default_factory=dict)
    done: dict[str, GuidanceDone] = field(default_factory=dict)
    first_update_s: dict[str, float] = field(default_factory=dict)  # responder -> s from the put to its 1st update
    first_step_s: dict[str, float] = field(default_factory=dict)  # ... to its first guidance step (not "accepted")
    _subscriber: Any = None

    @property
    def request_id(self) -> str:
        return self.request.request_id

    def _receive(self, msg: GuidanceUpdate | GuidanceDone) -> None:
        t = time.monotonic()
        if isinstance(msg, GuidanceUpdate):
            self.updates.setdefault(msg.responder, []).append(msg)
            self.first_update_s.setdefault(msg.responder, t - self.t0)
            if msg.state != ACCEPTED:
                self.first_step_s.setdefault(msg.responder, t - self.t0)
        else:
            # queue first: whoever sees pending() empty finds the final message already queued
            self.inbox.put((t, msg))
            self.done[msg.responder] = msg
            return
        self.inbox.put((t, msg))

    def next(self, timeout: float | None = None) -> GuidanceUpdate | GuidanceDone | None:
        """The next answer, or None after ``timeout`` seconds without one."""
        try:
            return self.inbox.get(timeout=timeout)[1]
        except queue.Empty:
            return None

    def pending(self) -> set[str]:
        """Expected responders still present that have not sent their final result."""
        return (self.expected & self.peer.present()) - set(self.done)

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until every expected (and still present) responder is done; False on timeout."""
        end = time.monotonic() + (self.peer.net.look_timeout_s if timeout is None else timeout)
        while self.pending():
            if time.monotonic() > end:
                return False
            time.sleep(0.05)
        return True

    def cancel(self, reason: str = "cancelled by the requester") -> None:
        self.peer.cancel_look(self.request_id, reason)

    def close(self) -> None:
        """Stop receiving answers; the peer forgets the handle (its map of looks stays bounded)."""
        if self._subscriber is not None:
            Wire.undeclare(self._subscriber)
            self._subscriber = None
        self.peer._looks.pop(self.request_id, None)

    def summary(self) -> dict[str, Any]:
        return {
            "request_id": self.request_id,
            "photo_id": self.request.photo_id,
            "expected": sorted(self.expected),
            "answered": sorted(set(self.updates) | set(self.done)),
            "done": {r: {"outcome": d.outcome, "steps": d.steps, "centred": d.centred} for r, d in self.done.items()},
            "successes": sum(d.success for d in self.done.values()),
            "first_update_s": dict(self.first_update_s),
            "first_step_s": dict(self.first_step_s),
        }
