"""Rebuild once, share the result: which replica computes a dictionary rebuild, and how the others
get it.

A rebuild is a deterministic function of the photo set (sofa_store.rebuild.prepare), so replicas
holding the same photos need not all compute it. Without a coordinator:

- Every replica announces what it holds: a SetState on ``set/<me>`` (the fingerprint of its photo
  set, sofa_store.generation_wire.photo_set_fingerprint; the set of the generation it serves,
  if any; whether it is computing one), when its set changes (at most every ANNOUNCE_GAP_S) and
  with the heartbeat.
- When its replica wants a rebuild (the store's policy, after the debounce), ``plan`` says what
  to do: if a present peer announces a generation built from exactly this set, fetch it (its
  parts on ``gen/<builder>/<part>``, one get each); else if this replica has the lowest id among
  itself and the present peers announcing the same set, compute it (and publish it); else wait
  for that builder, at most NetworkConfig.shared_wait_s + shared_wait_per_photo_s x photos
  (the fallback: then compute its own, as without sharing). A builder that leaves is no longer
  present: the next lowest id computes at once.
- A fetched generation is checked before it is installed (generation_wire.receive: the photo set,
  a spot check re-quantising a few of this replica's own photos, the announced store fingerprint);
  parts are signed by the builder's key (the wire: Ed25519 signature, id bound to the key). One
  that fails is logged as rejected (RejectLog, one line) and this replica computes its own;
  that builder's generation for that set is not asked for again.
- A replica that computed a rebuild serves it (its latest only) until its next one: late joiners
  and slow peers fetch it.

Replicas still agree bit for bit: an installed generation is the builder's words and ranks of the
same photos, and the receiver's store fingerprint is checked against the builder's.

Threads: ``on_state`` and ``on_query`` run in Zenoh's threads (short; ``_lock``); ``plan``,
``announce`` in the replica's ingest thread; ``fetch`` and ``publish`` in its rebuild thread.
"""

from __future__ import annotations

import hashlib
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from peer.config import NetworkConfig
from protocol import ProtocolError, encode, keys
from protocol.limits import MAX_GENERATION_BYTES, MAX_GENERATION_PART_BYTES, MAX_GENERATION_PARTS
from protocol.messages import GenerationPart, SetState
from sofa_store import StoreView
from sofa_store import generation_wire as gw
from sofa_store.store import PreparedRebuild

log = logging.getLogger("havealook.peer")

ANNOUNCE_GAP_S = 0.25  # a changed photo set is announced at most this often (a burst changes it per batch)
STATE_TTL_S = 30.0  # a peer's SetState older than this no longer counts (its heartbeat re-puts it every 2 s)
MAX_STATES = 4096  # peers whose SetState is remembered at most
MAX_SERVE_QUERIES = 1024  # gen/ queries waiting for the serving thread at most (a crowd asks parts x peers)


@dataclass(frozen=True)
class Plan:
    """What the replica does about a wanted rebuild: "compute", "fetch" (from ``builder``, whose
    announcement is ``offer``) or "wait"."""

    action: str
    builder: str = ""
    offer: SetState | None = None
    photos: int = 0  # photos of the set when planned
    for_others: bool = False  # other replicas wait for it (then it is cancelled when the set grows: of no use to them)


