"""The Peer: one phone on a Have-a-Look session over Zenoh.

What it does
- Presence: a liveliness token ``havealook/<s>/peer/<me>``; a liveliness subscriber (with history)
  tells it who is there and who left (a SIGKILLed peer's token goes within ~10 ms).
- Sharing: each own photo is published twice with CongestionControl.BLOCK: PhotoFeatures (what
  replicas ingest) and PhotoPublished (the JPEG). Own photos go through the same signed
  encode/decode path into the own store, so every replica holds bit-identical features.
- Replica: every PhotoFeatures received is verified (HMAC), decoded, checked against its key and
  ingested into the peer's own SQLite Store exactly once (dedup by global id before decoding);
  anything forged or malformed is logged ("rejected ...") and dropped, nothing is stored.
- Catch-up (late joiners, peers coming back, messages lost): each peer serves its OWN photos from
  queryables (features/<me>/*, photo/<me>/*) and its PeerInfo (info/<me>, also re-put as a
  heartbeat) which lists its photo ids. Whoever sees a PeerInfo listing ids it lacks fetches
  exactly those with get() (QueryTarget.ALL, ConsolidationMode.NONE). Every replica also serves
  every OTHER peer's photo it holds on copy/<me>/<peer>/<photo> (rebuilt from its store, signed
  with the session key) and lists them in PeerInfo.held: a photo whose publisher is not present
  (it died or left) is fetched from one replica that holds it (one at a time, another after
  REFETCH_AFTER_S), so a late joiner still gets it; ingest is idempotent, so a copy that races
  the original changes nothing.
- Bursts: the ingest thread takes everything queued (up to NetworkConfig.ingest_batch_max) and
  stores the photos among it in ONE transaction (Store.add_photos: quantised and ranked before it
  returns). Dictionary rebuilds are not done per photo: once no photo has arrived for
  rebuild_debounce_s, a rebuild that is due (the store's policy), or a settle rebuild of photos
  added since the last one, is computed in a background thread (Store.prepare_rebuild: the store
  answers guidance from its current dictionary meanwhile) and installed by the ingest thread. Why not zenoh.ext
  AdvancedPublisher history: it lives only in the publisher's memory (lost on restart, bounded by
  a sample count) and replays everything to every late joiner; the id list makes the fetch
  incremental and the queryable serves whatever the peer has, restarted or not.
- Look requests: ``look(photo_id)`` publishes a LookRequest; every other peer runs a guidance
  session on its own camera in its guidance thread and streams GuidanceUpdate then GuidanceDone
  on ``answer/<request>/<me>``; the requester's LookHandle gathers them and can cancel.

Threads: Zenoh callbacks only verify small control messages and enqueue; one ingest thread owns
the Store's writes; a rebuild thread while a rebuild is prepared; one guidance thread reads the
store under _store_lock; one serving thread answers copy/ queries from the store; one heartbeat
thread.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from peer.config import NetworkConfig
from peer.sources.base import ImageSource, SourcePhoto
from protocol import (
    Cancelled,
    GuidanceDone,
    GuidanceUpdate,
    LookRequest,
    PeerInfo,
    PhotoFeatures,
    PhotoPublished,
    ProtocolError,
    keys,
    seal,
    session_key,
    unseal,
)
from protocol.limits import MAX_LIST

log = logging.getLogger("havealook.peer")

HEARTBEAT_S = 2.0  # PeerInfo re-put interval: anti-entropy for lost puts
REMOTE = zenoh.Locality.REMOTE
ACCEPTED = "accepted"  # state of the first update a responder sends: it has started guidance
REFETCH_AFTER_S = 15.0  # a fetch not answered by then may be asked again
DEFAULT_NET = NetworkConfig()


def _now() -> float:
    return time.time()


def encode_jpeg(image: np.ndarray, quality: int = 90, width: int | None = None) -> bytes:
    """JPEG bytes of a (H, W[, 3]) uint8 image, optionally downscaled to ``width`` px."""
    import cv2

    img = np.asarray(image)
    if width and img.shape[1] > width:
        h = max(1, round(img.shape[0] * width / img.shape[1]))
        img = cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def features_message(
    peer_id: str, photo_id: str, feats: Any, K: np.ndarray | None, meta: dict, timestamp: float | None = None
) -> PhotoFeatures:
    """The compact wire form of a sofa_store Features (scales/angles as float16; a store holds them
    as float32 of those float16 values, so a copy rebuilt from a store is the same content)."""
    return PhotoFeatures(
        peer_id=peer_id,
        photo_id=photo_id,
        width=int(feats.width),
        height=int(feats.height),
        keypoints=np.asarray(feats.keypoints, np.float32),
        descriptors=np.asarray(feats.descriptors, np.uint8),
        scales=np.asarray(feats.scales).astype(np.float16),
        angles=np.asarray(feats.angles).astype(np.float16),
        K=None if K is None else np.asarray(K, float),
        timestamp=_now() if timestamp is None else float(timestamp),
        meta=meta,
    )


def store_features(msg: PhotoFeatures):
    """sofa_store Features from a PhotoFeatures message (float32 scales/angles)."""
    from sofa_store.features import Features

    return Features(
        keypoints=msg.keypoints.astype(np.float32),
        descriptors=msg.descriptors,
        scales=msg.scales.astype(np.float32),
        angles=msg.angles.astype(np.float32),
        width=msg.width,
        height=msg.height,
    )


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
        self.peer._put(
            keys.cancel(self.peer.session, self.request_id),
            Cancelled(self.request_id, self.peer.peer_id, reason=reason, timestamp=_now()),
        )

    def close(self) -> None:
        if self._subscriber is not None:
            try:
                self._subscriber.undeclare()
            except Exception:  # session already closed
                pass
            self._subscriber = None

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


class _Stop(Exception):
    """Raised inside a guidance loop when the request was cancelled or the peer is closing."""


class _ReportingSession:
    """Wraps a GuidanceSession: every step it takes is streamed to the requester as a GuidanceUpdate."""

    def __init__(self, peer: Peer, req: LookRequest, inner: Any, frame: np.ndarray) -> None:
        self.peer, self.req, self.inner = peer, req, inner
        self.step = 0
        self.last_centred = False
        with peer._store_lock:
            self.last_centred = self.peer._send_update(req, inner.step_result, frame, 0, inner)

    def _check(self) -> None:
        if self.peer._closing.is_set() or self.req.request_id in self.peer._cancelled:
            raise _Stop()

    @property
    def step_result(self) -> Any:
        return self.inner.step_result

    @property
    def done(self) -> bool:
        return bool(self.inner.done)

    @property
    def outcome(self) -> str:
        return str(self.inner.outcome)

    def feed(self, frame: np.ndarray) -> Any:
        self._check()
        with self.peer._store_lock:
            return self.inner.feed(frame)

    def capture(self, frame: np.ndarray) -> Any:
        self._check()
        with self.peer._store_lock:
            res = self.inner.capture(frame)
        self.step += 1
        with self.peer._store_lock:
            self.last_centred = self.peer._send_update(self.req, res, frame, self.step, self.inner)
        return res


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
    ) -> None:
        keys.validate_id(session, "session")
        self.session = session
        self.peer_id = keys.validate_id(peer_id or f"p{uuid.uuid4().hex[:10]}", "peer id")
        self.key = session_key(session, secret)
        self.db = str(db)
        self.source = source
        self.net = net
        self.name = name or self.peer_id
        self.status_path = Path(status_path) if status_path else None
        self.store_config = store_config
        self.feature_config = feature_config  # peer.config.FeatureConfig for own photos (None: default)
        self.published_time: float | None = None  # wall time the source's photos were all published
        self.replica = replica  # False: a bystander (e.g. `havealook look`) that keeps no replica
        if zconf is None:
            from peer.net.zenoh_config import make_config

            zconf = make_config(net.mode, None, net.connect, net)
        self._zconf = zconf
        self.jpeg_dir: Path | None = None
        if net.keep_jpegs and replica and self.db != ":memory:":
            self.jpeg_dir = Path(self.db + ".photos")
        # state shared between threads (guarded by _lock where mutated from several)
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._ingest_q: queue.Queue = queue.Queue()
        self._guide_q: queue.Queue = queue.Queue()
        self._own: dict[str, tuple[bytes, bytes]] = {}  # own photo id -> (sealed features, sealed photo)
        self._have: set[str] = set()  # global ids in the store
        self._have_jpeg: set[str] = set()
        self._seen_keys: set[str] = set()  # distinct features keys received (before verification)
        self.last_receive_time: float | None = None  # wall time a new features key last arrived
        self._queued: dict[str, int] = {}  # key -> messages for it waiting in the ingest queue
        self._asked: dict[str, float] = {}  # key -> monotonic time a fetch was sent
        self._present: set[str] = set()
        self._infos: dict[str, PeerInfo] = {}
        self._looks: dict[str, LookHandle] = {}
        self._cancelled: set[str] = set()
        self.counters: dict[str, int] = {
            "received": 0,
            "ingested": 0,
            "duplicates": 0,
            "rejected": 0,
            "jpegs": 0,
            "ingest_errors": 0,
        }
        self.ingest_times: dict[str, float] = {}  # global id -> wall time it was ingested
        self._ready = threading.Event()
        self._store_error: str | None = None
        self._store: Any = None  # opened by the ingest thread; guidance reads it under _store_lock
        self._store_lock = threading.RLock()  # add_photo (ingest) vs guidance steps (in-memory reads)
        self._threads: list[threading.Thread] = []
        self._z: Any = None
        self._decls: list[Any] = []
        self._store_stats: dict[str, Any] = {}
        self._last_status = 0.0
        self._serve_q: queue.Queue = queue.Queue()  # copy/ queries waiting for the serving thread
        self._rebuilding = False  # a rebuild is being prepared in the background
        self._last_added = -1e9  # monotonic time photos were last stored (debounce of rebuilds)
        self._last_rebuild_end = -1e9  # monotonic time the last background rebuild ended
        self._store_state: dict[str, Any] = {}  # generation, words, fingerprint, unsettled, ... (status)
        self.rebuilds = 0  # background rebuilds installed
        self._rebuild_thread: threading.Thread | None = None
        self._pending_rebuild: Any = None  # a prepared rebuild waiting for a guidance session to end
        self._guiding = False  # a guidance session is running on the store (no rebuild installed then)

    # --- lifecycle ----------------------------------------------------------------------------

    def __enter__(self) -> Peer:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        self._z = zenoh.open(self._zconf)
        try:
            self._start()
        except BaseException:
            self.close()
            raise

    def _start(self) -> None:
        z, s, me = self._z, self.session, self.peer_id
        self._threads = [
            threading.Thread(target=self._ingest_loop, name=f"ingest-{me}", daemon=True),
            threading.Thread(target=self._guide_loop, name=f"guide-{me}", daemon=True),
        ]
        self._threads[0].start()
        if not self._ready.wait(60) or self._store_error is not None:
            raise RuntimeError(f"the store {self.db} did not open: {self._store_error or 'timeout'}")
        self._threads[1].start()
        # Subscribers before the token: whoever sees us present can already reach us.
        if self.replica:
            self._decls += [
                # REMOTE: own photos reach the own store directly (same bytes), not a second time via Zenoh
                z.declare_subscriber(
                    keys.features_all(s), lambda smp: self._on_data(smp, "features"), allowed_origin=REMOTE
                ),
                z.declare_subscriber(keys.infos(s), self._on_info_sample),
            ]
        self._decls += [
            z.declare_subscriber(keys.looks(s), self._on_look_sample),
            z.declare_subscriber(keys.cancels(s), self._on_cancel_sample),
            z.declare_queryable(keys.features_all(s, me), self._serve_features),
            z.declare_queryable(keys.photos(s, me), self._serve_photos),
            z.declare_queryable(keys.info(s, me), self._serve_info),
        ]
        if self.replica and self.net.serve_copies:
            sv = threading.Thread(target=self._serve_loop, name=f"serve-{me}", daemon=True)
            sv.start()
            self._threads.append(sv)
            self._decls.append(z.declare_queryable(keys.copies(s, me), self._serve_q.put))
        if self.jpeg_dir is not None:
            self._decls.append(
                z.declare_subscriber(keys.photos(s), lambda smp: self._on_data(smp, "photo"), allowed_origin=REMOTE)
            )
        self._decls.append(z.liveliness().declare_subscriber(keys.peer_tokens(s), self._on_presence, history=True))
        self._token = z.liveliness().declare_token(keys.peer_token(s, me))
        hb = threading.Thread(target=self._heartbeat_loop, name=f"heartbeat-{me}", daemon=True)
        hb.start()
        self._threads.append(hb)
        log.info("peer %s joined session %s (zid %s)", me, s, z.zid())

    def close(self) -> None:
        if self._closing.is_set():
            return
        self._closing.set()
        for h in list(self._looks.values()):
            h.close()
        self._ingest_q.put(None)
        self._guide_q.put(None)
        self._serve_q.put(None)
        for t in self._threads:
            t.join(timeout=10)
        if self._rebuild_thread is not None:
            self._rebuild_thread.join(timeout=60)  # it stops at its next stage (a few seconds at most)
        if self._z is not None:
            try:
                self._z.close()
            except Exception as exc:  # pragma: no cover - closing twice
                log.debug("zenoh close: %s", exc)
            self._z = None
        self._write_status(force=True)
        if self.source is not None:
            self.source.close()
        log.info("peer %s left session %s", self.peer_id, self.session)

    # --- Zenoh helpers ------------------------------------------------------------------------

    def _put(self, key: str, msg: Any, sealed: bytes | None = None) -> None:
        if self._z is None:
            raise RuntimeError("peer is not open")
        self._z.put(
            key,
            sealed if sealed is not None else seal(self.key, msg),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def _get(self, selector: str) -> None:
        """Ask every matching queryable; replies land in the ingest queue (non-blocking)."""

        def on_reply(reply: Any) -> None:
            ok = reply.ok
            if ok is None:
                return
            key = str(ok.key_expr)
            try:
                kind = keys.parse(key, self.session)[0]
            except ProtocolError as exc:
                self._reject(key, exc)
                return
            if kind in ("features", "photo", "copy"):
                self._enqueue(kind, key, ok.payload.to_bytes())
            else:
                self._ingest_q.put((kind, key, ok.payload.to_bytes()))

        self._z.get(
            selector,
            on_reply,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.QueryConsolidation(zenoh.ConsolidationMode.NONE),
            timeout=self.net.catchup_timeout_s,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def _reject(self, key: str, exc: Exception) -> None:
        with self._lock:
            self.counters["rejected"] += 1
        log.warning("rejected message on %s: %s", key, exc)

    def _open_msg(self, key: str, payload: bytes, kind: str, want: type) -> Any:
        """Verify, decode and check a message against its key; None (logged) if anything is wrong."""
        try:
            k, ids = keys.parse(key, self.session)
            if k != kind:
                raise ProtocolError(f"expected a {kind} key")
            msg = unseal(self.key, payload)
            if not isinstance(msg, want):
                raise ProtocolError(f"a {type(msg).__name__} on a {kind} key")
            return msg, ids
        except ProtocolError as exc:
            self._reject(key, exc)
            return None

    # --- callbacks (Zenoh threads: keep short) --------------------------------------------------

    def _on_data(self, sample: Any, kind: str) -> None:
        self._enqueue(kind, str(sample.key_expr), sample.payload.to_bytes())

    def _enqueue(self, kind: str, key: str, payload: bytes) -> None:
        """Queue a photo/features message for the ingest thread; remember its key as in flight."""
        with self._lock:
            self._queued[key] = self._queued.get(key, 0) + 1
            if kind == "features" and key not in self._seen_keys:
                self._seen_keys.add(key)  # transport figure: distinct feature sets that reached us
                self.last_receive_time = _now()
        self._ingest_q.put((kind, key, payload))

    def _on_info_sample(self, sample: Any) -> None:
        self._ingest_q.put(("info", str(sample.key_expr), sample.payload.to_bytes()))

    def _on_presence(self, sample: Any) -> None:
        try:
            _, (pid,) = keys.parse(str(sample.key_expr), self.session)
        except (ProtocolError, ValueError):
            return
        if pid == self.peer_id:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            with self._lock:
                self._present.add(pid)
            log.info("peer %s present", pid)
            # Catch up with it: its PeerInfo lists its photos; missing ones are then fetched.
            if self.replica:
                self._ingest_q.put(("ask_info", pid, b""))
        else:
            with self._lock:
                self._present.discard(pid)
            log.info("peer %s left", pid)

    def _on_look_sample(self, sample: Any) -> None:
        r = self._open_msg(str(sample.key_expr), sample.payload.to_bytes(), "look", LookRequest)
        if r is None:
            return
        msg, (requester, rid) = r
        if msg.requester != requester or msg.request_id != rid:
            self._reject(str(sample.key_expr), ProtocolError("look request does not match its key"))
            return
        if requester != self.peer_id:
            self._guide_q.put(msg)

    def _on_cancel_sample(self, sample: Any) -> None:
        r = self._open_msg(str(sample.key_expr), sample.payload.to_bytes(), "cancel", Cancelled)
        if r is not None:
            with self._lock:
                self._cancelled.add(r[0].request_id)

    def _on_answer_sample(self, handle: LookHandle, sample: Any) -> None:
        r = self._open_msg(str(sample.key_expr), sample.payload.to_bytes(), "answer", GuidanceUpdate | GuidanceDone)
        if r is None:
            return
        msg, (rid, responder) = r
        if msg.request_id != rid or msg.responder != responder:
            self._reject(str(sample.key_expr), ProtocolError("answer does not match its key"))
            return
        handle._receive(msg)

    def _serve_features(self, query: Any) -> None:
        with query:
            for key, sealed in self._matching_own(query, 0):
                query.reply(key, sealed)

    def _serve_photos(self, query: Any) -> None:
        with query:
            for key, sealed in self._matching_own(query, 1):
                query.reply(key, sealed)

    def _matching_own(self, query: Any, which: int) -> list[tuple[str, bytes]]:
        """(key, sealed message) of own photos whose features (0) or photo (1) key the query asks for."""
        with self._lock:
            own = list(self._own.items())
        keyfn = keys.features if which == 0 else keys.photo
        ke = query.key_expr
        out = []
        for pid, sealed in own:
            key = keyfn(self.session, self.peer_id, pid)
            if ke.intersects(key):
                out.append((key, sealed[which]))
        return out

    def _serve_loop(self) -> None:
        """Answer copy/<me>/... queries (store reads may wait for an ingest batch: not in Zenoh's threads)."""
        while True:
            query = self._serve_q.get()
            if query is None or self._closing.is_set():
                return
            try:
                with query:
                    for key, sealed in self._matching_copies(query):
                        query.reply(key, sealed)
            except Exception as exc:  # closing, or the querier went away
                log.debug("copy query not answered: %s", exc)

    def _held(self) -> list[str]:
        """Global ids of other peers' photos in this replica, sorted."""
        mine = self.peer_id + "."
        with self._lock:
            return sorted(g for g in self._have if not g.startswith(mine))

    def _matching_copies(self, query: Any) -> list[tuple[str, bytes]]:
        """(copy key, sealed PhotoFeatures rebuilt from the store) of held photos the query asks for."""
        store = self._store
        if store is None:
            return []
        ke = query.key_expr
        out = []
        for gid in self._held():
            origin, pid = keys.split_global_photo_id(gid)
            key = keys.copy(self.session, self.peer_id, origin, pid)
            if not ke.intersects(key):
                continue
            try:
                feats, K, meta = store.features(gid), store.photo_K(gid), dict(store.photo_meta(gid) or {})
            except Exception:  # closed meanwhile
                continue
            # the ingest added peer/photo/timestamp to the sender's meta: give the original back
            ts = meta.pop("timestamp", 0.0)
            meta.pop("peer", None)
            meta.pop("photo", None)
            out.append((key, seal(self.key, features_message(origin, pid, feats, K, meta, timestamp=ts))))
        return out

    def _serve_info(self, query: Any) -> None:
        with query:
            query.reply(keys.info(self.session, self.peer_id), seal(self.key, self.info()))

    # --- ingest thread ------------------------------------------------------------------------

    def _open_store(self) -> Any:
        from sofa_store import Store

        if self.store_config is not None:
            return Store(self.db, config=self.store_config)
        return Store(self.db)

    def _ingest_loop(self) -> None:
        try:
            store = self._open_store()
        except Exception as exc:
            self._store_error = f"{type(exc).__name__}: {exc}"
            self._ready.set()
            return
        self._store = store
        try:
            self._have = set(store.photo_ids())
            self._store_stats = _safe_stats(store)
            if self.jpeg_dir is not None:
                self.jpeg_dir.mkdir(parents=True, exist_ok=True)
                self._have_jpeg = {p.stem for p in self.jpeg_dir.glob("*.jpg")}
            self._ready.set()
            self._refresh_store_state(store)
            while True:
                try:
                    item = self._ingest_q.get(timeout=self.net.status_interval_s)
                except queue.Empty:
                    self._maybe_rebuild(store)
                    self._write_status()
                    continue
                items = [item]
                while item is not None and len(items) < max(1, self.net.ingest_batch_max):
                    try:
                        item = self._ingest_q.get_nowait()
                    except queue.Empty:
                        break
                    items.append(item)
                if items[-1] is None or self._closing.is_set():
                    # Closing: leave the backlog (nothing of it is stored yet; catch-up fetches it
                    # next time) rather than outlive the caller's grace period.
                    break
                self._ingest_items(store, items)
                self._maybe_rebuild(store)
                # rate-limited (status_interval_s); also while a backlog is ingested, or the
                # status file (what launchers watch for convergence) lags by the whole backlog
                self._write_status()
        finally:
            self._ready.set()
            with self._store_lock:
                self._store_stats = _safe_stats(store)
                self._store = None
                store.close()

    def _ingest_items(self, store: Any, items: list[tuple[str, str, Any]]) -> None:
        """Handle what the ingest thread took from its queue: control messages one by one, the
        photos among them in one store transaction."""
        batch: list[tuple[str, str, PhotoFeatures]] = []  # (global id, key, message)
        feature_keys = []
        try:
            for kind, key, payload in items:
                if kind in ("features", "copy"):
                    feature_keys.append(key)
                    try:
                        r = self._open_features(kind, key, payload, {g for g, _, _ in batch})
                    except Exception as exc:  # one bad message must not stop the replica
                        with self._lock:
                            self.counters["ingest_errors"] += 1
                        log.exception("ingest of %s failed: %s", key, exc)
                        continue
                    if r is not None:
                        batch.append(r)
                    continue
                try:
                    if kind == "rebuilt":
                        self._install_rebuild(store, payload)
                    else:
                        self._ingest_one(store, kind, key, payload)
                except Exception as exc:
                    with self._lock:
                        self.counters["ingest_errors"] += 1
                    log.exception("ingest of %s %s failed: %s", kind, key, exc)
                finally:
                    if kind == "photo":
                        self._unqueue(key)
            if batch:
                try:
                    self._store_batch(store, batch)
                except Exception as exc:  # a store error: anti-entropy fetches them again
                    with self._lock:
                        self.counters["ingest_errors"] += len(batch)
                    log.exception("ingest of %d photos failed: %s", len(batch), exc)
        finally:
            for key in feature_keys:
                self._unqueue(key)

    def _unqueue(self, key: str) -> None:
        with self._lock:
            n = self._queued.pop(key, 1) - 1
            if n > 0:
                self._queued[key] = n

    def _open_features(
        self, kind: str, key: str, payload: bytes, pending: set[str]
    ) -> tuple[str, str, PhotoFeatures] | None:
        """Check a features (or copy) message against its key: (global id, key, message), or None
        (a duplicate, or rejected and logged)."""
        self.counters["received"] += 1
        try:
            k, ids = keys.parse(key, self.session)
        except ProtocolError as exc:
            self._reject(key, exc)
            return None
        if k != kind:
            self._reject(key, ProtocolError(f"a {kind} arrived on a {k} key"))
            return None
        origin = ids if kind == "features" else ids[1:]  # copy/<relay>/<peer>/<photo>
        gid = keys.global_photo_id(*origin)
        # Dedup before verifying/decoding: a photo arrives live, from catch-up, from heartbeats...
        if gid in self._have or gid in pending:
            self.counters["duplicates"] += 1
            return None
        r = self._open_msg(key, payload, kind, PhotoFeatures)
        if r is None:
            return None
        msg = r[0]
        if (msg.peer_id, msg.photo_id) != tuple(origin):
            self._reject(key, ProtocolError(f"{kind} message for {msg.peer_id}.{msg.photo_id} on key of {gid}"))
            return None
        return gid, key, msg

    def _store_batch(self, store: Any, batch: list[tuple[str, str, PhotoFeatures]]) -> None:
        """Ingest checked photos in one transaction (one by one if one of them is refused)."""
        items = []
        for gid, _, msg in batch:
            meta = dict(msg.meta)
            meta.update({"peer": msg.peer_id, "photo": msg.photo_id, "timestamp": msg.timestamp})
            items.append((gid, store_features(msg), msg.K, meta))
        rebuild = None if not self.net.background_rebuild else False
        stored: list[str] = []
        try:
            with self._store_lock:
                store.add_photos(items, rebuild=rebuild)
            stored = [b[0] for b in batch]
        except ValueError:
            for (gid, key, _), it in zip(batch, items, strict=True):
                try:
                    with self._store_lock:
                        store.add_photos([it], rebuild=rebuild)
                    stored.append(gid)
                except ValueError as exc:  # same id, other content: keep what we have
                    self._reject(key, ProtocolError(f"conflicting content for {gid}: {exc}"))
        now = _now()
        with self._lock:
            self._have.update(stored)
        for gid in stored:
            self.ingest_times[gid] = now
        self.counters["ingested"] += len(stored)
        if stored:
            self._last_added = time.monotonic()
            log.debug("ingested %d photos (%s ...)", len(stored), stored[0])
        self._refresh_store_state(store)

    # --- dictionary rebuilds (debounced, in the background) -------------------------------------

    def _maybe_rebuild(self, store: Any) -> None:
        """Start a background rebuild once the burst is over (see the module docstring)."""
        if self._pending_rebuild is not None and not self._guiding:
            self._install_rebuild(store, self._pending_rebuild)
        if not self.net.background_rebuild or self._rebuilding or self._closing.is_set():
            return
        if self._pending_rebuild is not None:
            return
        now = time.monotonic()
        if now - self._last_added < self.net.rebuild_debounce_s:
            return
        if not store.rebuild_due():
            if not self.net.settle_rebuild or store.unsettled() == 0 or len(store) < 2:
                return
            last = store.last_build_s if np.isfinite(store.last_build_s) else 0.0
            if now - self._last_rebuild_end < self.net.settle_gap_factor * last:
                return
        self._rebuilding = True
        self._refresh_store_state(store)
        # not a daemon: a thread killed inside OpenCV at interpreter exit aborts the process; close()
        # cancels it (between stages) and joins it
        t = threading.Thread(target=self._rebuild_worker, args=(store,), name=f"rebuild-{self.peer_id}")
        self._rebuild_thread = t
        t.start()

    def _rebuild_worker(self, store: Any) -> None:
        from sofa_store.store import RebuildCancelled

        rb = None
        try:
            rb = store.prepare_rebuild(cancel=self._closing.is_set)
        except RebuildCancelled:
            return
        except Exception as exc:
            log.exception("rebuild failed: %s", exc)
        self._ingest_q.put(("rebuilt", "", rb))

    def _install_rebuild(self, store: Any, rb: Any) -> None:
        self._rebuilding = False
        self._last_rebuild_end = time.monotonic()
        if rb is None:
            return
        if self._guiding:  # installed once the guidance session ends (_maybe_rebuild)
            self._pending_rebuild = rb
            return
        self._pending_rebuild = None
        with self._store_lock:
            ok = store.install_rebuild(rb)
        if ok:
            self.rebuilds += 1
            log.info("rebuilt the dictionary of %d photos in %.2f s", len(rb.ids), rb.seconds)
        self._refresh_store_state(store)

    def _refresh_store_state(self, store: Any) -> None:
        """What the status file says about the store (cheap: no Kendall figures)."""
        try:
            words = len(store.ranks()[0])
            self._store_state = {
                "photos": len(store),
                "generation": int(store.generation),
                "words": words,
                "fingerprint": store.fingerprint(),
                "unsettled": int(store.unsettled()),
                "rebuilding": self._rebuilding,
                "rebuilds": self.rebuilds,
                "last_build_s": float(store.last_build_s) if np.isfinite(store.last_build_s) else None,
                "time": _now(),
            }
        except Exception as exc:  # a store without a dictionary yet
            self._store_state = {"error": str(exc), "rebuilding": self._rebuilding, "time": _now()}

    def _ingest_one(self, store: Any, kind: str, key: str, payload: bytes) -> None:
        if kind == "ask_info":
            if self._z is not None and not self._closing.is_set():
                self._get(keys.info(self.session, key))
            return
        if kind == "info":
            r = self._open_msg(key, payload, "info", PeerInfo)
            if r is None:
                return
            info, (pid,) = r
            if info.peer_id != pid:
                self._reject(key, ProtocolError("peer info does not match its key"))
                return
            if pid != self.peer_id:
                self._infos[pid] = info
                self._fetch_missing(info)
            return
        if kind != "photo":
            raise ValueError(f"unknown ingest item {kind!r}")
        self.counters["received"] += 1
        try:
            k, ids = keys.parse(key, self.session)
        except ProtocolError as exc:
            self._reject(key, exc)
            return
        if k != kind:
            self._reject(key, ProtocolError(f"a {kind} arrived on a {k} key"))
            return
        gid = keys.global_photo_id(*ids)
        if gid in self._have_jpeg:
            self.counters["duplicates"] += 1
            return
        r = self._open_msg(key, payload, kind, PhotoPublished)
        if r is None:
            return
        msg = r[0]
        if (msg.peer_id, msg.photo_id) != tuple(ids):
            self._reject(key, ProtocolError(f"{kind} message for {msg.peer_id}.{msg.photo_id} on key of {gid}"))
            return
        assert self.jpeg_dir is not None
        tmp = self.jpeg_dir / f".{gid}.tmp"
        tmp.write_bytes(msg.jpeg)
        os.replace(tmp, self.jpeg_dir / f"{gid}.jpg")
        self._have_jpeg.add(gid)
        self.counters["jpegs"] += 1

    def _fetch_missing(self, info: PeerInfo) -> None:
        now = time.monotonic()
        for pid in info.photo_ids:
            gid = keys.global_photo_id(info.peer_id, pid)
            wanted = [("features", keys.features(self.session, info.peer_id, pid), gid in self._have)]
            if self.jpeg_dir is not None:
                wanted.append(("photo", keys.photo(self.session, info.peer_id, pid), gid in self._have_jpeg))
            for _, key, have in wanted:
                if have or key in self._queued or now - self._asked.get(key, -1e9) < REFETCH_AFTER_S:
                    continue
                self._asked[key] = now
                self._get(key)
        if not self.net.serve_copies or not info.held:
            return
        present = self.present()
        for gid in info.held:
            if gid in self._have:
                continue
            origin, pid = keys.split_global_photo_id(gid)
            # the publisher serves its own photos; a copy only for one that is not here (any more)
            if origin == self.peer_id or origin in present:
                continue
            tag = "copy:" + gid  # one replica at a time for a photo, another after REFETCH_AFTER_S
            if now - self._asked.get(tag, -1e9) < REFETCH_AFTER_S:
                continue
            self._asked[tag] = now
            self._get(keys.copy(self.session, info.peer_id, origin, pid))

    # --- publishing ---------------------------------------------------------------------------

    def publish_photo(
        self,
        photo_id: str,
        image: np.ndarray,
        K: np.ndarray | None = None,
        meta: dict | None = None,
        features: Any = None,
    ) -> str:
        """Share one photo: extract features (unless given), put features then JPEG; returns its global id."""
        from peer.features import extract_features

        keys.validate_id(photo_id, "photo id")
        img = np.asarray(image)
        if features is not None:
            feats = features
        elif self.feature_config is not None:
            feats = extract_features(img, self.feature_config)
        else:
            feats = extract_features(img)
        h, w = img.shape[:2]
        fmsg = features_message(self.peer_id, photo_id, feats, K, dict(meta or {}))
        pmsg = PhotoPublished(
            self.peer_id,
            photo_id,
            w,
            h,
            encode_jpeg(img, self.net.photo_jpeg_quality),
            K=fmsg.K,
            timestamp=fmsg.timestamp,
        )
        sf, sp = seal(self.key, fmsg), seal(self.key, pmsg)
        with self._lock:
            self._own[photo_id] = (sf, sp)
        fkey, pkey = (
            keys.features(self.session, self.peer_id, photo_id),
            keys.photo(self.session, self.peer_id, photo_id),
        )
        self._enqueue("features", fkey, sf)  # own replica: same bytes as everyone else's
        if self.jpeg_dir is not None:
            self._enqueue("photo", pkey, sp)
        self._put(fkey, None, sf)
        self._put(pkey, None, sp)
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
        self._put(keys.info(self.session, self.peer_id), self.info())
        self.published_time = _now()
        return out

    def _publish_source_photo(self, p: SourcePhoto) -> str:
        return self.publish_photo(p.photo_id, p.image, p.K, p.meta)

    def info(self) -> PeerInfo:
        with self._lock:
            ids = tuple(sorted(self._own))
        held = tuple(self._held()[:MAX_LIST]) if self.replica and self.net.serve_copies else ()
        return PeerInfo(
            self.peer_id,
            name=self.name,
            photos=len(ids),
            photo_ids=ids,
            held=held,
            source=self.source.kind if self.source is not None else "none",
            can_answer=self.source is not None,
            timestamp=_now(),
        )

    def _heartbeat_loop(self) -> None:
        while not self._closing.wait(HEARTBEAT_S):
            try:
                self._put(keys.info(self.session, self.peer_id), self.info())
            except Exception as exc:  # session closing
                log.debug("heartbeat: %s", exc)
            # An own photo whose ingest failed (a store error) is retried like anyone else's.
            with self._lock:
                own = list(self._own.items())
            for pid, (sealed, _) in own:
                key = keys.features(self.session, self.peer_id, pid)
                if keys.global_photo_id(self.peer_id, pid) not in self._have and key not in self._queued:
                    self._enqueue("features", key, sealed)

    # --- queries of the local state ---------------------------------------------------------------

    def present(self) -> set[str]:
        """Ids of the other peers present now (liveliness)."""
        with self._lock:
            return set(self._present)

    def photo_ids(self) -> list[str]:
        """Global ids of the photos in this peer's replica."""
        with self._lock:
            return sorted(self._have)

    def wait_for_photos(self, n: int, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while len(self._have) < n:
            if time.monotonic() > end:
                return False
            time.sleep(0.05)
        return True

    def status(self) -> dict[str, Any]:
        with self._lock:
            return {
                "peer_id": self.peer_id,
                "session": self.session,
                "photos": sorted(self._have),
                "n_photos": len(self._have),
                "jpegs": len(self._have_jpeg),
                "own": sorted(self._own),
                "present": sorted(self._present),
                "counters": dict(self.counters),
                "store": dict(self._store_stats),
                "store_state": dict(self._store_state),
                "time": _now(),
                "published_time": self.published_time,
                "last_ingest_time": max(self.ingest_times.values(), default=None),
                "received_keys": len(self._seen_keys),
                "last_receive_time": self.last_receive_time,
                "peak_rss_mb": _peak_rss_mb(),
                "pss_mb": _pss_mb(),
                "pid": os.getpid(),
            }

    def _write_status(self, force: bool = False) -> None:
        if self.status_path is None:
            return
        now = time.monotonic()
        if not force and now - self._last_status < self.net.status_interval_s:
            return
        self._last_status = now
        tmp = self.status_path.with_name(self.status_path.name + ".tmp")
        tmp.write_text(json.dumps(self.status(), default=str))
        os.replace(tmp, self.status_path)

    # --- look requests: asking ----------------------------------------------------------------

    def look(
        self, photo_id: str, target: tuple[float, float] | None = None, request_id: str | None = None
    ) -> LookHandle:
        """Publish "have a look at photo_id" (global "<peer>.<photo>"); the handle gathers the answers."""
        rid = request_id or uuid.uuid4().hex[:12]
        req = LookRequest(rid, self.peer_id, photo_id, target=target, timestamp=_now())
        handle = LookHandle(req, self, expected=self.present())
        handle._subscriber = self._z.declare_subscriber(
            keys.answers(self.session, rid), lambda smp: self._on_answer_sample(handle, smp)
        )
        self._looks[rid] = handle
        handle.t0 = time.monotonic()
        self._put(keys.look(self.session, self.peer_id, rid), req)
        return handle

    # --- look requests: answering (guidance thread) ---------------------------------------------

    def _guide_loop(self) -> None:
        while True:
            req = self._guide_q.get()
            if req is None or self._closing.is_set():
                return
            try:
                self._answer(req)
                self._guiding = False
            except _Stop:
                self._guiding = False
                self._send_done(req, "cancelled" if req.request_id in self._cancelled else "peer closing")
            except Exception as exc:
                self._guiding = False
                log.exception("guidance for %s failed", req.request_id)
                self._send_done(req, f"error: {type(exc).__name__}: {exc}"[:500])

    def _send_done(
        self,
        req: LookRequest,
        outcome: str,
        steps: int = 0,
        centred: bool = False,
        support: tuple[str, ...] = (),
        detail: str = "",
    ) -> None:
        try:
            self._put(
                keys.answer(self.session, req.request_id, self.peer_id),
                GuidanceDone(
                    req.request_id,
                    self.peer_id,
                    outcome[:500],
                    steps=steps,
                    centred=centred,
                    support=tuple(str(s) for s in support)[:64],
                    detail=detail[:4000],
                    timestamp=_now(),
                ),
            )
        except Exception as exc:  # closing
            log.debug("done not sent: %s", exc)

    def _cannot(self, req: LookRequest, reason: str) -> None:
        """A peer that cannot help says why: one update with the reason, then done."""
        self._put(
            keys.answer(self.session, req.request_id, self.peer_id),
            GuidanceUpdate(req.request_id, self.peer_id, reason, 0, timestamp=_now()),
        )
        self._send_done(req, reason)

    def _answer(self, req: LookRequest) -> None:
        if req.request_id in self._cancelled:
            self._send_done(req, "cancelled")
            return
        if self.source is None:
            self._cannot(req, "cannot help: this peer has no camera")
            return
        if req.photo_id not in self._have:
            self._cannot(req, f"cannot help: photo {req.photo_id} is not in my store")
            return
        try:
            from peer.guidance import GuidanceSession
        except ImportError as exc:
            self._cannot(req, f"guidance unavailable: {exc}")
            return
        # Tell the requester at once that this peer is on it (a guidance step takes seconds).
        self._put(
            keys.answer(self.session, req.request_id, self.peer_id),
            GuidanceUpdate(req.request_id, self.peer_id, ACCEPTED, 0, timestamp=_now()),
        )
        store = self._store
        if store is None:
            self._cannot(req, "cannot help: my store is closed")
            return
        self._wait_for_rebuild(req, store)
        # from here on no rebuild is installed until this session ends (word ids change with one)
        self._guiding = True
        K = self.source.K
        holder: dict[str, _ReportingSession] = {}

        def make_session(frame: np.ndarray) -> _ReportingSession:
            with self._store_lock:
                inner = GuidanceSession(store, frame, K, req.photo_id, target=req.target)
            holder["s"] = _ReportingSession(self, req, inner, frame)
            return holder["s"]

        ended = self.source.guide(make_session, max_steps=self.net.max_guidance_steps)
        s = holder.get("s")
        if s is None:
            self._cannot(req, f"cannot help: {ended}")
            return
        outcome = s.outcome if s.done else str(ended)
        res = s.step_result
        try:
            detail = json.dumps(self.source.report())
        except (TypeError, ValueError) as exc:
            detail = f"report failed: {exc}"
        self._send_done(
            req,
            outcome,
            steps=s.step,
            centred=s.last_centred,
            support=tuple(getattr(res, "support", ()) or ()),
            detail=detail,
        )

    def _wait_for_rebuild(self, req: LookRequest, store: Any) -> None:
        """Right after a burst the dictionary is the interim one (built from the first photos, words
        not yet cleaned) and a rebuild is due or running: wait for it (bounded), so guidance runs on
        the rebuilt store. The requester already has its "accepted" update."""
        end = time.monotonic() + self.net.look_wait_rebuild_s
        while time.monotonic() < end and not self._closing.is_set() and req.request_id not in self._cancelled:
            if not (self._rebuilding or self._pending_rebuild is not None or store.rebuild_due()):
                return
            time.sleep(0.1)

    def _send_update(self, req: LookRequest, res: Any, frame: np.ndarray, step: int, inner: Any) -> bool:
        """Stream one step; returns whether the target is centred in this view."""
        h, w = frame.shape[:2]
        point = getattr(res, "point", None)
        point = None if point is None else tuple(float(v) for v in np.asarray(point, float).reshape(2))
        if point is not None and not all(np.isfinite(point)):
            point = None
        centred = False
        overlay = None
        try:
            from peer.live.overlay import draw_overlay, in_centre_region

            centred = bool(getattr(res, "final", False)) and in_centre_region(
                None if point is None else np.array(point), w, h
            )
            state = inner.feed(frame)
            overlay = encode_jpeg(draw_overlay(frame, state), self.net.overlay_quality, self.net.overlay_width)
        except Exception as exc:  # overlay is a nicety; guidance still goes on
            log.debug("overlay not drawn: %s", exc)
        direction = getattr(res, "direction", None)
        if direction is not None:
            d = np.asarray(direction, float).reshape(-1)
            direction = tuple(float(v) for v in d[:2]) if d.size >= 2 and np.all(np.isfinite(d[:2])) else None
        rot = getattr(res, "rotation_deg", None)
        conf = getattr(res, "confidence", None)
        rot = float(rot) if rot is not None and np.isfinite(rot) else None
        conf = float(conf) if conf is not None and np.isfinite(conf) else None
        if overlay is not None and len(overlay) > 400_000:
            overlay = None
        self._put(
            keys.answer(self.session, req.request_id, self.peer_id),
            GuidanceUpdate(
                req.request_id,
                self.peer_id,
                str(getattr(res, "status", "?"))[:500],
                step,
                direction=direction,
                rotation_deg=rot,
                centred=centred,
                point=point,
                confidence=conf,
                overlay_jpeg=overlay,
                timestamp=_now(),
            ),
        )
        return centred


def _peak_rss_mb() -> float | None:
    """Peak resident memory of this process (VmHWM), MiB; None where /proc is absent."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


_PSS_CACHE: list[float | None] = [None, -1e9]  # (value, monotonic time read)


def _pss_mb() -> float | None:
    """Proportional set size now (shared pages split among the processes mapping them), MiB; read
    at most every 5 s (walking the mappings costs milliseconds). RSS counts a page shared by 20
    peers 20 times; PSS adds up to the machine's real use."""
    now = time.monotonic()
    if now - float(_PSS_CACHE[1] or 0.0) < 5.0:
        return _PSS_CACHE[0]
    val = None
    try:
        for line in Path("/proc/self/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                val = int(line.split()[1]) / 1024.0
                break
    except OSError:
        pass
    _PSS_CACHE[0], _PSS_CACHE[1] = val, now
    return val


def _safe_stats(store: Any) -> dict[str, Any]:
    try:
        st = store.stats()
        return {k: (v if isinstance(v, int | float | str | bool) or v is None else str(v)) for k, v in st.items()}
    except Exception as exc:  # a store without a dictionary yet may not have every figure
        return {"error": str(exc)}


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
) -> dict[str, Any]:
    """Run one peer until ``duration_s`` passes or ``stop`` is set; returns its final status.

    Suitable as a multiprocessing (spawn) target: everything it needs is passed in.
    """
    source = source_factory() if source_factory is not None else None
    stop = stop or threading.Event()
    with Peer(session, secret, peer_id, db=db, source=source, zconf=zconf, net=net, status_path=status_path) as p:
        p.publish_source_photos()
        end = None if duration_s is None else time.monotonic() + duration_s
        while not stop.wait(0.2):
            if end is not None and time.monotonic() > end:
                break
        return p.status()
