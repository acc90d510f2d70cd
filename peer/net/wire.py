"""The sealed wire of one peer on one session: the only module that calls Zenoh's put, get, reply
and declarations.

Every message sent is sealed here (msgpack, then signed with this peer's Ed25519 key and sealed
with ChaCha20-Poly1305 under the session key, with a fresh nonce, this run's origin, a sequence
and a timestamp: protocol.auth); every message received is opened here, cheapest check first so
that a flood stays cheap: its key parsed; the AEAD opened (wrong-secret junk ends here); fresh
(timestamp window); the sender's rate (a token bucket per signing key already bound to a member
id, one shared bucket for keys not heard from yet); the Ed25519 signature; decoded and checked
against its key (the key's kind the one expected, the message of the expected type, the caller's
check of ids inside the message against ids in the key); the id it speaks for (``claimed``)
bound to its signing key, first seen then fixed (protocol.identity.Pins: a member cannot speak
under another's id); not seen before (replay guard, which remembers only what passed). Anything
else is rejected: counted in ``counters["rejected"]`` and logged by ``RejectLog`` ("rejected
message on <key>: <why>", at most ``reject_log_lines`` lines per interval, the rest counted in
one summary line), never handed on.

Queries: every get carries a sealed, signed ``Query`` for its selector as payload; a queryable
declared here hands on only queries whose payload opens, is fresh, within its sender's rate,
signed, unseen and names the queried key expression: an outsider's get is answered with nothing
(0 bytes for a 24-byte ask). ``reply`` answers one query with at most MAX_REPLY_ITEMS messages
and MAX_REPLY_BYTES: a reply is a bounded multiple of what was asked.

Zenoh calls the callbacks given here from its own threads: they must be short (verify small
control messages, enqueue the rest).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter as Tally
from collections.abc import Callable, Iterable
from typing import Any

import zenoh

from protocol import Envelope, Identity, Pins, ProtocolError, Query, ReplayGuard, Sealer, decode, keys
from protocol.auth import check_fresh, check_signature, open_envelope
from protocol.limits import MAX_CLOCK_SKEW_S

log = logging.getLogger("havealook.peer")

REMOTE = zenoh.Locality.REMOTE
COUNTER_NAMES = ("received", "ingested", "duplicates", "rejected", "jpegs", "ingest_errors", "dropped",
                 "rejected_queries", "reply_capped")
Check = Callable[[Any, list[str]], None]  # raises ProtocolError when a message does not fit its key
REJECT_LOG_INTERVAL_S = 10.0  # RejectLog: one interval
REJECT_LOG_LINES = 20  # ... at most this many "rejected message" lines per interval, the rest summarised
NEWCOMER_RATE = 200.0  # messages/s all signing keys not yet bound to an id share (before their signature is checked)
NEWCOMER_BURST = 1000.0  # ... their bucket size
MAX_BUCKETS = 4096  # per-key rate buckets kept (least recently used dropped)
MAX_REPLY_ITEMS = 4  # messages one query is answered with at most (exact keys ask for one)
MAX_REPLY_BYTES = 8 * 1024 * 1024  # ... and bytes (at least one message is sent)
# kind -> which id of the key (index) the signer speaks for; cancel: Cancelled.requester
CLAIMED_ID = {"info": 0, "photo": 0, "features": 0, "copy": 0, "look": 0, "answer": 1}


class RejectLog:
    """Rejections logged with a bound: the first ``lines`` distinct (key, reason) per interval as
    WARNING lines; everything after that (or a (key, reason) repeated) only counted, and one
    summary line per interval gives the counts by key kind and sender chunk. Log growth under a
    flood is O(lines) per interval, not O(messages)."""

    def __init__(self, interval_s: float = REJECT_LOG_INTERVAL_S, lines: int = REJECT_LOG_LINES) -> None:
        self.interval_s, self.lines = interval_s, lines
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._logged: set[tuple[str, str]] = set()
        self._suppressed: Tally = Tally()

    def note(self, key: str, reason: str) -> None:
        now = time.monotonic()
        summary = None
        with self._lock:
            if now - self._t0 >= self.interval_s:
                if self._suppressed:
                    summary = (sum(self._suppressed.values()), now - self._t0, self._suppressed.most_common(5))
                self._t0, self._logged, self._suppressed = now, set(), Tally()
            sig = (key, reason.split(":")[0][:60])
            write = len(self._logged) < self.lines and sig not in self._logged
            if write:
                self._logged.add(sig)
            else:
                self._suppressed["/".join(str(key).split("/")[2:4])[:80]] += 1
        if summary is not None:
            n, dt, top = summary
            log.warning("rejected %d more messages in the last %.0f s (not logged one by one; by key: %s)",
                        n, dt, ", ".join(f"{k} {c}" for k, c in top))
        if write:
            log.warning("rejected message on %s: %s", key, reason)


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

    def __init__(
        self, z: zenoh.Session, session: str, key: bytes, counters: Counters, *, peer_id: str = "",
        max_skew_s: float = MAX_CLOCK_SKEW_S, identity: Identity | None = None, sender_rate: float = 400.0,
        sender_burst: float = 4000.0,
    ) -> None:
        self.z = z
        self.session = session
        self.key = key
        self.counters = counters
        self.peer_id = peer_id
        self.max_skew_s = max_skew_s
        self.sealer = Sealer(identity=identity)  # this run's origin, signed by the peer's key
        self.identity = self.sealer.identity
        self.guard = ReplayGuard()
        self.pins = Pins()  # peer id -> the signing key it is bound to
        if peer_id:
            self.pins.pin(peer_id, self.identity.public)  # nobody else speaks as us, to us
        self.rejects = RejectLog()
        self.sender_rate, self.sender_burst = sender_rate, sender_burst
        self._rate_lock = threading.Lock()
        self._buckets: dict[bytes, tuple[float, float]] = {}  # signing key (or b"" for newcomers) -> bucket
        self._decls: list[Any] = []

    # --- sending ---------------------------------------------------------------------------------

    def seal(self, msg: Any) -> bytes:
        """Seal a message now (fresh timestamp and sequence)."""
        return self.sealer.seal(self.key, msg)

    def seal_body(self, body: bytes) -> bytes:
        """Seal already encoded message bytes now (what is served again and again is sealed each time)."""
        return self.sealer.sign(self.key, body)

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
            payload=self.seal(Query(selector, self.peer_id)),
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.QueryConsolidation(zenoh.ConsolidationMode.NONE),
            timeout=timeout_s,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def reply(self, query: Any, answers: Iterable[tuple[str, bytes]]) -> None:
        """Answer a query with (key, sealed message) pairs, then finalise it: at most
        MAX_REPLY_ITEMS messages and MAX_REPLY_BYTES (the first always goes); the rest is not
        taken from ``answers`` (a generator seals nothing more) and the reply counted in
        ``counters["reply_capped"]`` (catch-up asks exact keys: one message each)."""
        n = nbytes = 0
        with query:
            for key, sealed in answers:
                if n >= MAX_REPLY_ITEMS or (n > 0 and nbytes + len(sealed) > MAX_REPLY_BYTES):
                    self.counters.add("reply_capped")
                    break
                query.reply(key, sealed)
                n += 1
                nbytes += len(sealed)

    # --- receiving -------------------------------------------------------------------------------

    def reject(self, key: str, exc: Exception) -> None:
        self.counters.add("rejected")
        self.rejects.note(key, str(exc))

    def _allow(self, signer: bytes) -> bool:
        """Token bucket of a signing key bound to an id already (``sender_rate``/``sender_burst``);
        every key not heard from yet shares one bucket (NEWCOMER_RATE/_BURST): a flood under fresh
        keys costs at most that many signature checks per second."""
        known = self.pins.known(signer)
        slot, rate, burst = (signer, self.sender_rate, self.sender_burst) if known else (
            b"", NEWCOMER_RATE, NEWCOMER_BURST)
        now = time.monotonic()
        with self._rate_lock:
            tokens, t = self._buckets.pop(slot, (burst, now))
            tokens = min(burst, tokens + (now - t) * rate)
            ok = tokens >= 1.0
            self._buckets[slot] = (tokens - 1.0 if ok else tokens, now)  # re-inserted: most recent last
            while len(self._buckets) > MAX_BUCKETS:
                del self._buckets[next(iter(self._buckets))]
        return ok

    def _authentic(self, payload: bytes) -> Envelope:
        """AEAD, freshness, the signer's rate, then the signature (cheapest first); ProtocolError."""
        env = open_envelope(self.key, payload)
        check_fresh(env, max_skew_s=self.max_skew_s)
        if not self._allow(env.signer):
            raise ProtocolError(f"sender {env.signer[:8].hex()} over its rate")
        check_signature(self.key, env)
        return env

    def parse(self, key: str) -> tuple[str, list[str]] | None:
        """(kind, ids) of a key of this session; None (rejected) otherwise."""
        try:
            return keys.parse(key, self.session)
        except ProtocolError as exc:
            self.reject(key, exc)
            return None

    def open(
        self, key: str, payload: bytes, kind: str, want: type | Any, check: Check | None = None,
        guard: ReplayGuard | None = None,
    ) -> tuple[Any, list[str]] | None:
        """Verify, decode and check a message against its key: (message, key ids), or None
        (rejected and logged) if anything is wrong. ``check(msg, ids)`` raises ProtocolError for
        what only the caller knows (ids in the message against the key); the replay guard
        remembers the envelope only once everything passed (a valid message first sent on a wrong
        key is not thereby 'seen'). ``guard``: the consumer's own replay memory, for a second
        subscriber in this process to the same keys (Zenoh hands each subscriber its own copy of a
        sample: with one shared guard the second would be refused as a replay); default the wire's."""
        r = self.open_full(key, payload, kind, want, check, guard)
        return None if r is None else (r[0], r[1])

    def open_full(
        self, key: str, payload: bytes, kind: str, want: type | Any, check: Check | None = None,
        guard: ReplayGuard | None = None,
    ) -> tuple[Any, list[str], Envelope] | None:
        """As ``open``, with the envelope (its signer: the sender's key, for per-sender limits)."""
        try:
            k, ids = keys.parse(key, self.session)
            if k != kind:
                raise ProtocolError(f"expected a {kind} key")
            env = self._authentic(payload)
            msg = decode(env.body)
            if not isinstance(msg, want):
                raise ProtocolError(f"a {type(msg).__name__} on a {kind} key")
            if check is not None:
                check(msg, ids)
            self.pins.pin(claimed(kind, msg, ids), env.signer)
            (self.guard if guard is None else guard).check(env)
            return msg, ids, env
        except ProtocolError as exc:
            self.reject(key, exc)
            return None

    def open_sample(
        self, sample: Any, kind: str, want: type | Any, check: Check | None = None,
        guard: ReplayGuard | None = None,
    ) -> tuple[Any, list[str]] | None:
        return self.open(str(sample.key_expr), sample.payload.to_bytes(), kind, want, check, guard)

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

    def verify_query(self, query: Any) -> bool:
        """Whether a query carries a sealed, fresh, unseen Query naming its key expression; a query
        that does not is finalised unanswered (counted, logged as rejected)."""
        ke = str(query.key_expr)
        try:
            zb = query.payload
            if zb is None:
                raise ProtocolError("query is not sealed")
            env = self._authentic(zb.to_bytes())
            q = decode(env.body)
            if not isinstance(q, Query) or q.selector != ke:
                raise ProtocolError(f"query payload does not name {ke}")
            if q.querier:
                self.pins.pin(q.querier, env.signer)
            self.guard.check(env)
            return True
        except ProtocolError as exc:
            self.counters.add("rejected_queries")
            self.reject(ke, ProtocolError(f"query refused: {exc}"))
            try:
                query.drop()
            except zenoh.ZError as zexc:
                log.debug("query drop: %s", zexc)
            return False

    def queryable(self, keyexpr: str, callback: Callable[[Any], None]) -> Any:
        """Queryable whose callback sees verified queries only (``verify_query``)."""

        def guarded(query: Any) -> None:
            if self.verify_query(query):
                callback(query)

        q = self.z.declare_queryable(keyexpr, guarded)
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


def claimed(kind: str, msg: Any, ids: list[str]) -> str:
    """The member id a message of ``kind`` speaks for (its signer must own it): the publisher of a
    photo, the relay of a copy, the peer of an info, the asker of a look, the responder of an
    answer, the requester named in a cancel."""
    if kind == "cancel":
        return str(msg.requester)
    return ids[CLAIMED_ID[kind]]
