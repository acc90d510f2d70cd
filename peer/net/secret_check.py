"""Is our secret the session's? Told from the sealed heartbeats the peers already publish.

Every peer holds a liveliness token ``havealook/<s>/peer/<id>`` (no secret needed to see it) and
re-puts its sealed PeerInfo on ``havealook/<s>/info/<id>`` every few seconds (node.HEARTBEAT_S).
``SecretCheck`` watches both, on the raw Zenoh session, and tries to open each heartbeat with our
key (authentication only: nothing is decoded, remembered or handed on):

- "ok": a heartbeat of some other peer opened: our secret is the session's (for that peer);
- "wrong": every other peer whose token is present has sent at least one heartbeat, and not one
  heartbeat of anyone ever opened: the secret does not open the session's messages;
- "unknown": not decided yet (no other token, or a token holder has not sent a heartbeat yet).

An outsider learns nothing new from it: the tokens and the sealed heartbeats are what anyone on
the network sees today; the verdict only says whether *our* key opens them. A forged heartbeat on
a real peer's key cannot turn "ok" into "wrong" (the real one still opens).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from protocol import ProtocolError, keys
from protocol.auth import open_envelope

log = logging.getLogger("havealook.net")

OK, WRONG, UNKNOWN = "ok", "wrong", "unknown"
MAX_TRACKED = 4096  # token holders remembered at most (a flood of ghost tokens is not)


@dataclass(frozen=True)
class Verdict:
    state: str  # OK | WRONG | UNKNOWN
    holders: int  # other peers whose token is present now
    failed: int  # heartbeats that did not open (since start)
    opened: int  # heartbeats that opened (since start)


class SecretCheck:
    """Watches the tokens and heartbeats of session ``session`` (not those of ``me``) and tells
    whether ``opens`` (raises ProtocolError on an AEAD failure) opens them. Zenoh's threads call
    ``on_token`` and ``on_info``; any thread calls ``verdict`` / ``wait``."""

    def __init__(self, session: str, key: bytes, me: str, opens: Callable[[bytes], Any] | None = None) -> None:
        self.session, self.me = session, me
        self._opens = opens if opens is not None else (lambda data: open_envelope(key, data))
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._holders: set[str] = set()  # other peers whose token is present
        self._failed_from: set[str] = set()  # ... of which a heartbeat failed to open
        self._failed = 0
        self._opened = 0
        self._decls: list[Any] = []

    def start(self, z: zenoh.Session) -> SecretCheck:
        """Declare the liveliness subscriber (with history) and the heartbeat subscriber on ``z``."""
        s = self.session
        self._decls.append(z.liveliness().declare_subscriber(
            keys.peer_tokens(s), lambda smp: self.on_token(str(smp.key_expr), smp.kind == zenoh.SampleKind.PUT),
            history=True))
        self._decls.append(z.declare_subscriber(
            keys.infos(s), lambda smp: self.on_info(str(smp.key_expr), smp.payload.to_bytes()),
            allowed_origin=zenoh.Locality.REMOTE))
        return self

    def close(self) -> None:
        for d in self._decls:
            try:
                d.undeclare()
            except zenoh.ZError as exc:  # the session closed first and took it along
                log.debug("secret check undeclare: %s", exc)
        self._decls.clear()

    def _peer_of(self, key: str, kind: str) -> str | None:
        try:
            k, ids = keys.parse(key, self.session)
        except (ProtocolError, ValueError) as exc:
            log.debug("secret check: %s ignored: %s", key, exc)
            return None
        return ids[0] if k == kind and ids and ids[0] != self.me else None

    def on_token(self, key: str, present: bool) -> None:
        pid = self._peer_of(key, "peer")
        if pid is None:
            return
        with self._changed:
            if present and len(self._holders) < MAX_TRACKED:
                self._holders.add(pid)
            elif not present:
                self._holders.discard(pid)
                self._failed_from.discard(pid)
            self._changed.notify_all()

    def on_info(self, key: str, payload: bytes) -> None:
        pid = self._peer_of(key, "info")
        if pid is None:
            return
        try:
            self._opens(payload)
            ok = True
        except ProtocolError:
            ok = False
        with self._changed:
            if ok:
                self._opened += 1
            else:
                self._failed += 1
                if pid in self._holders:
                    self._failed_from.add(pid)
            self._changed.notify_all()

    def _verdict(self) -> Verdict:
        if self._opened:
            state = OK
        elif self._holders and self._holders <= self._failed_from:
            state = WRONG
        else:
            state = UNKNOWN
        return Verdict(state, len(self._holders), self._failed, self._opened)

    def verdict(self) -> Verdict:
        with self._lock:
            return self._verdict()

    def wait(self, timeout_s: float) -> Verdict:
        """Block until the verdict is decided (OK or WRONG) or timeout_s pass; the verdict then."""
        end = time.monotonic() + timeout_s
        with self._changed:
            while True:
                v = self._verdict()
                left = end - time.monotonic()
                if v.state != UNKNOWN or left <= 0:
                    return v
                self._changed.wait(min(left, 0.2))


def wrong_secret_message(session: str, v: Verdict) -> str:
    """The one line a user reads when the verdict is WRONG."""
    n = v.holders
    return (f"the secret does not open the messages of session {session}: "
            f"{n} peer{'s' if n != 1 else ''} present, none of {v.failed} heartbeat"
            f"{'s' if v.failed != 1 else ''} authenticated (check --secret or $HAVEALOOK_SECRET)")
