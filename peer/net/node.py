"""The Peer: one phone on a Have-a-Look session over Zenoh.

A facade that wires the parts together and owns the lifecycle (open/close, threads, presence):

- ``peer.net.wire.Wire``: the sealed wire; every put / get / reply / declaration goes through it,
  every message received is opened and checked there (forged or malformed: "rejected ...").
- ``peer.net.replica.Replica``: the peer's own SQLite Store holding every photo of the session
  exactly once (ingest queue and batches, background rebuilds, catch-up, serving copies).
- ``peer.net.responder.Responder``: answers look requests with guidance on this peer's camera.
- ``peer.net.look_handle.LookHandle``: the requester's side of a look.

What the Peer itself does
- Presence: a liveliness token ``havealook/<s>/peer/<me>``; a liveliness subscriber (with history)
  tells it whose tokens are there and which left (a SIGKILLed peer's token goes within ~10 ms).
  Tokens need no secret: a peer counts as present (``present()``: look expectations, copy
  fetching) only while its token is there AND a PeerInfo signed by the key its id is bound to
  has arrived since (its heartbeat, or the reply to the info query sent when its token appears,
  at most NetworkConfig.info_queries_per_s); a token that goes clears the verification. Nobody
  verified: nobody present (a wrong secret sees an empty session).
- Identity: the peer's Ed25519 key is kept beside its store (``<db>.key``, 0600, made on first
  run; a ``:memory:`` store gets a key for the run); every message it sends is signed with it and
  every id it hears is bound to the first key it accepted under it (peer.net.wire, protocol.identity). A peer that
  appears is caught up with (its PeerInfo, then the photos it lists that we lack).
- Sharing: each own photo is published twice with CongestionControl.BLOCK: PhotoFeatures (what
  replicas ingest) and PhotoPublished (the JPEG). Own photos go into the own replica as the same
  encoded message bytes everyone else decodes (kept in ``_own``, sealed afresh for each put or
  reply: fresh envelopes), so every replica holds bit-identical features. The peer serves its OWN
  photos from queryables (features/<me>/*, photo/<me>/*) and its PeerInfo (info/<me>, also re-put
  as a heartbeat every HEARTBEAT_S) listing its photo ids and the other peers' photos it holds.
  Why not zenoh.ext AdvancedPublisher history: it lives only in the publisher's memory (lost on
  restart, bounded by a sample count) and replays everything to every late joiner; the id list
  makes the fetch incremental and the queryable serves whatever the peer has, restarted or not.
- Look requests: ``look(photo_id)`` publishes a LookRequest; every other peer answers on
  ``answer/<request>/<me>``; the returned LookHandle gathers them and can cancel.

Threads (who holds what)
- Zenoh's threads run the callbacks: they verify small control messages (look, cancel, answers)
  and queue everything else; they take only short locks (the replica's ``_lock``, ``_own_lock``).
- ingest (Replica): the Store's only writer; rebuild (Replica, while one is prepared); serve
  (Replica: copy/ queries); guide (Responder: one look request at a time, on a read view of the
  store, no lock; lower CPU priority, gives way to a busy ingest); heartbeat (here: PeerInfo
  re-put, own photos whose ingest failed queued again).
- ``_own_lock`` guards ``_own`` (own photo id -> sealed messages), read by Zenoh's queryables.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from peer.config import GuidanceConfig, NetworkConfig
from peer.features import extract_features
from peer.net import memory
from peer.net.look_handle import LookHandle
from peer.net.memprofile import start_from_environment as _memprofile
from peer.net.photos import encode_jpeg, features_message, store_features
from peer.net.replica import Replica
from peer.net.responder import ACCEPTED, Responder
from peer.net.status import StatusFile, process_figures
from peer.net.wire import Counters, Wire
from peer.net.zenoh_config import endpoints_of, make_config
from peer.sources.base import ImageSource, SourcePhoto
from protocol import (
    Cancelled,
    GuidanceDone,
    GuidanceUpdate,
    Identity,
    LookRequest,
    PeerInfo,
    PhotoPublished,
    ProtocolError,
    encode,
    keys,
    load_or_create,
    session_key,
)

__all__ = ["ACCEPTED", "HEARTBEAT_S", "LookHandle", "Peer", "encode_jpeg", "features_message", "run_peer",
           "store_features"]

log = logging.getLogger("havealook.peer")

HEARTBEAT_S = 2.0  # PeerInfo re-put interval: anti-entropy for lost puts
MAX_TOKENS = 4096  # presence tokens tracked at most (a flood of ghost tokens is not remembered)
JOIN_TIMEOUT_S = 10.0  # close(): how long each thread is waited for
REBUILD_JOIN_TIMEOUT_S = 60.0  # ... and a rebuild being prepared (it stops at its next stage)
DEFAULT_NET = NetworkConfig()
DEFAULT_GUIDANCE = GuidanceConfig()


class Peer:
    """A peer of session ``session``; use as a context manager (the Zenoh session is always closed)."""

    def __init__(
        self,
        session: str,
        secret: str,
        peer_id: str | None = None,
        *,
        db: str | os.PathLike = ":memory:",
        source: ImageSource | None = None,
        zconf: zenoh.Config | None = None,
        net: NetworkConfig = DEFAULT_NET,
        status_path: str | os.PathLike | None = None,
        store_config: Any = None,
        name: str = "",
        replica: bool = True,
        feature_config: Any = None,
        guidance: GuidanceConfig = DEFAULT_GUIDANCE,
        identity: Identity | None = None,
        move_aside_damaged: bool = False,
    ) -> None:
        keys.validate_id(session, "session")
        self.session = session
        self.peer_id = keys.validate_id(peer_id or f"p{uuid.uuid4().hex[:10]}", "peer id")
        self.key = session_key(session, secret)
        self.db = str(db)
        self.source = source
        self.net = net
        self.guidance = guidance  # the GuidanceConfig of the sessions this peer runs for look requests
        self.name = name or self.peer_id
        self.identity = identity  # None: the key file beside the store (open())
        self.status_path = Path(status_path) if status_path else None
        self.store_config = store_config
        self.feature_config = feature_config  # peer.config.FeatureConfig for own photos (None: default)
        self.published_time: float | None = None  # wall time the source's photos were all published
        self.replica = replica  # False: a bystander (e.g. `havealook look`) that keeps no replica
        self._zconf = zconf if zconf is not None else make_config(net.mode, None, net.connect, net)
        self.jpeg_dir: Path | None = None
        if net.keep_jpegs and replica and self.db != ":memory:":
            self.jpeg_dir = Path(self.db + ".photos")
        self.counters = Counters()
        self._closing = threading.Event()
        self._own_lock = threading.Lock()
        self._own: dict[str, tuple[bytes, bytes]] = {}  # own photo id -> (encoded features, encoded photo)
        self._present_lock = threading.Lock()
        self._present: set[str] = set()  # peers whose liveliness token is there (bounded: MAX_TOKENS)
        self._verified: set[str] = set()  # ... of which a verified PeerInfo arrived since the token
        self._info_bucket = (net.info_queries_per_s, time.monotonic())  # token bucket of info queries
        self._looks: dict[str, LookHandle] = {}
        self._status_file = StatusFile(self.status_path, net.status_interval_s, self.status)
        self._replica = Replica(
            self.peer_id,
            session,
            self.db,
            net=net,
            store_config=store_config,
            jpeg_dir=self.jpeg_dir,
            counters=self.counters,
            closing=self._closing,
            present=self.verified_present,
            on_tick=self._status_file.write,
            move_aside_damaged=move_aside_damaged,
        )
        self.wire: Wire | None = None
        self._responder: Responder | None = None
        self._heartbeat: threading.Thread | None = None

    # --- figures kept on the peer for its callers -----------------------------------------------

    @property
    def ingest_times(self) -> dict[str, float]:
        """Global id -> wall time it was ingested."""
        return self._replica.ingest_times

    @property
    def last_receive_time(self) -> float | None:
        return self._replica.last_receive_time

    @property
    def store_replica(self) -> Replica:
        """The replica part (for a member speaking through this peer: the web gateway's phones)."""
        return self._replica

    @property
    def rebuilds(self) -> int:
        return self._replica.rebuilds

    # --- lifecycle ----------------------------------------------------------------------------

    def __enter__(self) -> Peer:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def key_path(self) -> Path | None:
        """Where this peer's signing key is kept: ``<db>.key`` (None for a ``:memory:`` store)."""
        return None if self.db == ":memory:" else Path(self.db + ".key")

    def _load_identity(self) -> Identity:
        path = self.key_path()
        if path is None or not path.parent.is_dir():  # no folder: the store says so in one line
            return Identity()
        return load_or_create(path)

    def open(self) -> None:
        self._memprofile = _memprofile()  # $HAVEALOOK_MEMPROFILE: where the memory goes (diagnostics)
        memory.configure(self.net.malloc_mmap_threshold, self.net.malloc_arena_max)  # before Zenoh's threads
        if self.identity is None:
            self.identity = self._load_identity()
        self.wire = Wire(
            zenoh.open(self._zconf), self.session, self.key, self.counters, peer_id=self.peer_id,
            max_skew_s=self.net.max_skew_s, identity=self.identity, sender_rate=self.net.sender_rate,
            sender_burst=self.net.sender_burst, reject_level=logging.getLevelName(self.net.reject_log_level),
        )
        try:
            self._start(self.wire)
        except BaseException:
            self.close()
            raise

    def _start(self, w: Wire) -> None:
        s, me = self.session, self.peer_id
        serve_copies = self.replica and self.net.serve_copies
        self._replica.start(w, serve_copies)
        self._responder = Responder(
            w, self._replica, self.source, peer_id=me, guidance=self.guidance, net=self.net, closing=self._closing
        )
        self._responder.start()
        # Subscribers before the token: whoever sees us present can already reach us.
        if self.replica:
            # remote only: own photos reach the own store directly (same bytes), not a second time via Zenoh
            rep = self._replica
            w.subscribe_raw(keys.features_all(s), lambda k, p: rep.enqueue("features", k, p), remote_only=True)
        w.subscribe_raw(keys.infos(s), self._on_info, remote_only=True)
        w.subscribe(keys.looks(s), self._responder.on_look)
        w.subscribe(keys.cancels(s), self._responder.on_cancel)
        w.queryable(keys.features_all(s, me), lambda q: w.reply(q, self._matching_own(q, 0)))  # verified queries only
        w.queryable(keys.photos(s, me), lambda q: w.reply(q, self._matching_own(q, 1)))
        w.queryable(keys.info(s, me), lambda q: w.reply(q, [(keys.info(s, me), w.seal(self.info()))]))
        if serve_copies:
            w.queryable(keys.copies(s, me), self._replica.on_copy_query)
        if self.replica and self.net.shared_rebuild:  # rebuild once, share the result (peer.net.shared_rebuild)
            w.subscribe_raw(keys.set_states(s), self._replica.on_set_state, remote_only=True)
            w.queryable(keys.generation_parts(s, me), lambda q: self._replica.shared.on_query(w, q))
        if self.jpeg_dir is not None:
            w.subscribe_raw(keys.photos(s), lambda k, p: self._replica.enqueue("photo", k, p), remote_only=True)
        w.presence(keys.peer_tokens(s), self._on_presence)
        w.token(keys.peer_token(s, me))
        self._heartbeat = threading.Thread(target=self._heartbeat_loop, name=f"heartbeat-{me}", daemon=True)
        self._heartbeat.start()
        log.info("peer %s joined session %s (zid %s)", me, s, w.zid())

    def close(self) -> None:
        if self._closing.is_set():
            return
        self._closing.set()
        for h in list(self._looks.values()):
            h.close()
        self._replica.stop()
        if self._responder is not None:
            self._responder.stop()
        self._replica.join(JOIN_TIMEOUT_S, REBUILD_JOIN_TIMEOUT_S)
        if self._responder is not None:
            self._responder.join(JOIN_TIMEOUT_S)
        if self._heartbeat is not None:
            self._heartbeat.join(timeout=JOIN_TIMEOUT_S)
        if self.wire is not None:
            self.wire.close()
            self.wire = None
        self._status_file.write(force=True)
        if self.source is not None:
            self.source.close()
        if getattr(self, "_memprofile", None) is not None:
            self._memprofile.close()
        log.info("peer %s left session %s", self.peer_id, self.session)

    def zid(self) -> str:
        """Zenoh id of this peer's session."""
        return self._wire().zid()

    def _wire(self) -> Wire:
        if self.wire is None:
            raise RuntimeError("peer is not open")
        return self.wire

    # --- presence and own photos (Zenoh threads: keep short) --------------------------------------

    def _on_presence(self, key: str, present: bool) -> None:
        try:
            _, (pid,) = keys.parse(key, self.session)
        except (ProtocolError, ValueError) as exc:  # not a peer token of this session
            log.debug("presence on %s ignored: %s", key, exc)
            return
        if pid == self.peer_id:
            return
        with self._present_lock:
            if present and len(self._present) >= MAX_TOKENS:
                log.debug("presence token of %s ignored: %d tokens already", pid, MAX_TOKENS)
                return
            (self._present.add if present else self._present.discard)(pid)
            if not present:
                self._verified.discard(pid)
        log.info("peer %s %s", pid, "token appeared" if present else "left")
        if present and self.replica:
            self._replica.announce()  # a newcomer learns at once which photo set each replica holds
        # Ask who it is (a verified PeerInfo makes it present and lists its photos), within a rate.
        if present and self._take_info_token():
            w = self.wire
            if w is not None:
                w.get(keys.info(self.session, pid), lambda kind, k, p: self._on_info(k, p), self.net.catchup_timeout_s)

    def _take_info_token(self) -> bool:
        now = time.monotonic()
        rate = self.net.info_queries_per_s
        with self._present_lock:
            tokens, t = self._info_bucket
            tokens = min(rate, tokens + (now - t) * rate)
            ok = tokens >= 1.0
            self._info_bucket = (tokens - 1.0 if ok else tokens, now)
        return ok

    def _on_info(self, key: str, payload: bytes) -> None:
        """A PeerInfo (heartbeat or info reply; Zenoh threads): verified, it marks its peer present
        (if its token is there) and goes to the replica for catch-up."""
        w = self.wire
        if w is None:
            return
        r = w.open(key, payload, "info", PeerInfo, _info_fits)
        if r is None:
            return
        info, (pid,) = r
        if pid == self.peer_id:
            return
        with self._present_lock:
            new = pid in self._present and pid not in self._verified
            if pid in self._present:
                self._verified.add(pid)
        if new:
            log.info("peer %s present (verified)", pid)
        if self.replica:
            self._replica.on_info(info)

    def _matching_own(self, query: Any, which: int) -> Iterator[tuple[str, bytes]]:
        """(key, sealed message) of own photos whose features (0) or photo (1) key the query asks
        for, one at a time (Wire.reply takes a bounded number)."""
        with self._own_lock:
            own = list(self._own.items())
        keyfn = keys.features if which == 0 else keys.photo
        ke = query.key_expr
        w = self._wire()
        for pid, bodies in own:
            key = keyfn(self.session, self.peer_id, pid)
            if ke.intersects(key):
                yield key, w.seal_body(bodies[which])  # sealed now: fresh

    def _heartbeat_loop(self) -> None:
        while not self._closing.wait(HEARTBEAT_S):
            try:
                self._wire().put(keys.info(self.session, self.peer_id), self.info())
            except (zenoh.ZError, RuntimeError) as exc:  # session closing
                log.debug("heartbeat: %s", exc)
            if self.replica:
                self._replica.announce()  # the photo set it holds, the generation it shares
            if self.net.malloc_trim:
                memory.trim()  # what guidance and rebuilds freed goes back to the system
            # An own photo whose ingest failed (a store error) is retried like anyone else's.
            with self._own_lock:
                own = list(self._own.items())
            for pid, (body, _) in own:
                key = keys.features(self.session, self.peer_id, pid)
                if not self._replica.has(keys.global_photo_id(self.peer_id, pid)) and not self._replica.in_flight(key):
                    self._replica.enqueue_local("features", key, body)

    # --- publishing ---------------------------------------------------------------------------

    def publish_photo(
        self,
        photo_id: str,
        image: np.ndarray,
        K: np.ndarray | None = None,
        meta: dict | None = None,
        features: Any = None,
    ) -> str:
        """Share one photo (H, W[, 3]) uint8 with K (3, 3) px if known: extract features (unless
        given), put features then JPEG; returns its global id."""
        w = self._wire()
        keys.validate_id(photo_id, "photo id")
        img = np.asarray(image)
        feats = features if features is not None else extract_features(img, self.feature_config)
        h, wd = img.shape[:2]
        fmsg = features_message(self.peer_id, photo_id, feats, K, dict(meta or {}), sign=(w.identity, self.session))
        pmsg = PhotoPublished(
            self.peer_id,
            photo_id,
            wd,
            h,
            encode_jpeg(img, self.net.photo_jpeg_quality),
            K=fmsg.K,
            timestamp=fmsg.timestamp,
        )
        bf, bp = encode(fmsg), encode(pmsg)
        with self._own_lock:
            self._own[photo_id] = (bf, bp)
        fkey, pkey = (
            keys.features(self.session, self.peer_id, photo_id),
            keys.photo(self.session, self.peer_id, photo_id),
        )
        # The JPEG first: one ingest thread takes them in order, so a photo listed in the store
        # has its JPEG on disk (a page asking /api/photo/<id> for a listed id gets it).
        if self.jpeg_dir is not None:
            self._replica.enqueue_local("photo", pkey, bp)
        self._replica.enqueue_local("features", fkey, bf)  # own replica: same bytes as everyone else's
        w.put(fkey, sealed=w.seal_body(bf))
        w.put(pkey, sealed=w.seal_body(bp))
        return keys.global_photo_id(self.peer_id, photo_id)

    def publish_source_photos(self, should_stop: Callable[[], bool] | None = None) -> list[str]:
        """Publish every photo of the image source (until should_stop()); then announce the catalogue."""
        if self.source is None:
            return []
        out = []
        for p in self.source.photos():
            if self._closing.is_set() or (should_stop is not None and should_stop()):
                break
            out.append(self._publish_source_photo(p))
        self._wire().put(keys.info(self.session, self.peer_id), self.info())
        self.published_time = time.time()
        return out

    def ingest_local(self, key: str, sealed: bytes, kind: str = "features") -> None:
        """Queue sealed bytes this process published on ``key`` for its own replica (remote-only
        subscribers do not see them): a member speaking through this peer (the web gateway's phones)."""
        self._replica.enqueue(kind, key, sealed)

    def _publish_source_photo(self, p: SourcePhoto) -> str:
        return self.publish_photo(p.photo_id, p.image, p.K, p.meta)

    def info(self) -> PeerInfo:
        with self._own_lock:
            ids = tuple(sorted(self._own))
        held = self._replica.held_for_info() if self.replica and self.net.serve_copies else ()
        return PeerInfo(
            self.peer_id,
            name=self.name,
            photos=len(ids),
            photo_ids=ids,
            held=held,
            source=self.source.kind if self.source is not None else "none",
            can_answer=self.source is not None,
            timestamp=time.time(),
        )

    # --- queries of the local state ---------------------------------------------------------------

    def present(self) -> set[str]:
        """Ids of the other peers present now: liveliness token there and a PeerInfo since, signed
        by the key the id is bound to (``verified_present``). Tokens alone never count: with a
        wrong secret nobody is present."""
        return self.verified_present()

    def verified_present(self) -> set[str]:
        """Ids of the other peers whose token is there and whose PeerInfo verified since."""
        with self._present_lock:
            return self._present & self._verified

    def photo_ids(self) -> list[str]:
        """Global ids of the photos in this peer's replica."""
        return self._replica.photo_ids()

    def wait_for_photos(self, n: int, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while self._replica.count() < n:
            if time.monotonic() > end:
                return False
            time.sleep(0.05)
        return True

    def status(self) -> dict[str, Any]:
        rep = self._replica.status()
        with self._own_lock:
            own = sorted(self._own)
        return {
            "peer_id": self.peer_id,
            "session": self.session,
            "endpoints": endpoints_of(self._zconf),  # {"listen": [...], "connect": [...]}
            "photos": rep["photos"],
            "n_photos": rep["n_photos"],
            "jpegs": rep["jpegs"],
            "own": own,
            "present": sorted(self.present()),
            "counters": self.counters.copy(),
            "store": rep["store"],
            "store_state": rep["store_state"],
            "time": time.time(),
            "published_time": self.published_time,
            "last_ingest_time": rep["last_ingest_time"],
            "received_keys": rep["received_keys"],
            "last_receive_time": rep["last_receive_time"],
            "rebuilds": rep["rebuilds"],  # {"computed", "installed_shared", "published"}: shared rebuilds
            **process_figures(),
        }

    # --- look requests: asking ----------------------------------------------------------------

    def look(
        self,
        photo_id: str,
        target: tuple[float, float] | None = None,
        request_id: str | None = None,
        requester: str | None = None,
    ) -> LookHandle:
        """Publish "have a look at photo_id" (global "<peer>.<photo>") with the target pixel (x, y)
        in it (None: its centre); the handle gathers the answers. ``requester``: the member asking
        when it is not this peer itself (a phone joined through the web gateway)."""
        w = self._wire()
        rid = request_id or uuid.uuid4().hex[:12]
        req = LookRequest(rid, requester or self.peer_id, photo_id, target=target, timestamp=time.time())
        handle = LookHandle(req, self, expected=self.present())
        handle._subscriber = w.subscribe(
            keys.answers(self.session, rid), lambda smp: self._on_answer(handle, smp), keep=False
        )
        self._looks[rid] = handle
        handle.t0 = time.monotonic()
        w.put(keys.look(self.session, req.requester, rid), req)
        return handle

    def cancel_look(self, request_id: str, reason: str) -> None:
        """Ask every responder to stop guidance for one of this peer's requests (as its requester:
        responders stop only for the member that asked)."""
        h = self._looks.get(request_id)
        requester = h.request.requester if h is not None else self.peer_id
        self._wire().put(
            keys.cancel(self.session, request_id),
            Cancelled(request_id, requester, reason=reason, timestamp=time.time()),
        )

    def _on_answer(self, handle: LookHandle, sample: Any) -> None:
        w = self.wire
        if w is None:
            return

        key = str(sample.key_expr)
        r = w.open_full(key, sample.payload.to_bytes(), "answer", GuidanceUpdate | GuidanceDone, _answer_fits)
        if r is None:
            return
        msg, _, env = r
        # Bound to its request: ids inside = ids of its key (checked), the responder id bound to its
        # signing key (the wire), and the responder was asked: present when the look went out or
        # since, or this process itself (a member speaking through it: the web gateway's phones).
        if not (msg.responder in handle.expected or env.signer == w.identity.public
                or msg.responder in self.verified_present()):
            w.reject(key, ProtocolError(f"answer from {msg.responder}, who was not asked"))
            return
        handle._receive(msg)


def _info_fits(info: PeerInfo, ids: list[str]) -> None:
    if info.peer_id != ids[0]:
        raise ProtocolError("peer info does not match its key")


def _answer_fits(msg: GuidanceUpdate | GuidanceDone, ids: list[str]) -> None:
    """An answer is bound to its request: the ids inside must be those of its key."""
    if [msg.request_id, msg.responder] != ids:
        raise ProtocolError("answer does not match its key")


def run_peer(
    session: str,
    secret: str,
    peer_id: str,
    *,
    db: str,
    source_factory: Callable[[], ImageSource | None] | None = None,
    zconf: zenoh.Config | None = None,
    net: NetworkConfig = DEFAULT_NET,
    status_path: str | None = None,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
    guidance: GuidanceConfig = DEFAULT_GUIDANCE,
) -> dict[str, Any]:
    """Run one peer until ``duration_s`` passes or ``stop`` is set; returns its final status.

    Suitable as a multiprocessing (spawn) target: everything it needs is passed in.
    """
    source = source_factory() if source_factory is not None else None
    stop = stop or threading.Event()
    with Peer(
        session, secret, peer_id, db=db, source=source, zconf=zconf, net=net, status_path=status_path,
        guidance=guidance,
    ) as p:
        p.publish_source_photos()
        end = None if duration_s is None else time.monotonic() + duration_s
        while not stop.wait(0.2):
            if end is not None and time.monotonic() > end:
                break
        return p.status()
