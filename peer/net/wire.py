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
else is rejected: counted in ``counters["rejected"]`` and logged by ``RejectLog`` (a sender's
first rejection in a line of its own, the rest once per sender per minute with a count by reason;
at most REJECT_LOG_LINES senders a minute, the others in one summary line), never handed on.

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
NEWCOMER_RATE = 200.0  # messages/s all signing keys not yet bound to an id share (before their signature is checked)
NEWCOMER_BURST = 1000.0  # ... their bucket size
MAX_BUCKETS = 4096  # per-key rate buckets kept (least recently used dropped)
MAX_REPLY_ITEMS = 4  # messages one query is answered with at most (exact keys ask for one)
MAX_REPLY_BYTES = 8 * 1024 * 1024  # ... and bytes (at least one message is sent)
# kind -> which id of the key (index) the signer speaks for; cancel: Cancelled.requester
CLAIMED_ID = {"info": 0, "photo": 0, "features": 0, "copy": 0, "look": 0, "answer": 1, "set": 0, "gen": 0,
              "setup": 1}
REJECT_LOG_INTERVAL_S = 60.0  # RejectLog: each sender's rejections are logged once per this interval
REJECT_LOG_LINES = 20  # ... for at most this many senders per interval; the others share one line


def reject_sender(key: str, reason: str = "") -> str:
    """Who a rejected message claims to be from, as its key says ("info/alice" -> "alice"; the
    answer's responder; "?" when the key names nobody; a refused query's key names whom it asks,
    not who asks: "an unknown asker"). Unauthenticated: a label for the log only."""
    if reason.startswith("query refused"):
        return "an unknown asker"
    parts = str(key).split("/")
    kind = parts[2] if len(parts) > 2 else ""
    i = {"answer": 4, "cancel": -1, "setup": 4}.get(kind, 3)
    return parts[i][:64] if 0 <= i < len(parts) else "?"


def _reason_class(reason: str) -> str:
    """What a rejection reason says without its particulars ("authentication failed: wrong ..." ->
    "authentication failed"), for the counts."""
    return reason.split(":")[0][:80]


class RejectLog:
    """Rejections logged once per sender per interval, with a count: the first rejection of a
    sender (as its key names it: ``reject_sender``) is one WARNING line at once; its later ones in
    the interval are only counted, and the next line for it (its next rejection after the interval,
    or ``flush``) says how many there were. At most ``lines`` senders per interval get lines of
    their own; the rest (a flood of made-up senders) share one summary line. Log growth under a
    flood is O(lines) per interval, not O(messages) nor O(senders)."""

    def __init__(self, interval_s: float = REJECT_LOG_INTERVAL_S, lines: int = REJECT_LOG_LINES,
                 clock: Callable[[], float] = time.monotonic, level: int = logging.WARNING) -> None:
        self.interval_s, self.lines, self.clock = interval_s, lines, clock
        self.level = level  # of its lines (an asker that reports a wrong secret itself: INFO)
        self._lock = threading.Lock()
        self._t0 = clock()  # start of the current interval (for the senders without lines)
        self._senders: dict[str, list[Any]] = {}  # sender -> [last line time, rejections since, last
        #                                          "key: reason", Tally of the reasons since]
        self._others: Tally = Tally()  # senders beyond ``lines`` this interval -> rejections

    def note(self, key: str, reason: str) -> None:
        now = self.clock()
        sender = reject_sender(key, reason)
        lines: list[tuple[str, tuple[Any, ...]]] = []
        with self._lock:
            if now - self._t0 >= self.interval_s:
                if self._others:
                    lines.append(self._others_line(now))
                self._t0, self._others = now, Tally()
                # senders whose line is an interval old: their count now (the next line in an interval),
                # or, quiet since, forgotten (bounded memory)
                for k, v in list(self._senders.items()):
                    if now - v[0] < self.interval_s:
                        continue
                    if v[1]:
                        lines.append(self._count_line(k, v, now))
                        v[0], v[1], v[3] = now, 0, Tally()
                    else:
                        del self._senders[k]
            st = self._senders.get(sender)
            if st is None and len(self._senders) >= self.lines:
                self._others[sender] += 1
            elif st is None:
                self._senders[sender] = [now, 0, f"{key}: {reason}", Tally()]
                lines.append(("rejected message from %s on %s: %s", (sender, key, reason)))
            else:
                st[1] += 1
                st[2] = f"{key}: {reason}"
                st[3][_reason_class(reason)] += 1
                if now - st[0] >= self.interval_s:
                    lines.append(self._count_line(sender, st, now))
                    st[0], st[1], st[3] = now, 0, Tally()
        for fmt, args in lines:
            log.log(self.level, fmt, *args)

    def _others_line(self, now: float) -> tuple[str, tuple[Any, ...]]:
        top = self._others.most_common(5)
        return ("rejected %d messages from %d more senders in the last %.0f s (by sender: %s)",
                (sum(self._others.values()), len(self._others), now - self._t0,
                 ", ".join(f"{k} {c}" for k, c in top)))

    @staticmethod
    def _count_line(sender: str, st: list[Any], now: float) -> tuple[str, tuple[Any, ...]]:
        reasons = "; ".join(f"{r} x{c}" for r, c in st[3].most_common(5))
        return ("rejected %d more messages from %s in the last %.0f s (%s; last on %s)",
                (st[1], sender, now - st[0], reasons, st[2]))

    def flush(self) -> None:
        """Log the counts not logged yet (the peer is leaving)."""
        now = self.clock()
        with self._lock:
            pending = [(k, v) for k, v in self._senders.items() if v[1]]
            lines = [self._count_line(k, v, now) for k, v in pending]
            for _, v in pending:
                v[0], v[1], v[3] = now, 0, Tally()
            if self._others:
                lines.append(self._others_line(now))
                self._others = Tally()
        for fmt, args in lines:
            log.log(self.level, fmt, *args)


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
        sender_burst: float = 4000.0, reject_level: int = logging.WARNING,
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
        self.rejects = RejectLog(level=reject_level)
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