class SharedRebuild:
    """The sharing side of one replica (see the module docstring)."""

    def __init__(self, peer_id: str, session: str, net: NetworkConfig, present: Callable[[], set[str]]) -> None:
        self.peer_id = peer_id
        self.session = session
        self.net = net
        self._present = present
        self._lock = threading.Lock()
        # under _lock
        self._states: dict[str, tuple[SetState, float, float]] = {}  # peer -> (its latest SetState, monotonic
        #                                                            time it came, ... its photo set last changed)
        self._served: tuple[str, str, list[bytes]] | None = None  # (photo set, digest, encoded parts)
        self.building = False
        self._queries: queue.Queue = queue.Queue(maxsize=MAX_SERVE_QUERIES)  # gen/ queries for the serving thread
        self._server: threading.Thread | None = None  # started with the first query
        self.published_bytes = 0  # size of the last generation served (compressed), bytes
        # computed: rebuilds this replica prepared itself in the background; built_inline: a first
        # dictionary built while ingesting (before it heard of a peer holding photos)
        self.counts = {"computed": 0, "installed_shared": 0, "published": 0, "rejected_shared": 0, "built_inline": 0}
        # wall-clock times (time.time(), s) of the phases of the latest rebuild: planned, fetch_start,
        # parts_received, checked (fetch) or compute_start, computed, published (compute); installed
        self._phases: dict[str, float] = {}
        # ingest thread only
        self.photo_set = ""  # fingerprint of the photo set the store holds now
        self.photos = 0
        self._wait: tuple[str, float, float] | None = None  # (photo set, monotonic time waiting for it began,
        #                                                    ... the builder was last seen computing)
        self._refused: set[tuple[str, str]] = set()  # (builder, digest) whose generation failed its check
        self._announced = ("", -1e9)  # (what was announced, monotonic time)

    # --- what peers announce (Zenoh threads) -------------------------------------------------------

    def on_state(self, st: SetState) -> bool:
        """A verified SetState of another peer; True when it offers a generation not seen before
        from it (the replica then re-plans at once)."""
        if st.peer_id == self.peer_id:
            return False
        now = time.monotonic()
        with self._lock:
            old = self._states.pop(st.peer_id, None)
            changed = now if old is None or old[0].photo_set != st.photo_set else old[2]
            self._states[st.peer_id] = (st, now, changed)
            while len(self._states) > MAX_STATES:
                del self._states[next(iter(self._states))]
        return bool(st.built_set) and (old is None or old[0].digest != st.digest or old[0].photo_set != st.photo_set)

    def state(self) -> SetState:
        """This replica's announcement now."""
        with self._lock:
            served, building = self._served, self.building
        if served is None:
            return SetState(self.peer_id, self.photo_set, self.photos, building=building, timestamp=time.time())
        return SetState(self.peer_id, self.photo_set, self.photos, built_set=served[0], parts=len(served[2]),
                        digest=served[1], building=building, timestamp=time.time())

    def due_announce(self, force: bool) -> SetState | None:
        """The SetState to put now, or None (unchanged, or changed less than ANNOUNCE_GAP_S ago)."""
        st = self.state()
        what = f"{st.photo_set}/{st.built_set}/{st.digest}/{st.building}"
        now = time.monotonic()
        if not force and (what == self._announced[0] or now - self._announced[1] < ANNOUNCE_GAP_S):
            return None
        self._announced = (what, now)
        return st

    # --- deciding (ingest thread) ------------------------------------------------------------------

    def set_photos(self, view: StoreView) -> None:
        """Note the photo set the store holds now (after each batch)."""
        photos = view.state.photos
        self.photo_set = gw.photo_set_fingerprint(photos)  # cheap: sorted ids and digests
        self.photos = len(photos.features)

    def _fresh_states(self) -> dict[str, SetState]:
        return {p: st for p, (st, _) in self._fresh().items()}

    def _fresh(self) -> dict[str, tuple[SetState, float]]:
        """Present peers' recent SetStates with the monotonic time their photo set last changed."""
        now = time.monotonic()
        present = self._present()
        with self._lock:
            return {p: (st, c) for p, (st, t, c) in self._states.items() if p in present and now - t < STATE_TTL_S}

    def peers_with_set(self, photo_set: str) -> list[str]:
        """The present peers (not this one) announcing the photo set ``photo_set`` (sorted ids)."""
        return sorted(p for p, st in self._fresh_states().items() if st.photo_set == photo_set)

    def peers_hold_photos(self) -> bool:
        """Whether a present peer announces a photo set (a generation may come from it)."""
        return self.net.shared_rebuild and any(st.photos > 0 for st in self._fresh_states().values())

    def wait_limit_s(self) -> float:
        """How long a replica waits for the builder of its set before computing its own."""
        return self.net.shared_wait_s + self.net.shared_wait_per_photo_s * self.photos

    def plan(self) -> Plan:
        """What to do about a rebuild of the current photo set (module docstring)."""
        if not self.net.shared_rebuild:
            return Plan("compute", photos=self.photos)
        f = self.photo_set
        fresh = self._fresh()
        states = {p: st for p, (st, _) in fresh.items()}
        offers = sorted(p for p, st in states.items() if st.built_set == f and (p, st.digest) not in self._refused)
        if offers:
            return Plan("fetch", offers[0], states[offers[0]])
        now = time.monotonic()
        # candidates: the peers holding the same set, and those catching up to it (fewer photos, their set
        # changed within shared_elect_s: they hold it in a moment); one already computing it is waited for
        building = sorted(p for p, st in states.items() if st.photo_set == f and st.building)
        catching = [p for p, (st, c) in fresh.items()
                    if st.photo_set != f and st.photos <= self.photos and now - c < self.net.shared_elect_s]
        builder = building[0] if building else min(
            [self.peer_id] + [p for p, st in states.items() if st.photo_set == f] + catching)
        if builder == self.peer_id:
            others = any(st.photo_set == f for st in states.values()) or bool(catching)
            return Plan("compute", photos=self.photos, for_others=others)
        if self._wait is None or self._wait[0] != f:
            self._wait = (f, now, now)
            log.debug("waiting for %s to rebuild the set %s (%d photos)", builder, f, self.photos)
        st = states.get(builder)
        if st is not None and st.building:  # its progress: computing (this set or the one before it)
            self._wait = (f, self._wait[1], now)
        limit = self.wait_limit_s()
        since_busy, since_start = now - self._wait[2], now - self._wait[1]
        if since_busy >= limit or since_start >= self.net.shared_wait_cap_factor * limit:
            log.info("no generation from %s for the set %s within %.1f s (%.1f s since it said it was computing): "
                     "computing it here", builder, f, since_start, since_busy)
            return Plan("compute", photos=self.photos)
        return Plan("wait", builder)

    def waiting(self) -> bool:
        """Whether the replica waits for another peer's generation of its current set."""
        return self._wait is not None and self._wait[0] == self.photo_set and self.net.shared_rebuild

    def done_waiting(self) -> None:
        self._wait = None

    def count(self, name: str) -> None:
        with self._lock:
            self.counts[name] += 1

    def mark(self, phase: str, first: bool = False) -> None:
        """Note the wall-clock time of a phase of the current rebuild (``first``: it begins one)."""
        with self._lock:
            if first:
                self._phases = {}
            self._phases[phase] = time.time()

    def phases(self) -> dict[str, float]:
        """The status file's "rebuild_phases": when each phase of the latest rebuild ended (time.time())."""
        with self._lock:
            return dict(self._phases)

    def figures(self) -> dict[str, int]:
        """The status file's "rebuilds" object."""
        with self._lock:
            return {k: self.counts[k] for k in ("computed", "installed_shared", "published", "built_inline")}

    # --- fetching (rebuild thread) -----------------------------------------------------------------

    def fetch(self, wire: Any, plan: Plan, view: StoreView, closing: threading.Event) -> PreparedRebuild:
        """Fetch, verify and check the generation ``plan`` offers for the store of ``view``; a
        PreparedRebuild to install, or GenerationRejected / TimeoutError (the caller logs it as
        rejected and computes its own)."""
        offer = plan.offer
        assert offer is not None
        if offer.built_set != self.photo_set or offer.built_set != gw.photo_set_fingerprint(view.state.photos):
            raise gw.GenerationRejected(f"the set changed meanwhile ({offer.built_set} offered)")
        got: queue.Queue = queue.Queue()
        s, b = self.session, plan.builder

        def fits(m: GenerationPart, ids: list[str]) -> None:
            if [m.builder, str(m.index)] != ids:
                raise ProtocolError(f"generation part {m.builder}/{m.index} on key {'/'.join(ids)}")

        def on_reply(kind: str, key: str, payload: bytes) -> None:
            r = wire.open(key, payload, "gen", GenerationPart, fits)
            if r is not None:
                got.put(r[0])

        for i in range(offer.parts):
            wire.get(keys.generation_part(s, b, i), on_reply, self.net.shared_fetch_timeout_s)
        parts: dict[int, GenerationPart] = {}
        end = time.monotonic() + self.net.shared_fetch_timeout_s
        while len(parts) < offer.parts:
            left = end - time.monotonic()
            if left <= 0 or closing.is_set():
                raise TimeoutError(f"{len(parts)} of {offer.parts} parts of {b}'s generation came")
            try:
                m = got.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            if m.digest != offer.digest or m.photo_set != offer.built_set or m.parts != offer.parts:
                continue  # a part of another generation of it (it rebuilt meanwhile): not this one
            parts[m.index] = m
        data = b"".join(parts[i].chunk for i in range(offer.parts))
        self.mark("parts_received")
        if hashlib.sha256(data).hexdigest() != offer.digest:
            raise gw.GenerationRejected("the parts do not make the announced digest")
        first = parts[0]
        rb = gw.receive(view, data, max_bytes=MAX_GENERATION_BYTES, fingerprint=first.fingerprint,
                        spot=self.net.shared_spot_photos, salt=self.peer_id, tolerance=self.net.shared_spot_tolerance)
        self.mark("checked")
        return rb

    def refuse(self, plan: Plan) -> None:
        if plan.offer is not None:
            self._refused.add((plan.builder, plan.offer.digest))
            if len(self._refused) > 4096:
                self._refused.clear()

    # --- publishing (rebuild thread) and serving (Zenoh threads) -------------------------------------

    def publish(self, rb: PreparedRebuild, view_config: Any, photo_set: str) -> int:
        """Encode a generation this replica computed and serve it (its parts replace the previous
        generation's); returns its size in bytes (compressed)."""
        data = gw.encode_generation(rb, self.net.generation_compress_level)
        step = max(1, min(self.net.generation_part_bytes, MAX_GENERATION_PART_BYTES))
        chunks = [data[i : i + step] for i in range(0, len(data), step)] or [b""]
        if len(chunks) > MAX_GENERATION_PARTS:
            log.warning("generation of %d photos is %d bytes: over %d parts, not shared", len(rb.ids), len(data),
                        MAX_GENERATION_PARTS)
            return len(data)
        digest = hashlib.sha256(data).hexdigest()
        fp = StoreView(rb.state, view_config).fingerprint()
        now = time.time()
        bodies = [
            encode(GenerationPart(self.peer_id, photo_set, digest, i, len(chunks), c,
                                  base_generation=rb.base_generation, fingerprint=fp, photos=len(rb.ids),
                                  timestamp=now))
            for i, c in enumerate(chunks)
        ]
        with self._lock:
            self._served = (photo_set, digest, bodies)
            self.counts["published"] += 1
            self.published_bytes = len(data)
        self.mark("published")
        return len(data)

    def on_query(self, wire: Any, query: Any) -> None:
        """A verified gen/<me>/* query (Zenoh thread): queued for the serving thread (sealing MBs
        there, not in Zenoh's threads); beyond MAX_SERVE_QUERIES waiting: dropped (asked again)."""
        with self._lock:
            if self._server is None:
                self._server = threading.Thread(target=self._serve_loop, args=(wire,), daemon=True,
                                                name=f"gen-serve-{self.peer_id}")
                self._server.start()
        try:
            self._queries.put_nowait(query)
        except queue.Full:
            query.drop()

    def stop(self) -> None:
        """End the serving thread (the peer is closing)."""
        try:
            self._queries.put_nowait(None)
        except queue.Full:  # a daemon thread: it goes with the process
            log.debug("generation queries still queued at close")

    def _serve_loop(self, wire: Any) -> None:
        while True:
            query = self._queries.get()
            if query is None:
                return
            try:
                self._answer(wire, query)
            except zenoh.ZError as exc:  # closing, or the querier went away
                log.debug("generation query not answered: %s", exc)

    def _answer(self, wire: Any, query: Any) -> None:
        """The part a gen/<me>/* query names of the served generation (sealed now)."""
        with self._lock:
            served = self._served
        if served is None:
            query.drop()
            return
        ke = query.key_expr
        wire.reply(query, ((keys.generation_part(self.session, self.peer_id, i), wire.seal_body(body))
                           for i, body in enumerate(served[2])
                           if ke.intersects(keys.generation_part(self.session, self.peer_id, i))))
