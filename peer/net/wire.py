"""The signed wire of one peer on one session: the only module that calls Zenoh's put, get, reply
and declarations.

Every message sent is sealed (msgpack + HMAC-SHA256 with the session key) here; every message
received is opened here (verified before it is decoded) and checked against its key: the key's
kind must be the one expected, the message of the expected type. Anything else is rejected:
counted in ``counters["rejected"]`` and logged ("rejected message on <key>: <why>"), never
handed on. The caller checks what only it knows (ids inside the message against ids in the key).

Zenoh calls the callbacks given here from its own threads: they must be short (verify small
control messages, enqueue the rest).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable
from typing import Any

import zenoh

from protocol import ProtocolError, keys, seal, unseal

log = logging.getLogger("havealook.peer")

REMOTE = zenoh.Locality.REMOTE
COUNTER_NAMES = ("received", "ingested", "duplicates", "rejected", "jpegs", "ingest_errors")


class Counters(dict):
    """Message counters of a peer (a plain dict for readers: ``dict(counters)``, ``counters["x"]``).

    Written from Zenoh's threads and the ingest thread: ``add`` takes a small lock of its own so
    no increment is lost.
    """

    def __init__(self) -> None:
        super().__init__((n, 0) for n in COUNTER_NAMES)
        self._lock = threading.Lock()

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self[name] = self.get(name, 0) + n

    def copy(self) -> dict[str, int]:
        with self._lock:
            return dict(self)


class Wire:
    """Put / get / reply / reject on session ``session`` of the open Zenoh session ``z``."""

    def __init__(self, z: zenoh.Session, session: str, key: bytes, counters: Counters) -> None:
        self.z = z
        self.session = session
        self.key = key
        self.counters = counters
        self._decls: list[Any] = []

    # --- sending ---------------------------------------------------------------------------------

    def seal(self, msg: Any) -> bytes:
        return seal(self.key, msg)

    def put(self, key: str, msg: Any = None, sealed: bytes | None = None) -> None:
        """Put ``msg`` (or bytes already sealed) on ``key``; BLOCK: never dropped under congestion.
        Raises zenoh.ZError once the session is closed."""
        self.z.put(
            key,
            sealed if sealed is not None else self.seal(msg),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def get(self, selector: str, on_reply: Callable[[str, str, bytes], None], timeout_s: float) -> None:
        """Ask every matching queryable (non-blocking); ``on_reply(kind, key, payload)`` for each
        answer whose key parses (others are rejected). Error replies are ignored."""

        def reply(r: Any) -> None:
            ok = r.ok
            if ok is None:
                return
            key = str(ok.key_expr)
            parsed = self.parse(key)
            if parsed is not None:
                on_reply(parsed[0], key, ok.payload.to_bytes())

        self.z.get(
            selector,
            reply,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.QueryConsolidation(zenoh.ConsolidationMode.NONE),
            timeout=timeout_s,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    @staticmethod
    def reply(query: Any, answers: Iterable[tuple[str, bytes]]) -> None:
        """Answer a query with (key, sealed message) pairs, then finalise it."""
        with query:
            for key, sealed in answers:
                query.reply(key, sealed)

    # --- receiving -------------------------------------------------------------------------------

    def reject(self, key: str, exc: Exception) -> None:
        self.counters.add("rejected")
        log.warning("rejected message on %s: %s", key, exc)

    def parse(self, key: str) -> tuple[str, list[str]] | None:
        """(kind, ids) of a key of this session; None (rejected) otherwise."""
        try:
            return keys.parse(key, self.session)
        except ProtocolError as exc:
            self.reject(key, exc)
            return None

    def open(self, key: str, payload: bytes, kind: str, want: type | Any) -> tuple[Any, list[str]] | None:
        """Verify, decode and check a message against its key: (message, key ids), or None
        (rejected and logged) if anything is wrong."""
        try:
            k, ids = keys.parse(key, self.session)
            if k != kind:
                raise ProtocolError(f"expected a {kind} key")
            msg = unseal(self.key, payload)
            if not isinstance(msg, want):
                raise ProtocolError(f"a {type(msg).__name__} on a {kind} key")
            return msg, ids
        except ProtocolError as exc:
            self.reject(key, exc)
            return None

    def open_sample(self, sample: Any, kind: str, want: type | Any) -> tuple[Any, list[str]] | None:
        return self.open(str(sample.key_expr), sample.payload.to_bytes(), kind, want)

    # --- declarations (undeclared with the session) --------------------------------------------------

    def subscribe(
        self, keyexpr: str, callback: Callable[[Any], None], *, remote_only: bool = False, keep: bool = True
    ) -> Any:
        """Subscriber on keyexpr; remote_only: not this session's own puts; keep=False: the caller
        holds it and undeclares it (``undeclare``)."""
        if remote_only:
            sub = self.z.declare_subscriber(keyexpr, callback, allowed_origin=REMOTE)
        else:
            sub = self.z.declare_subscriber(keyexpr, callback)
        if keep:
            self._decls.append(sub)
        return sub

    @staticmethod
    def undeclare(decl: Any) -> None:
        try:
            decl.undeclare()
        except zenoh.ZError as exc:  # the session is closed already (and took it along)
            log.debug("undeclare: %s", exc)

    def subscribe_raw(self, keyexpr: str, callback: Callable[[str, bytes], None], *, remote_only: bool = False) -> Any:
        """Subscriber handing on (key, payload bytes) unopened (the ingest thread opens them)."""
        return self.subscribe(
            keyexpr, lambda smp: callback(str(smp.key_expr), smp.payload.to_bytes()), remote_only=remote_only
        )

    def queryable(self, keyexpr: str, callback: Callable[[Any], None]) -> Any:
        q = self.z.declare_queryable(keyexpr, callback)
        self._decls.append(q)
        return q

    def presence(self, keyexpr: str, callback: Callable[[str, bool], None]) -> None:
        """Liveliness subscriber (with history): callback(key, present) for each token put or gone."""

        def on_sample(sample: Any) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._decls.append(self.z.liveliness().declare_subscriber(keyexpr, on_sample, history=True))

    def token(self, key: str) -> None:
        self._decls.append(self.z.liveliness().declare_token(key))

    def zid(self) -> str:
        return str(self.z.zid())

    def close(self) -> None:
        """Close the Zenoh session (its declarations go with it)."""
        self._decls.clear()
        try:
            self.z.close()
        except zenoh.ZError as exc:  # closed already
            log.debug("zenoh close: %s", exc)
