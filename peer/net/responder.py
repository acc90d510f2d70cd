"""Answers look requests: guidance on this peer's camera towards another peer's photo.

A LookRequest (opened and checked by the wire: authentic, fresh, not replayed) is queued for the
guidance thread, one at a time, ONCE per request id (NetworkConfig.seen_requests ids remembered;
a look re-sent under a known id is rejected), at most NetworkConfig.max_pending_looks waiting
(more: dropped, counted). The wire has bound the look's requester id to its signing key; a
Cancelled stops a look only when it names that look's requester (and the wire has bound that id
to the cancel's signer): a member cannot cancel another's look.
For each: "cannot help" with the reason (no camera, photo not in the store), or an ACCEPTED update
at once (a guidance step takes seconds), a bounded wait for a due rebuild (so guidance runs on the
rebuilt dictionary, not the interim one of a burst), then a GuidanceSession built from the peer's
GuidanceConfig on a read view of the store, driven by the image source's closed loop
(``ImageSource.guide``). Every step it takes is streamed as a GuidanceUpdate (with an overlay
JPEG drawn on the captured view), the end as a GuidanceDone. A Cancelled for the request (or the
peer closing) stops it at its next step.

Set up once, share it (NetworkConfig.shared_setup): a session's setup (the target located in the
store photos, peer.guidance.shared_setup) is the same for every responder holding the same store,
so one computes it: the builder, elected per look without a coordinator as the first by
sha256(request id / peer id) among this peer and the present replicas announcing the same photo
set (peer.net.shared_rebuild's SetStates; the requester is never one). The builder puts it as a
signed GuidanceSetup on setup/<request>/<builder> (and serves it there for a responder that comes
to the look later); the others wait for it, at most NetworkConfig.shared_setup_wait_s and only
while the builder is present, and install it when it is for this look (photo, target), this
store (fingerprint) and these guidance parameters (config digest), and it decodes and fits
(the first photos it names are those this store gives for I_d). Otherwise (not heard in time,
forged: the wire refuses it; mismatched or not fitting: refused here, one RejectLog line) a
responder computes its own, as without sharing. Counters: setup_computed, setup_installed,
setup_published, setup_rejected, setup_waited_out.

Runs in the guidance thread only (``guide-<me>``), never in the ingest path: the session is built
and stepped on ``Replica.read_view()`` (Store.snapshot(), taken when guidance starts) with no
lock held, so ingest, rebuilds and copies go on while a look is being answered. Photos first: the
guidance thread runs at a lower CPU priority (NetworkConfig.guidance_nice) and its store reads give
way, bounded, while the replica ingests (guidance_yield_s): they share one GIL and, on a loaded
machine, one core.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import queue
import threading
import time
from collections import OrderedDict
from typing import Any

import cv2
import numpy as np
import zenoh

from peer.config import GuidanceConfig, NetworkConfig
from peer.guidance import GuidanceSession
from peer.guidance.shared_setup import SetupRejected, config_digest, decode_setup, encode_setup, export_setup
from peer.live.overlay import draw_overlay, in_centre_region
from peer.net.photos import encode_jpeg
from peer.net.replica import Replica
from peer.net.wire import Wire
from peer.sources.base import ImageSource
from protocol import Cancelled, GuidanceDone, GuidanceUpdate, LookRequest, ProtocolError, encode, keys
from protocol.limits import MAX_SETUP_BYTES
from protocol.messages import GuidanceSetup
from sofa_store import StoreView
from sofa_store.generation_wire import photo_set_fingerprint

log = logging.getLogger("havealook.peer")

ACCEPTED = "accepted"  # state of the first update a responder sends: it has started guidance
MAX_OVERLAY_BYTES = 400_000  # a larger overlay JPEG is not sent (the update goes without it)
MAX_HEARD_SETUPS = 16  # shared setups of other builders kept until their look is answered (bounded memory)
MAX_SERVED_SETUPS = 8  # own setups served on setup/<request>/<me> (the latest looks)


class _Stop(Exception):
    """Raised inside a guidance loop when the request was cancelled or the peer is closing."""


class Responder:
    """The guidance thread of peer ``peer_id`` and the look/cancel messages that feed it."""

    def __init__(
        self,
        wire: Wire,
        replica: Replica,
        source: ImageSource | None,
        *,
        peer_id: str,
        guidance: GuidanceConfig,
        net: NetworkConfig,
        closing: threading.Event,
    ) -> None:
        self.wire = wire
        self.replica = replica
        self.source = source
        self.peer_id = peer_id
        self.session = wire.session
        self.guidance = guidance
        self.net = net
        self._closing = closing
        self._q: queue.Queue = queue.Queue()  # LookRequests waiting for the guidance thread
        self._lock = threading.Lock()  # guards _cancelled, _seen, _waiting (written from Zenoh's threads)
        self._cancelled: OrderedDict[str, str] = OrderedDict()  # request id -> requester that cancelled (bounded)
        self._seen: OrderedDict[str, str] = OrderedDict()  # request id -> its requester, queued once (bounded)
        self._waiting = 0  # requests in _q
        self._thread = threading.Thread(target=self._loop, name=f"guide-{peer_id}", daemon=True)
        # shared setups (under _setup_cond): (request id, builder) -> a heard GuidanceSetup
        self._setup_cond = threading.Condition()
        self._heard: OrderedDict[tuple[str, str], GuidanceSetup] = OrderedDict()
        self._served: OrderedDict[str, bytes] = OrderedDict()  # request id -> encoded own setup
        self._config_digest = config_digest(guidance)
        # the photo-photo F's the sessions computed, kept for the next looks on the same store (guidance
        # thread only): (store fingerprint, the cache); a new generation starts a new one
        self._pairs: tuple[str, dict] = ("", {})

    def start(self) -> None:
        if self.net.shared_setup:  # before the thread: a setup put meanwhile is heard
            self.wire.subscribe(keys.setups(self.session), self.on_setup, remote_only=True)
            self.wire.queryable(keys.setups_by(self.session, self.peer_id), self.on_setup_query)
        self._thread.start()

    def stop(self) -> None:
        self._q.put(None)

    def join(self, timeout_s: float) -> None:
        if self._thread.is_alive():
            self._thread.join(timeout=timeout_s)

    # --- Zenoh callbacks (short) -----------------------------------------------------------------

    def on_look(self, sample: Any) -> None:
        r = self.wire.open_sample(sample, "look", LookRequest, _look_fits)
        if r is None:
            return
        msg, (requester, rid) = r
        if requester == self.peer_id:
            return
        with self._lock:
            seen = rid in self._seen
            full = self._waiting >= self.net.max_pending_looks
            if not seen and not full:
                _remember(self._seen, rid, self.net.seen_requests, requester)
                self._waiting += 1
        if seen:
            self.wire.reject(str(sample.key_expr), ProtocolError(f"look request {rid} seen already"))
        elif full:
            self.wire.counters.add("dropped")
            self.wire.rejects.note(str(sample.key_expr), f"dropped: {self.net.max_pending_looks} looks waiting")
        else:
            self._q.put(msg)

    def on_cancel(self, sample: Any) -> None:
        r = self.wire.open_sample(sample, "cancel", Cancelled, _cancel_fits)
        if r is None:
            return
        msg = r[0]
        with self._lock:
            asker = self._seen.get(msg.request_id)
            mine = asker is None or asker == msg.requester  # not seen yet: checked when the look comes
            if mine:
                _remember(self._cancelled, msg.request_id, self.net.seen_requests, msg.requester)
        if not mine:
            self.wire.reject(str(sample.key_expr),
                             ProtocolError(f"cancel of {msg.request_id} by {msg.requester}, asked by {asker}"))

    def on_setup(self, sample: Any) -> None:
        """A GuidanceSetup put (or a reply to this peer's get): kept, verified by the wire, for the
        guidance thread (it decides whether to install it)."""
        self._heard_setup(str(sample.key_expr), sample.payload.to_bytes())

    def _heard_setup(self, key: str, payload: bytes) -> None:
        r = self.wire.open(key, payload, "setup", GuidanceSetup, _setup_fits)
        if r is None:
            return
        msg = r[0]
        with self._setup_cond:
            self._heard[(msg.request_id, msg.builder)] = msg
            while len(self._heard) > MAX_HEARD_SETUPS:
                self._heard.popitem(last=False)
            self._setup_cond.notify_all()

    def on_setup_query(self, query: Any) -> None:
        """A verified get of setup/<request>/<me>: the setup this peer computed for that look, if any."""
        ke = query.key_expr
        with self._setup_cond:
            served = list(self._served.items())
        self.wire.reply(query, [(keys.setup(self.session, rid, self.peer_id), self.wire.seal_body(body))
                                for rid, body in served if ke.intersects(keys.setup(self.session, rid, self.peer_id))])

    def cancelled(self, request_id: str) -> bool:
        """Whether the member that asked ``request_id`` cancelled it."""
        with self._lock:
            by = self._cancelled.get(request_id)
            return by is not None and by == self._seen.get(request_id, by)

    def check(self, req: LookRequest) -> None:
        """Raise _Stop when ``req`` was cancelled or the peer is closing."""
        if self._closing.is_set() or self.cancelled(req.request_id):
            raise _Stop()

    # --- guidance thread ----------------------------------------------------------------------------

    def _loop(self) -> None:
        if self.net.guidance_nice > 0:
            lower_thread_priority(self.net.guidance_nice)
        while True:
            req = self._q.get()
            if req is None or self._closing.is_set():
                return
            with self._lock:
                self._waiting -= 1
            try:
                self._answer(req)
            except _Stop:
                self._send_done(req, "cancelled" if self.cancelled(req.request_id) else "peer closing")
            # The thread's outermost loop: whatever a session raises (numerical failures in numpy,
            # OpenCV, the store) ends that request with its error sent to the requester, never the
            # thread that answers the next one.
            except Exception as exc:
                log.exception("guidance for %s failed", req.request_id)
                self._send_done(req, f"error: {type(exc).__name__}: {exc}"[:500])

    def _answer(self, req: LookRequest) -> None:
        if self.cancelled(req.request_id):
            self._send_done(req, "cancelled")
            return
        if self.source is None:
            self._cannot(req, "cannot help: this peer has no camera")
            return
        if not self.replica.has(req.photo_id):
            self._cannot(req, f"cannot help: photo {req.photo_id} is not in my store")
            return
        # Tell the requester at once that this peer is on it (a guidance step takes seconds).
        self._put_answer(req, GuidanceUpdate(req.request_id, self.peer_id, ACCEPTED, 0, timestamp=time.time()))
        if self.replica.read_view() is None:
            self._cannot(req, "cannot help: my store is closed")
            return
        self._wait_for_rebuild(req)
        # The session reads this view only: ingest goes on meanwhile, and a rebuild installed
        # meanwhile changes nothing the session sees (it keeps the word ids of its generation).
        snapshot = self.replica.read_view()
        if snapshot is None:
            self._cannot(req, "cannot help: my store is closed")
            return
        view = _PhotosFirst(snapshot, self.replica, self.net.guidance_yield_s, self.net.guidance_yield_budget_s)
        source = self.source
        holder: dict[str, _ReportingSession] = {}
        # set up before the first capture: shared by the look's builder, or computed here (and
        # shared when this peer is the builder); the first capture then takes step 0
        inner = self._set_up(req, snapshot, view, source.K)

        def make_session(frame: np.ndarray) -> _ReportingSession:
            self.check(req)
            inner.capture(frame)
            holder["s"] = _ReportingSession(self, req, inner, frame)
            return holder["s"]

        ended = source.guide(make_session, max_steps=self.net.max_guidance_steps)
        s = holder.get("s")
        if s is None:
            self._cannot(req, f"cannot help: {ended}")
            return
        outcome = s.outcome if s.done else str(ended)
        res = s.step_result
        try:
            detail = json.dumps(source.report())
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

    # --- set up once, share it ----------------------------------------------------------------------

    def _session(self, req: LookRequest, snapshot: StoreView, view: Any, K: np.ndarray | None,
                 setup: Any = None) -> GuidanceSession:
        return GuidanceSession(view, None, K, req.photo_id, target=req.target, config=self.guidance, setup=setup,
                               pairs=self._pair_cache(snapshot))

    def _pair_cache(self, snapshot: StoreView) -> dict | None:
        """The store photos' F cache for sessions on ``snapshot`` (NetworkConfig.guidance_pair_cache
        pairs at most: emptied when full; None: off). Keyed by the store fingerprint: F's of
        another generation are never reused."""
        if self.net.guidance_pair_cache <= 0:
            return None
        fp = snapshot.fingerprint()
        if self._pairs[0] != fp or len(self._pairs[1]) > self.net.guidance_pair_cache:
            self._pairs = (fp, {})
        return self._pairs[1]

    def builder_of(self, req: LookRequest, snapshot: StoreView) -> tuple[str, str]:
        """(the elected builder of ``req``'s setup, the photo set it was elected on): the first by
        sha256(request id / peer id) among this peer and the present replicas announcing this
        store's photo set, the requester left out (module docstring)."""
        photo_set = photo_set_fingerprint(snapshot.state.photos)
        if not self.net.shared_setup or not self.net.shared_rebuild:
            return self.peer_id, photo_set
        cands = {self.peer_id} | set(self.replica.shared.peers_with_set(photo_set))
        cands.discard(req.requester)
        rank = {p: hashlib.sha256(f"{req.request_id}/{p}".encode()).hexdigest() for p in cands}
        return min(cands, key=lambda p: (rank[p], p)), photo_set

    def _set_up(self, req: LookRequest, snapshot: StoreView, view: Any, K: np.ndarray | None) -> GuidanceSession:
        """The look's session, set up (not yet stepped): the builder's shared setup installed, or
        computed here (and put for the others when this peer is the builder)."""
        builder, photo_set = self.builder_of(req, snapshot)
        counters = self.wire.counters
        if builder == self.peer_id:
            t0 = time.perf_counter()
            s = self._session(req, snapshot, view, K)
            counters.add("setup_computed")
            if self.net.shared_setup and self.replica.shared.peers_with_set(photo_set):
                self._publish_setup(req, s, snapshot, time.perf_counter() - t0)
            return s
        msg = self._await_setup(req, builder, photo_set)
        if msg is not None:
            key = keys.setup(self.session, req.request_id, builder)
            try:
                self._fits_look(msg, req, snapshot)
                s = self._session(req, snapshot, view, K, setup=decode_setup(msg.body, MAX_SETUP_BYTES))
                counters.add("setup_installed")
                log.info("look %s: installed the setup %s computed (%d photos, %.2f s there)", req.request_id,
                         builder, s.setup_photos, msg.setup_s)
                return s
            except (SetupRejected, ValueError, KeyError, TypeError) as exc:  # SetupRejected: does not fit; the
                # others: a shape this build does not expect (a setup is never trusted to be well formed)
                counters.add("setup_rejected")
                self.wire.reject(key, ProtocolError(f"setup refused, computing my own: {exc}"))
        else:
            counters.add("setup_waited_out")
        self.check(req)
        s = self._session(req, snapshot, view, K)
        counters.add("setup_computed")
        return s

    def _fits_look(self, msg: GuidanceSetup, req: LookRequest, snapshot: StoreView) -> None:
        """SetupRejected unless ``msg`` is for this look, this store and these guidance parameters."""
        if msg.photo_id != req.photo_id or msg.target != req.target:
            raise SetupRejected(f"for {msg.photo_id} at {msg.target}, the look asks {req.photo_id} at {req.target}")
        fp = snapshot.fingerprint()
        if msg.fingerprint != fp:
            raise SetupRejected(f"computed on the store {msg.fingerprint}, mine is {fp}")
        if msg.config != self._config_digest:
            raise SetupRejected(f"guidance parameters {msg.config}, mine are {self._config_digest}")

    def _publish_setup(self, req: LookRequest, s: GuidanceSession, snapshot: StoreView, setup_s: float) -> None:
        """Put this peer's setup of ``req`` for the other responders and serve it."""
        try:
            body = encode_setup(export_setup(s))
            msg = GuidanceSetup(req.request_id, self.peer_id, req.photo_id, snapshot.fingerprint(),
                                self._config_digest, body, target=req.target, setup_s=setup_s, timestamp=time.time())
            sealed = self.wire.seal(msg)
        except (ValueError, ProtocolError) as exc:  # too large, or I_d not a store photo: each computes its own
            log.warning("look %s: setup not shared: %s", req.request_id, exc)
            return
        with self._setup_cond:
            self._served[req.request_id] = encode(msg)  # sealed afresh for each query
            while len(self._served) > MAX_SERVED_SETUPS:
                self._served.popitem(last=False)
        self.wire.put(keys.setup(self.session, req.request_id, self.peer_id), sealed=sealed)
        self.wire.counters.add("setup_published")
        log.info("look %s: setup computed in %.2f s and shared (%d photos, %d bytes)", req.request_id, setup_s,
                 s.setup_photos, len(body))

    def _await_setup(self, req: LookRequest, builder: str, photo_set: str) -> GuidanceSetup | None:
        """The builder's setup of ``req`` once heard (asked for once, in case it was put before this
        peer listened); None when it does not come within shared_setup_wait_s or the builder is
        gone (no longer announcing this photo set)."""
        rid = req.request_id
        self.wire.get(keys.setup(self.session, rid, builder), lambda kind, k, p: self._heard_setup(k, p),
                      self.net.shared_setup_wait_s)
        end = time.monotonic() + self.net.shared_setup_wait_s
        t0 = time.monotonic()
        while True:
            with self._setup_cond:
                msg = self._heard.pop((rid, builder), None)
                if msg is None and time.monotonic() < end:
                    self._setup_cond.wait(0.2)
                    msg = self._heard.pop((rid, builder), None)
            if msg is not None:
                return msg
            self.check(req)
            if time.monotonic() >= end:
                log.info("look %s: no setup from %s within %.1f s: computing my own", rid, builder,
                         self.net.shared_setup_wait_s)
                return None
            if builder not in self.replica.shared.peers_with_set(photo_set):
                log.info("look %s: the builder %s left (or its photos changed) after %.1f s: computing my own",
                         rid, builder, time.monotonic() - t0)
                return None

    def _wait_for_rebuild(self, req: LookRequest) -> None:
        """Right after a burst the dictionary is the interim one (built from the first photos, words
        not yet cleaned) and a rebuild is due or running: wait for it (bounded), so guidance runs on
        the rebuilt store. The requester already has its "accepted" update."""
        end = time.monotonic() + self.net.look_wait_rebuild_s
        while time.monotonic() < end and not self._closing.is_set() and not self.cancelled(req.request_id):
            if not self.replica.rebuild_awaited():
                return
            time.sleep(0.1)

    # --- answers ----------------------------------------------------------------------------------------

    def _put_answer(self, req: LookRequest, msg: GuidanceUpdate | GuidanceDone) -> None:
        self.wire.put(keys.answer(self.session, req.request_id, self.peer_id), msg)

    def _send_done(
        self,
        req: LookRequest,
        outcome: str,
        steps: int = 0,
        centred: bool = False,
        support: tuple[str, ...] = (),
        detail: str = "",
    ) -> None:
        done = GuidanceDone(
            req.request_id,
            self.peer_id,
            outcome[:500],
            steps=steps,
            centred=centred,
            support=tuple(str(s) for s in support)[:64],
            detail=detail[:4000],
            timestamp=time.time(),
        )
        try:
            self._put_answer(req, done)
        except zenoh.ZError as exc:  # closing
            log.debug("done not sent: %s", exc)

    def _cannot(self, req: LookRequest, reason: str) -> None:
        """A peer that cannot help says why: one update with the reason, then done."""
        self._put_answer(req, GuidanceUpdate(req.request_id, self.peer_id, reason, 0, timestamp=time.time()))
        self._send_done(req, reason)

    def send_update(self, req: LookRequest, res: Any, frame: np.ndarray, step: int, inner: Any) -> bool:
        """Stream one step (its result ``res`` on the captured view ``frame`` (H, W[, 3]) uint8);
        returns whether the target is centred in this view."""
        h, w = frame.shape[:2]
        point = getattr(res, "point", None)
        point = None if point is None else tuple(float(v) for v in np.asarray(point, float).reshape(2))
        if point is not None and not all(np.isfinite(point)):
            point = None
        centred = False
        overlay = None
        try:
            centred = bool(getattr(res, "final", False)) and in_centre_region(
                None if point is None else np.array(point), w, h
            ) and getattr(res, "status", "") != "unconfirmed"  # an unconfirmed claim is never centred
            state = inner.feed(frame)
            overlay = encode_jpeg(draw_overlay(frame, state), self.net.overlay_quality, self.net.overlay_width)
        except (cv2.error, ValueError) as exc:  # overlay is a nicety; guidance still goes on
            log.debug("overlay not drawn: %s: %s", type(exc).__name__, exc)
        direction = getattr(res, "direction", None)
        if direction is not None:
            d = np.asarray(direction, float).reshape(-1)
            direction = tuple(float(v) for v in d[:2]) if d.size >= 2 and np.all(np.isfinite(d[:2])) else None
        rot = getattr(res, "rotation_deg", None)
        conf = getattr(res, "confidence", None)
        rot = float(rot) if rot is not None and np.isfinite(rot) else None
        conf = float(conf) if conf is not None and np.isfinite(conf) else None
        if overlay is not None and len(overlay) > MAX_OVERLAY_BYTES:
            overlay = None
        self._put_answer(
            req,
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
                timestamp=time.time(),
            ),
        )
        return centred


