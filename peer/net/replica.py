"""The store replica of a peer: every photo of the session, ingested exactly once.

What it owns
- The have-set (global ids in the store, JPEGs on disk) and the ingest queue. Features arrive live
  (subscriber), from catch-up fetches, as copies from other replicas and as the peer's own photos
  (same encoded bytes as everyone else's): each is deduplicated by global id BEFORE it is opened
  (held or already queued: nothing is decrypted), then, in the Zenoh thread that brought it,
  verified (authentic, fresh, not replayed), decoded and checked against its key; only then is it
  remembered or queued, within bounds (NetworkConfig.ingest_queue_max / _bytes, sender_rate per
  sender origin: beyond them dropped and counted, anti-entropy fetches it again). A copy must
  carry its publisher's content signature, valid under the key pinned for the publisher id (or
  pinned by it, trust on first use: protocol.identity.check_photo); a features message from the
  publisher itself, if signed, must be signed by the key that sealed it; refused ones are counted
  (``unvouched``) and logged as rejected. The content signature is stored with the photo
  (sofa_store.db, photos.signature) and served with its copies; photos stored unsigned (older
  stores, unsigned senders) are kept but neither offered nor served as copies. The ingest
  thread checks the content (sofa_store.ingest.check_features, peer.net.photos.check_jpeg)
  before storing. The photos among one batch taken from the
  queue (up to NetworkConfig.ingest_batch_max messages) go into the store in ONE transaction
  (Store.add_photos).
- Rebuild scheduling: not per photo; once no photo has arrived for rebuild_debounce_s, a due
  rebuild (the store's policy) or a settle rebuild (photos added since the last one) is prepared
  in a background thread (Store.prepare_rebuild, no lock held: the store answers from its current
  dictionary meanwhile) and installed by the ingest thread when it is prepared. Shared
  (NetworkConfig.shared_rebuild, see peer.net.shared_rebuild): the lowest id among the replicas
  holding the same photo set computes it and serves it; the others fetch, check and install it
  instead, or compute their own after a bounded wait or a failed check. Among peers that hold
  photos, a store without a dictionary does not build its first one inside add_photos: that too
  comes from this scheduling.
- Serving copies: every OTHER peer's photo it holds is served on copy/<me>/<peer>/<photo>, rebuilt
  from the store and sealed, from a serving thread (store reads may wait for an ingest batch: not
  in Zenoh's threads). ``held()`` lists them for PeerInfo.held.
- Catch-up: a PeerInfo listing ids it lacks makes it fetch exactly those (one get per key, again
  after REFETCH_AFTER_S); a photo whose publisher is not present is fetched from one replica
  that holds it, one at a time. The gets one member's PeerInfos cause are bounded (a token
  bucket per member, FETCH_RATE / FETCH_BURST): a PeerInfo listing 4,096 photos is not 4,096
  queries at once. Ingest is idempotent: a copy racing the original changes nothing.
- Status state: what the status file says about the store (generation, words, fingerprint, ...).

Threads and the lock
- ingest thread (``ingest-<me>``): opens the Store, is its only writer (add_photos,
  install_rebuild), runs the catch-up and the rebuild scheduling; everything not listed under
  ``_lock`` below is touched by it alone.
- rebuild thread (``rebuild-<me>``, while a rebuild is prepared): only Store.prepare_rebuild,
  then hands the result to the ingest thread through its queue.
- serving thread (``serve-<me>``): reads the store (the Store's own lock makes each read atomic).
- Zenoh threads: ``enqueue`` (dedup, verify, decode, then queue) and ``on_info`` (queue only).
- guidance thread (Responder): ``read_view()`` hands it ``Store.snapshot()``, a read-only view
  that stays valid and unchanged while the store ingests or installs a rebuild: guidance takes
  no lock, and a rebuild need not wait for guidance to end (the session keeps its view and the
  word ids of its generation).
- ``_lock`` (the one lock; short holds, never around a store call): guards ``_have``,
  ``_have_jpeg``, ``_queued``, ``_seen_keys``, ``last_receive_time``, ``ingest_times``,
  ``_store_stats``, ``_store_state``, ``_rebuilding``: the state other threads read (status,
  look requests, the heartbeat, serving, Zenoh's callbacks).
- The Store's own lock (inside sofa_store) makes each store call atomic.
- ``_idle`` (an Event, no lock): set while the ingest thread waits on an empty queue; guidance
  reads wait on it (bounded, ``wait_idle``) so that a burst is stored first.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import queue
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import zenoh

from peer.config import NetworkConfig
from peer.net.photos import check_jpeg, features_message, signature_blob, store_features, with_signature
from peer.net.shared_rebuild import Plan, SharedRebuild
from peer.net.wire import Counters, Wire
from protocol import PeerInfo, PhotoFeatures, PhotoPublished, ProtocolError, decode, keys
from protocol.identity import check_photo
from protocol.limits import MAX_LIST
from protocol.messages import SetState
from sofa_store import Store, StoreView
from sofa_store.db import StoreLocked
from sofa_store.generation_wire import GenerationRejected, photo_set_fingerprint
from sofa_store.ingest import check_features
from sofa_store.store import PreparedRebuild, RebuildCancelled

log = logging.getLogger("havealook.peer")

REFETCH_AFTER_S = 15.0  # a fetch not answered by then may be asked again
FETCH_RATE = 50.0  # gets per second the PeerInfos of one member may cause (catch-up of its photos and copies)
FETCH_BURST = 512.0  # ... at once (a member joining with a folder of photos); the rest at its next heartbeats
MAX_SERVE_QUEUE = 256  # copy/ queries waiting for the serving thread at most (more: dropped, counted)
# what a store call may raise on bad input or a broken / closed file (a bug elsewhere still raises)
STORE_ERRORS = (sqlite3.Error, OSError, ValueError, KeyError)
# what the rebuild pipeline may raise besides those (numerical failures inside numpy / OpenCV)
REBUILD_ERRORS = (*STORE_ERRORS, np.linalg.LinAlgError, cv2.error, MemoryError)


class StoreUnavailable(ValueError):
    """The replica's store file cannot be opened (missing folder, not a store, damaged, locked by
    another process): bad input to the peer, one line from the CLI."""


class Replica:
    """The store replica of peer ``peer_id`` (see the module docstring)."""

    def __init__(
        self,
        peer_id: str,
        session: str,
        db: str,
        *,
        net: NetworkConfig,
        store_config: Any,
        jpeg_dir: Path | None,
        counters: Counters,
        closing: threading.Event,
        present: Callable[[], set[str]],
        on_tick: Callable[[], None],
        move_aside_damaged: bool = False,
    ) -> None:
        self.peer_id = peer_id
        self.session = session
        self.db = db
        self.net = net
        self.store_config = store_config
        self.jpeg_dir = jpeg_dir
        self.counters = counters
        self._closing = closing
        self._present = present  # ids of the other peers present now
        self._on_tick = on_tick  # called by the ingest thread after each batch and when idle (status)
        self.move_aside_damaged = move_aside_damaged  # a damaged store is renamed and a new one started
        self.moved_aside: str | None = None  # where the damaged store went
        self.wire: Wire | None = None  # set by start()
        self._lock = threading.Lock()
        self._ingest_q: queue.Queue = queue.Queue()
        self._serve_q: queue.Queue = queue.Queue()  # copy/ queries waiting for the serving thread
        self._ready = threading.Event()
        self._idle = threading.Event()  # set while the ingest thread waits on an empty queue
        self._store_error: str | None = None
        self._store: Store | None = None  # opened and closed by the ingest thread
        self._threads: list[threading.Thread] = []
        # under _lock
        self._have: set[str] = set()  # global ids in the store
        self._have_jpeg: set[str] = set()
        self._signatures: dict[str, bytes] = {}  # global id -> its stored content signature (signed photos)
        self._queued: dict[str, int] = {}  # key -> messages for it waiting in the ingest queue
        self._queued_gids: dict[tuple[str, str], int] = {}  # ("photo"|"features", gid) -> queued count
        self._queued_bytes = 0
        self._queued_items = 0
        self._buckets: dict[bytes, tuple[float, float]] = {}  # sender origin -> (tokens, monotonic time)
        self._seen_keys: set[str] = set()  # distinct features keys received (verified; figure only)
        self.last_receive_time: float | None = None  # wall time a new features key last arrived
        self.ingest_times: dict[str, float] = {}  # global id -> wall time it was ingested
        self._store_stats: dict[str, Any] = {}
        self._store_state: dict[str, Any] = {}  # generation, words, fingerprint, unsettled, ... (status)
        self._rebuilding = False  # a rebuild is being prepared in the background (or waits to be installed)
        # ingest thread only
        self._asked: dict[str, float] = {}  # key -> monotonic time a fetch was sent
        self._infos: dict[str, PeerInfo] = {}
        self._fetch_buckets: dict[str, tuple[float, float]] = {}  # member id -> (tokens, monotonic time)
        self.fetches = 0  # gets sent for catch-up (photos, features, copies)
        self._last_added = -1e9  # monotonic time photos were last stored (debounce of rebuilds)
        self._last_rebuild_end = -1e9  # monotonic time the last background rebuild ended
        self.rebuilds = 0  # background rebuilds installed
        self._rebuild_thread: threading.Thread | None = None
        self.shared = SharedRebuild(peer_id, session, net, present)  # rebuild once, share the result

    # --- lifecycle ---------------------------------------------------------------------------------

    def start(self, wire: Wire, serve_copies: bool) -> None:
        """Open the store in the ingest thread (StoreUnavailable if it fails); then the serving thread."""
        self.wire = wire
        t = threading.Thread(target=self._ingest_loop, name=f"ingest-{self.peer_id}", daemon=True)
        self._threads.append(t)
        t.start()
        if not self._ready.wait(60) or self._store_error is not None:
            raise StoreUnavailable(f"the store {self.db} did not open: {self._store_error or 'timeout'}")
        if serve_copies:
            sv = threading.Thread(target=self._serve_loop, name=f"serve-{self.peer_id}", daemon=True)
            self._threads.append(sv)
            sv.start()

    def stop(self) -> None:
        """Ask the threads to end (the caller has set ``closing``)."""
        self._ingest_q.put(None)
        self._serve_q.put(None)
        self.shared.stop()

    def join(self, timeout_s: float, rebuild_timeout_s: float) -> None:
        for t in self._threads:
            t.join(timeout=timeout_s)
        if self._rebuild_thread is not None:
            self._rebuild_thread.join(timeout=rebuild_timeout_s)  # it stops at its next stage

    # --- what arrives (Zenoh threads, the publisher: queue only) -----------------------------------

    def enqueue(self, kind: str, key: str, payload: bytes) -> None:
        """A sealed photo/features/copy message from the wire (Zenoh threads): dedup by global id,
        verify and decode, then queue it for the ingest thread (bounded); see the module docstring."""
        w = self.wire
        if w is None:
            return
        self.counters.add("received")
        parsed = w.parse(key)
        if parsed is None:
            return
        k, ids = parsed
        if k != kind:
            w.reject(key, ProtocolError(f"a {kind} arrived on a {k} key"))
            return
        origin = ids if kind != "copy" else ids[1:]  # copy/<relay>/<peer>/<photo>
        gid = keys.global_photo_id(*origin)
        cls = "photo" if kind == "photo" else "features"
        if self._duplicate(cls, gid):
            self.counters.add("duplicates")
            return

        def fits(msg: Any, _ids: list[str]) -> None:
            if (msg.peer_id, msg.photo_id) != tuple(origin):
                raise ProtocolError(f"{kind} message for {msg.peer_id}.{msg.photo_id} on key of {gid}")

        r = w.open_full(key, payload, kind, PhotoPublished if kind == "photo" else PhotoFeatures, fits)
        if r is None:
            return
        msg, _, env = r
        if not self._allow(env.origin):
            self._drop(key, f"sender over its rate ({self.net.sender_rate:.0f} messages/s)")
            return
        if kind != "photo" and not self._vouched(kind, key, msg, env.signer):
            return
        self._queue(kind, key, gid, msg, len(payload))

    def _vouched(self, kind: str, key: str, msg: PhotoFeatures, sealer: bytes) -> bool:
        """Whether a features or copy message's content is its publisher's (module docstring);
        False: refused, counted and logged."""
        assert self.wire is not None
        try:
            if kind == "features" and not msg.signature:
                return True  # the publisher itself sealed it (the wire bound its id to that key); stored unsigned
            if kind == "features" and msg.signer != sealer:
                raise ProtocolError(f"photo {msg.peer_id}.{msg.photo_id} is signed by key {msg.signer[:8].hex()}, "
                                    f"sealed by {sealer[:8].hex()}")
            check_photo(self.session, msg, self.wire.pins)
        except ProtocolError as exc:
            self.counters.add("unvouched")
            self.wire.reject(key, exc)
            return False
        return True

    def enqueue_local(self, kind: str, key: str, body: bytes) -> None:
        """One of this peer's own photos (its encoded message bytes, as every replica decodes them)."""
        msg = decode(body)
        self._queue(kind, key, keys.global_photo_id(msg.peer_id, msg.photo_id), msg, len(body), local=True)

    def _duplicate(self, cls: str, gid: str) -> bool:
        with self._lock:
            held = gid in (self._have_jpeg if cls == "photo" else self._have)
            return held or (cls, gid) in self._queued_gids

    def _allow(self, origin: bytes) -> bool:
        """Token bucket per sender origin (NetworkConfig.sender_rate / sender_burst); bounded map."""
        now = time.monotonic()
        rate, burst = self.net.sender_rate, self.net.sender_burst
        with self._lock:
            tokens, t = self._buckets.pop(origin, (burst, now))
            tokens = min(burst, tokens + (now - t) * rate)
            ok = tokens >= 1.0
            self._buckets[origin] = (tokens - 1.0 if ok else tokens, now)  # re-inserted: most recent last
            while len(self._buckets) > 4096:
                del self._buckets[next(iter(self._buckets))]
        return ok

    def _drop(self, key: str, why: str) -> None:
        self.counters.add("dropped")
        assert self.wire is not None
        self.wire.rejects.note(key, f"dropped: {why}")

    def _queue(self, kind: str, key: str, gid: str, msg: Any, nbytes: int, local: bool = False) -> None:
        cls = "photo" if kind == "photo" else "features"
        with self._lock:
            full = self._queued_items >= self.net.ingest_queue_max or (
                self._queued_bytes + nbytes > self.net.ingest_queue_max_bytes
            )
            if not full or local:
                self._queued[key] = self._queued.get(key, 0) + 1
                self._queued_gids[(cls, gid)] = self._queued_gids.get((cls, gid), 0) + 1
                self._queued_items += 1
                self._queued_bytes += nbytes
                if kind == "features" and key not in self._seen_keys and len(self._seen_keys) < 1_000_000:
                    self._seen_keys.add(key)  # transport figure: distinct feature sets that reached us
                    self.last_receive_time = time.time()
        if full and not local:
            self._drop(key, f"ingest queue full ({self.net.ingest_queue_max} messages)")
            return
        self._ingest_q.put((kind, key, (gid, msg, nbytes)))

    def on_info(self, info: PeerInfo) -> None:
        """A verified PeerInfo (the peer opened it): catch up with what it lists."""
        self._ingest_q.put(("info", info.peer_id, info))

    def on_copy_query(self, query: Any) -> None:
        """A verified copy/ query (the wire checked it); at most MAX_SERVE_QUEUE wait, more are dropped."""
        if self._serve_q.qsize() >= MAX_SERVE_QUEUE:
            self.counters.add("dropped")
            query.drop()
            return
        self._serve_q.put(query)

    def _on_reply(self, kind: str, key: str, payload: bytes) -> None:
        if kind in ("features", "photo", "copy"):
            self.enqueue(kind, key, payload)
        else:
            assert self.wire is not None
            self.wire.reject(key, ProtocolError(f"unexpected {kind} reply to a photo fetch"))

    # --- queries of the replica (any thread) -------------------------------------------------------

    def has(self, gid: str) -> bool:
        with self._lock:
            return gid in self._have

    def in_flight(self, key: str) -> bool:
        with self._lock:
            return key in self._queued

    def photo_ids(self) -> list[str]:
        with self._lock:
            return sorted(self._have)

    def count(self) -> int:
        with self._lock:
            return len(self._have)

    def held(self) -> list[str]:
        """Global ids of other peers' photos in this replica, sorted."""
        mine = self.peer_id + "."
        with self._lock:
            return sorted(g for g in self._have if not g.startswith(mine))

    def held_for_info(self) -> tuple[str, ...]:
        """What PeerInfo.held offers: the held photos with their publisher's content signature
        (a copy of an unsigned one would be refused)."""
        with self._lock:
            signed = set(self._signatures)
        return tuple([g for g in self.held() if g in signed][:MAX_LIST])

    def status(self) -> dict[str, Any]:
        """The replica's part of the peer's status."""
        with self._lock:
            return {
                "photos": sorted(self._have),
                "n_photos": len(self._have),
                "jpegs": len(self._have_jpeg),
                "store": dict(self._store_stats),
                # with the size of the last generation it served (0: none)
                # (and when each phase of its latest rebuild ended: peer.net.shared_rebuild.SharedRebuild.mark)
                "store_state": {**self._store_state, "shared_generation_bytes": self.shared.published_bytes,
                                "rebuild_phases": self.shared.phases()},
                "last_ingest_time": max(self.ingest_times.values(), default=None),
                "received_keys": len(self._seen_keys),
                "last_receive_time": self.last_receive_time,
                "rebuilds": self.shared.figures(),
            }

    # --- for the responder ---------------------------------------------------------------------------

    def read_view(self) -> StoreView | None:
        """A read-only view of the store as it is now (None when the store is closed)."""
        store = self._store
        return None if store is None else store.snapshot()

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait up to timeout_s for the ingest thread to have nothing queued; whether it has."""
        return self._idle.wait(timeout_s)

    def rebuild_awaited(self) -> bool:
        """Whether a rebuild is due, or being prepared and not yet installed."""
        store = self._store
        with self._lock:
            rebuilding = self._rebuilding
        return rebuilding or self.shared.waiting() or (store is not None and store.rebuild_due())

    # --- ingest thread -----------------------------------------------------------------------------

    def _open_store(self) -> Store:
        """The Store of ``db``; a damaged one (not a locked one) moved aside first when asked."""
        try:
            return self._new_store()
        except StoreLocked:
            raise
        except STORE_ERRORS as exc:
            if not self.move_aside_damaged or self.db == ":memory:" or not os.path.exists(self.db):
                raise
            self.moved_aside = move_aside(self.db)
            log.warning("the store %s was damaged (%s): moved aside to %s; catching up from the network",
                        self.db, exc, self.moved_aside)
            return self._new_store()

    def _new_store(self) -> Store:
        if self.store_config is not None:
            return Store(self.db, config=self.store_config)
        return Store(self.db)

    def _ingest_loop(self) -> None:
        store = None
        try:
            store = self._open_store()
        except STORE_ERRORS as exc:
            self._store_error = f"{type(exc).__name__}: {exc}"
            log.debug("store %s did not open: %s", self.db, self._store_error)  # start() raises it
        finally:
            if store is None:  # start() must not wait for a store that is not coming
                self._store_error = self._store_error or "the store raised"
                self._ready.set()
        if store is None:
            return
        self._store = store
        try:
            have = set(store.photo_ids())
            signatures = store.db.signatures()  # the ingest thread owns the store: read before serving starts
            self._pin_publishers(signatures)
            stats = _safe_stats(store, self.net.status_kendall)
            jpegs: set[str] = set()
            if self.jpeg_dir is not None:
                self.jpeg_dir.mkdir(parents=True, exist_ok=True)
                jpegs = {p.stem for p in self.jpeg_dir.glob("*.jpg")}
            with self._lock:
                self._have, self._have_jpeg, self._store_stats = have, jpegs, stats
                self._signatures = signatures
            self._ready.set()
            self._refresh_store_state(store)
            while True:
                if self._ingest_q.empty():
                    self._idle.set()
                try:
                    item = self._ingest_q.get(timeout=self.net.status_interval_s)
                except queue.Empty:
                    self._announce()  # a change held back by the announce gap
                    self._maybe_rebuild(store)
                    self._on_tick()
                    continue
                self._idle.clear()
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
                self._on_tick()
        finally:
            self._ready.set()
            self._idle.set()
            stats = _safe_stats(store, self.net.status_kendall)
            with self._lock:
                self._store_stats = stats
            self._store = None
            store.close()

    def _pin_publishers(self, signatures: dict[str, bytes]) -> None:
        """Pin the publisher keys of the signed photos in the store (a restarted replica refuses
        what it refused before); a conflict is logged, the first key found stays."""
        assert self.wire is not None
        for gid, blob in signatures.items():
            origin, _ = keys.split_global_photo_id(gid)
            if origin == self.peer_id:
                continue
            try:
                self.wire.pins.pin(origin, blob[:32])
            except ProtocolError as exc:
                log.warning("stored photo %s: %s", gid, exc)

    def _ingest_items(self, store: Store, items: list[tuple[str, str, Any]]) -> None:
        """Handle what the ingest thread took from its queue: control messages one by one, the
        photos among them in one store transaction."""
        batch: list[tuple[str, str, PhotoFeatures]] = []  # (global id, key, message)
        feature_keys = []
        try:
            for kind, key, payload in items:
                if kind in ("features", "copy"):
                    feature_keys.append((key, payload))
                    try:
                        r = self._open_features(kind, key, payload, {g for g, _, _ in batch})
                    except (ValueError, TypeError, KeyError) as exc:  # one bad message must not stop the replica
                        self.counters.add("ingest_errors")
                        log.exception("ingest of %s failed: %s", key, exc)
                        continue
                    if r is not None:
                        batch.append(r)
                    continue
                try:
                    if kind == "rebuilt":
                        self._install_rebuild(store, payload)
                    elif kind == "nudge":
                        pass  # a peer offers a generation: the rebuild scheduling below looks at it now
                    else:
                        self._ingest_one(store, kind, key, payload)
                except (*STORE_ERRORS, zenoh.ZError) as exc:  # one bad item must not stop the replica
                    self.counters.add("ingest_errors")
                    log.exception("ingest of %s %s failed: %s", kind, key, exc)
                finally:
                    if kind == "photo":
                        self._unqueue(key, "photo", payload)
            if batch:
                try:
                    self._store_batch(store, batch)
                except STORE_ERRORS as exc:  # a store error: anti-entropy fetches them again
                    self.counters.add("ingest_errors", len(batch))
                    log.exception("ingest of %d photos failed: %s", len(batch), exc)
        finally:
            for key, payload in feature_keys:
                self._unqueue(key, "features", payload)

    def _unqueue(self, key: str, cls: str, item: tuple[str, Any, int]) -> None:
        gid, _, nbytes = item
        with self._lock:
            n = self._queued.pop(key, 1) - 1
            if n > 0:
                self._queued[key] = n
            n = self._queued_gids.pop((cls, gid), 1) - 1
            if n > 0:
                self._queued_gids[(cls, gid)] = n
            self._queued_items -= 1
            self._queued_bytes -= nbytes

    def _open_features(
        self, kind: str, key: str, item: tuple[str, PhotoFeatures, int], pending: set[str]
    ) -> tuple[str, str, PhotoFeatures] | None:
        """A verified features (or copy) message: (global id, key, message) to store, or None (a
        duplicate, or content refused: rejected and logged)."""
        assert self.wire is not None
        gid, msg, _ = item
        if self.has(gid) or gid in pending:
            self.counters.add("duplicates")
            return None
        try:
            check_features(msg.keypoints, msg.scales, msg.descriptors, msg.K, msg.width, msg.height)
        except ValueError as exc:
            self.wire.reject(key, ProtocolError(f"content refused: {exc}"))
            return None
        return gid, key, msg

    def _store_batch(self, store: Store, batch: list[tuple[str, str, PhotoFeatures]]) -> None:
        """Ingest checked photos in one transaction (one by one if one of them is refused)."""
        assert self.wire is not None
        items = []
        signatures: dict[str, bytes] = {}
        for gid, _, msg in batch:
            meta = dict(msg.meta)
            meta.update({"peer": msg.peer_id, "photo": msg.photo_id, "timestamp": msg.timestamp})
            items.append((gid, store_features(msg), msg.K, meta))
            blob = signature_blob(msg)
            if blob is not None:
                signatures[gid] = blob
        rebuild = None if not self.net.background_rebuild else False
        stored: list[str] = []
        store.db.stage_signatures(signatures)  # written in the photos' own rows (same transaction)
        # sharing rebuilds: a store without a dictionary yet among peers that hold photos does not build
        # its first one inside add_photos (a late joiner's catch-up would compute the whole set): the
        # rebuild scheduling fetches the builder's generation or computes it in the background
        config = store.config
        others_hold = self.shared.peers_hold_photos() or any(i.photo_ids or i.held for i in self._infos.values())
        had_tree = store.tree is not None
        if not had_tree and self.net.shared_rebuild and others_hold:
            store.config = dataclasses.replace(config, min_photos_to_build=1 << 30)
        try:
            store.add_photos(items, rebuild=rebuild)
            stored = [b[0] for b in batch]
        except ValueError:
            for (gid, key, _), it in zip(batch, items, strict=True):
                try:
                    store.add_photos([it], rebuild=rebuild)
                    stored.append(gid)
                except ValueError as exc:  # same id, other content: keep what we have
                    self.wire.reject(key, ProtocolError(f"conflicting content for {gid}: {exc}"))
        finally:
            store.db.clear_staged()
            store.config = config
        if not had_tree and store.tree is not None:  # a first dictionary, built inside add_photos (counted apart)
            self.shared.count("built_inline")
        now = time.time()
        with self._lock:
            self._have.update(stored)
            self._signatures.update({g: signatures[g] for g in stored if g in signatures})
            for gid in stored:
                self.ingest_times[gid] = now
        self.counters.add("ingested", len(stored))
        if stored:
            self._last_added = time.monotonic()
            log.debug("ingested %d photos (%s ...)", len(stored), stored[0])
        self._refresh_store_state(store)

    def _ingest_one(self, store: Store, kind: str, key: str, payload: Any) -> None:
        assert self.wire is not None
        if kind == "info":
            info: PeerInfo = payload  # verified by the peer
            if info.peer_id != self.peer_id:
                self._infos[info.peer_id] = info
                self._fetch_missing(info)
            return
        if kind != "photo":
            raise ValueError(f"unknown ingest item {kind!r}")
        gid, msg, _ = payload
        with self._lock:
            dup = gid in self._have_jpeg
        if dup:
            self.counters.add("duplicates")
            return
        try:
            check_jpeg(msg.jpeg, msg.width, msg.height)
        except ValueError as exc:
            self.wire.reject(key, ProtocolError(f"content refused: {exc}"))
            return
        assert self.jpeg_dir is not None
        tmp = self.jpeg_dir / f".{gid}.tmp"
        tmp.write_bytes(msg.jpeg)
        os.replace(tmp, self.jpeg_dir / f"{gid}.jpg")
        with self._lock:
            self._have_jpeg.add(gid)
        self.counters.add("jpegs")

    def _fetch_budget(self, member: str, now: float) -> int:
        """Gets the PeerInfos of ``member`` may cause now (its token bucket, bounded map)."""
        tokens, t = self._fetch_buckets.pop(member, (FETCH_BURST, now))
        tokens = min(FETCH_BURST, tokens + (now - t) * FETCH_RATE)
        self._fetch_buckets[member] = (tokens, now)
        while len(self._fetch_buckets) > 4096:
            del self._fetch_buckets[next(iter(self._fetch_buckets))]
        return int(tokens)

    def _spend_fetch(self, member: str) -> None:
        tokens, t = self._fetch_buckets[member]
        self._fetch_buckets[member] = (tokens - 1.0, t)
        self.fetches += 1

    def _fetch_missing(self, info: PeerInfo) -> None:
        """Fetch what a PeerInfo lists that this replica lacks (see the module docstring), within
        the gets its sender may cause."""
        assert self.wire is not None
        now = time.monotonic()
        member = info.peer_id
        budget = self._fetch_budget(member, now)
        if len(self._asked) > 16384:  # bounded: what was asked long enough ago may be asked again anyway
            self._asked = {k: t for k, t in self._asked.items() if now - t < REFETCH_AFTER_S}
        for pid in info.photo_ids:
            gid = keys.global_photo_id(info.peer_id, pid)
            with self._lock:
                wanted = [("features", keys.features(self.session, info.peer_id, pid), gid in self._have)]
                if self.jpeg_dir is not None:
                    wanted.append(("photo", keys.photo(self.session, info.peer_id, pid), gid in self._have_jpeg))
            for _, key, have in wanted:
                if have or self.in_flight(key) or now - self._asked.get(key, -1e9) < REFETCH_AFTER_S:
                    continue
                if budget <= 0:
                    return
                budget -= 1
                self._spend_fetch(member)
                self._asked[key] = now
                self.wire.get(key, self._on_reply, self.net.catchup_timeout_s)
        if not self.net.serve_copies or not info.held:
            return
        present = self._present()
        for gid in info.held:
            if self.has(gid):
                continue
            origin, pid = keys.split_global_photo_id(gid)
            # the publisher serves its own photos; a copy only for one that is not here (any more)
            if origin == self.peer_id or origin in present:
                continue
            tag = "copy:" + gid  # one replica at a time for a photo, another after REFETCH_AFTER_S
            if now - self._asked.get(tag, -1e9) < REFETCH_AFTER_S:
                continue
            if budget <= 0:
                return
            budget -= 1
            self._spend_fetch(member)
            self._asked[tag] = now
            copy_key = keys.copy(self.session, info.peer_id, origin, pid)
            self.wire.get(copy_key, self._on_reply, self.net.catchup_timeout_s)

    # --- dictionary rebuilds (debounced, in the background) -------------------------------------------

    def _maybe_rebuild(self, store: Store) -> None:
        """Start a background rebuild once the burst is over (see the module docstring)."""
        with self._lock:
            rebuilding = self._rebuilding
        if not self.net.background_rebuild or rebuilding or self._closing.is_set():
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
        plan = self.shared.plan()
        if plan.action == "wait":
            return
        self.shared.done_waiting()
        self.shared.mark("planned", first=True)
        with self._lock:
            self._rebuilding = True
        self._refresh_store_state(store)
        # not a daemon: a thread killed inside OpenCV at interpreter exit aborts the process; close()
        # cancels it (between stages) and joins it
        t = threading.Thread(target=self._rebuild_worker, args=(store, plan), name=f"rebuild-{self.peer_id}")
        self._rebuild_thread = t
        t.start()

    def _rebuild_worker(self, store: Store, plan: Plan) -> None:
        """Fetch the generation ``plan`` offers (checked) or compute one, hand it to the ingest
        thread; a computed one is then published (peer.net.shared_rebuild)."""
        if plan.action == "fetch" and self.wire is not None:
            t0 = time.perf_counter()
            self.shared.mark("fetch_start")
            try:
                rb = self.shared.fetch(self.wire, plan, store.snapshot(), self._closing)
                self._ingest_q.put(("rebuilt", "", (rb, True)))
                log.info("fetched and checked %s's generation of %d photos in %.2f s", plan.builder, len(rb.ids),
                         time.perf_counter() - t0)
                return
            except (GenerationRejected, TimeoutError) as exc:  # one line (RejectLog); computed here instead
                self.shared.refuse(plan)
                self.counters.add("rejected")
                self.wire.rejects.note(keys.generation_parts(self.session, plan.builder), f"generation refused: {exc}")
        rb = None
        self.shared.building = True
        self._announce(force=True)
        self.shared.mark("compute_start")
        try:
            rb = store.prepare_rebuild(cancel=lambda: self._closing.is_set() or self._stale(store, plan))
            self.shared.count("computed")
            self.shared.mark("computed")
        except RebuildCancelled:
            if not self._closing.is_set():  # its set grew: planned again after the debounce
                log.info("rebuild of %d photos cancelled: more photos came (sharing: the others wait for "
                         "the whole set)", plan.photos)
                self._ingest_q.put(("rebuilt", "", (None, False)))
            return
        except REBUILD_ERRORS as exc:
            log.exception("rebuild failed: %s", exc)
        finally:
            self.shared.building = False
        # published before it is installed here: the others wait for it, its own install (a SQLite
        # write) is no one's wait
        if rb is not None and self.net.shared_rebuild and rb.state.tree is not None:
            try:
                n = self.shared.publish(rb, store.config, photo_set_fingerprint(rb.state.photos))
                log.info("sharing the generation of %d photos (%d bytes)", len(rb.ids), n)
            except (ValueError, ProtocolError) as exc:  # a generation over the limits is not shared
                log.warning("generation not shared: %s", exc)
            self._announce(force=True)
        self._ingest_q.put(("rebuilt", "", (rb, False)))
        self._announce(force=True)

    def _stale(self, store: Store, plan: Plan) -> bool:
        """Sharing: a rebuild being computed for others is of no use to them once the set grew."""
        return self.net.shared_rebuild and plan.for_others and len(store) > plan.photos

    def _install_rebuild(self, store: Store, item: tuple[PreparedRebuild | None, bool]) -> None:
        rb, shared = item
        with self._lock:
            self._rebuilding = False
        self._last_rebuild_end = time.monotonic()
        if rb is None:
            return
        ok = store.install_rebuild(rb)  # a guidance session keeps its own view meanwhile
        self.shared.mark("installed")
        if ok:
            self.rebuilds += 1
            if shared:
                self.shared.count("installed_shared")
            log.info("%s of %d photos (%.2f s)", "installed the shared dictionary" if shared else
                     "rebuilt the dictionary", len(rb.ids), rb.seconds)
        self._refresh_store_state(store)

    # --- sharing rebuilds: announcements (peer.net.shared_rebuild) --------------------------------

    def on_set_state(self, key: str, payload: bytes) -> None:
        """A SetState from the wire (Zenoh threads): verified, remembered; an offer re-plans now."""
        w = self.wire
        if w is None:
            return

        def fits(st: SetState, ids: list[str]) -> None:
            if st.peer_id != ids[0]:
                raise ProtocolError("set state does not match its key")

        r = w.open(key, payload, "set", SetState, fits)
        if r is not None and self.shared.on_state(r[0]):
            self._ingest_q.put(("nudge", "", None))

    def _announce(self, force: bool = False) -> None:
        """Put this replica's SetState if it changed (or ``force``: the heartbeat)."""
        w = self.wire
        st = self.shared.due_announce(force) if self.net.shared_rebuild else None
        if w is None or st is None or not st.photo_set:
            return
        try:
            w.put(keys.set_state(self.session, self.peer_id), st)
        except zenoh.ZError as exc:  # closing
            log.debug("set state not announced: %s", exc)

    def announce(self) -> None:
        """The heartbeat's re-put of the SetState (any thread)."""
        self._announce(force=True)

    def _refresh_store_state(self, store: Store) -> None:
        """What the status file says about the store (cheap: no Kendall figures); the photo set
        announced to the other replicas."""
        self.shared.set_photos(store.snapshot())
        self._announce()
        with self._lock:
            rebuilding = self._rebuilding
        try:
            words = len(store.ranks()[0])
            state = {
                "photos": len(store),
                "generation": int(store.generation),
                "words": words,
                "fingerprint": store.fingerprint(),
                "unsettled": int(store.unsettled()),
                "rebuilding": rebuilding,
                "rebuilds": self.rebuilds,
                "last_build_s": float(store.last_build_s) if np.isfinite(store.last_build_s) else None,
                "time": time.time(),
            }
        except STORE_ERRORS as exc:  # a store without a dictionary yet
            log.debug("store state: %s", exc)
            state = {"error": str(exc), "rebuilding": rebuilding, "time": time.time()}
        # the "store" block follows the store (it was read only at open and close): its figures (Kendall:
        # ~0.2 s) once per dictionary generation, its photo count always
        stats = self._store_stats
        if state.get("generation") != stats.get("generation"):
            stats = _safe_stats(store, self.net.status_kendall)
        elif "photos" in state and state["photos"] != stats.get("photos"):
            stats = {**stats, "photos": state["photos"]}
        with self._lock:
            self._store_state, self._store_stats = state, stats

    # --- serving copies (serving thread) ---------------------------------------------------------

    def _serve_loop(self) -> None:
        """Answer copy/<me>/... queries (store reads may wait for an ingest batch: not in Zenoh's threads)."""
        while True:
            query = self._serve_q.get()
            if query is None or self._closing.is_set():
                return
            try:
                self.wire.reply(query, self._matching_copies(query))
            except zenoh.ZError as exc:  # closing, or the querier went away
                log.debug("copy query not answered: %s", exc)

    def _matching_copies(self, query: Any) -> Iterator[tuple[str, bytes]]:
        """(copy key, sealed PhotoFeatures rebuilt from the store) of held photos the query asks
        for, one at a time (Wire.reply takes a bounded number)."""
        store, wire = self._store, self.wire
        if store is None or wire is None:
            return
        ke = query.key_expr
        with self._lock:
            signatures = dict(self._signatures)
        for gid in self.held():
            if gid not in signatures:  # unsigned: a copy would be refused
                continue
            origin, pid = keys.split_global_photo_id(gid)
            key = keys.copy(self.session, self.peer_id, origin, pid)
            if not ke.intersects(key):
                continue
            try:
                feats, K, meta = store.features(gid), store.photo_K(gid), dict(store.photo_meta(gid) or {})
            except STORE_ERRORS as exc:  # closed meanwhile
                log.debug("copy of %s not served: %s", gid, exc)
                continue
            # the ingest added peer/photo/timestamp to the sender's meta: give the original back
            ts = meta.pop("timestamp", 0.0)
            meta.pop("peer", None)
            meta.pop("photo", None)
            msg = with_signature(features_message(origin, pid, feats, K, meta, timestamp=ts), signatures[gid])
            yield key, wire.seal(msg)


def move_aside(db: str) -> str:
    """Rename a store file and its SQLite companions (-wal, -shm) to ``<db>.damaged-<UTC time>``;
    the new name. Its photo folder and key file stay (they are not the store)."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    dest = f"{db}.damaged-{stamp}"
    n = 1
    while os.path.exists(dest):
        n += 1
        dest = f"{db}.damaged-{stamp}-{n}"
    for suffix in ("-wal", "-shm"):
        if os.path.exists(db + suffix):
            os.replace(db + suffix, dest + suffix)
    os.replace(db, dest)
    return dest


def _safe_stats(store: Store, kendall: bool = False) -> dict[str, Any]:
    """The status file's "store" block; ``kendall`` (NetworkConfig.status_kendall): with the store's
    full figures (Kendall distances: scipy.stats, ~42 MB resident per peer, ~0.2 s per generation)."""
    if not kendall:
        try:
            words = store.ranks()[0]
            lb = store.last_build_s
            return {"photos": len(store), "generation": int(store.generation), "multi_view_words": int(len(words)),
                    "last_build_s": float(lb) if np.isfinite(lb) else None}
        except STORE_ERRORS as exc:  # a store without a dictionary yet
            return {"photos": len(store), "error": str(exc)}
    try:
        st = store.stats()
        return {k: (v if isinstance(v, int | float | str | bool) or v is None else str(v)) for k, v in st.items()}
    except STORE_ERRORS as exc:  # a store without a dictionary yet may not have every figure
        return {"error": str(exc)}