def _look_fits(msg: LookRequest, ids: list[str]) -> None:
    if [msg.requester, msg.request_id] != ids:
        raise ProtocolError("look request does not match its key")


def _setup_fits(msg: GuidanceSetup, ids: list[str]) -> None:
    if [msg.request_id, msg.builder] != ids:
        raise ProtocolError("guidance setup does not match its key")


def _cancel_fits(msg: Cancelled, ids: list[str]) -> None:
    if msg.request_id != ids[0]:
        raise ProtocolError("cancel does not match its key")


def _remember(d: OrderedDict[str, str], key: str, bound: int, value: str) -> None:
    """Add ``key`` -> ``value`` to an ordered map holding at most ``bound`` (oldest dropped)."""
    d[key] = value
    d.move_to_end(key)
    while len(d) > bound:
        d.popitem(last=False)


def lower_thread_priority(nice: int) -> None:
    """Add ``nice`` to the calling thread's niceness (Linux: a thread is a task of its own; raising
    niceness needs no privilege). Where that is not possible, the thread runs as the process."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), os.getpriority(os.PRIO_PROCESS, 0) + nice)
    except (OSError, AttributeError) as exc:  # not Linux, or not allowed
        log.debug("guidance thread priority unchanged: %s", exc)


class _PhotosFirst:
    """A StoreView whose reads first wait (bounded) while the replica ingests.

    The guidance thread and the ingest thread share one GIL: a session computing beside a burst
    made the replica store it at a third to a half of its rate, though no lock is shared (each
    time ingest leaves the GIL for numpy or SQLite it waits up to the switch interval to get it
    back). Guidance reads the store often during setup and steps; at each read it gives way to
    a busy ingest, up to ``per_read_s`` per read and ``budget_s`` per look. What it reads is
    unchanged (the same view), only when.
    """

    def __init__(self, view: StoreView, replica: Replica, per_read_s: float, budget_s: float) -> None:
        self._view, self._replica = view, replica
        self._per_read_s, self._left_s = per_read_s, budget_s

    def _give_way(self) -> None:
        if self._left_s <= 0:
            return
        t0 = time.monotonic()
        self._replica.wait_idle(min(self._per_read_s, self._left_s))
        self._left_s -= time.monotonic() - t0

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._view, name)
        if not callable(attr):
            return attr

        def read(*args: Any, **kwargs: Any) -> Any:
            self._give_way()
            return attr(*args, **kwargs)

        return read


class _ReportingSession:
    """Wraps a GuidanceSession: every step it takes is streamed to the requester as a GuidanceUpdate.
    The session's first step (taken by its constructor) is streamed as step 0."""

    def __init__(self, responder: Responder, req: LookRequest, inner: GuidanceSession, frame: np.ndarray) -> None:
        self.responder, self.req, self.inner = responder, req, inner
        self.step = 0
        self.last_centred = responder.send_update(req, inner.step_result, frame, 0, inner)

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
        self.responder.check(self.req)
        return self.inner.feed(frame)

    def capture(self, frame: np.ndarray) -> Any:
        self.responder.check(self.req)
        res = self.inner.capture(frame)
        self.step += 1
        self.last_centred = self.responder.send_update(self.req, res, frame, self.step, self.inner)
        return res
