"""One phone as a member of the session, speaking through the gateway's Peer.

PhoneMember: the phone's own id (``<gateway>-phone-<hex>``), its liveliness token (present to the
others), its photos (features computed here, published as that member's, served from its own
queryables like any peer's), its PeerInfo (answered and re-put as a heartbeat).

PhoneGuidance: the guidance of one look request on that phone's camera: the phone streams frames,
each one answered with the overlay (peer.web.overlay primitives). The first frame starts a
GuidanceSession on the gateway's store view; later frames go through the session's live tracker
(``feed``) and every ``capture_every_s`` (or as soon as the tracked final point is centred) one
becomes the next guidance step (``capture``), streamed to the requester as a GuidanceUpdate of
that member. Runs in a worker thread (CPU-bound), never on the event loop.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import numpy as np
import zenoh

from peer.config import GuidanceConfig, NetworkConfig
from peer.features import extract_features
from peer.guidance import GuidanceSession
from peer.live.overlay import OverlayState
from peer.net.node import Peer
from peer.net.photos import encode_jpeg, features_message
from peer.net.responder import ACCEPTED, Responder
from peer.web.config import WebConfig
from peer.web.overlay import primitives
from protocol import GuidanceDone, GuidanceUpdate, LookRequest, PeerInfo, PhotoPublished, keys

log = logging.getLogger("havealook.web")


def default_K(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """(3, 3) intrinsics px of a width x height frame with horizontal field of view hfov_deg and the
    principal point at the centre (a browser tells no focal length)."""
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


class PhoneMember:
    """A phone joined through the gateway: a session member of its own."""

    def __init__(self, peer: Peer, phone_id: str, config: WebConfig) -> None:
        self.peer = peer
        self.phone_id = keys.validate_id(phone_id, "phone id")
        self.config = config
        self.session = peer.session
        self._lock = threading.Lock()
        self._own: dict[str, tuple[bytes, bytes]] = {}  # photo id -> (sealed features, sealed photo)
        self._decls: list[Any] = []
        self._n = 0

    def open(self) -> None:
        w = self.peer.wire
        assert w is not None, "the gateway's peer is not open"
        s, me = self.session, self.phone_id
        self._decls.append(w.z.declare_queryable(keys.features_all(s, me), lambda q: w.reply(q, self._matching(q, 0))))
        self._decls.append(w.z.declare_queryable(keys.photos(s, me), lambda q: w.reply(q, self._matching(q, 1))))
        self._decls.append(
            w.z.declare_queryable(keys.info(s, me), lambda q: w.reply(q, [(keys.info(s, me), w.seal(self.info()))]))
        )
        self._decls.append(w.z.liveliness().declare_token(keys.peer_token(s, me)))
        log.info("phone %s joined session %s", me, s)

    def close(self) -> None:
        for d in self._decls:
            type(self.peer.wire).undeclare(d)
        self._decls.clear()
        log.info("phone %s left session %s", self.phone_id, self.session)

    def _matching(self, query: Any, which: int) -> list[tuple[str, bytes]]:
        with self._lock:
            own = list(self._own.items())
        keyfn = keys.features if which == 0 else keys.photo
        out = []
        for pid, sealed in own:
            key = keyfn(self.session, self.phone_id, pid)
            if query.key_expr.intersects(key):
                out.append((key, sealed[which]))
        return out

    def info(self) -> PeerInfo:
        with self._lock:
            ids = tuple(sorted(self._own))
        return PeerInfo(self.phone_id, name=f"phone via {self.peer.peer_id}", photos=len(ids), photo_ids=ids,
                        source="browser", can_answer=True, timestamp=time.time())

    def heartbeat(self) -> None:
        w = self.peer.wire
        if w is not None:
            try:
                w.put(keys.info(self.session, self.phone_id), self.info())
            except zenoh.ZError as exc:  # closing
                log.debug("phone heartbeat: %s", exc)

    def decline(self, req: LookRequest, outcome: str) -> None:
        """This member's final answer to ``req`` when the phone's user did not take it up."""
        w = self.peer.wire
        if w is None:
            return
        done = GuidanceDone(req.request_id, self.phone_id, outcome[:500], steps=0, centred=False, timestamp=time.time())
        try:
            w.put(keys.answer(self.session, req.request_id, self.phone_id), done)
        except zenoh.ZError as exc:  # closing
            log.debug("decline not sent: %s", exc)
        log.info("phone %s: look %s %s", self.phone_id, req.request_id, outcome)

    def snap(self, image: np.ndarray, jpeg: bytes | None = None) -> str:
        """Publish a (H, W, 3) uint8 BGR frame as this member's photo (features computed here, K from
        the default field of view); returns its global id."""
        w = self.peer.wire
        assert w is not None, "the gateway's peer is not open"
        with self._lock:
            self._n += 1
            pid = f"snap{self._n:04d}-{int(time.time() * 1000) % 10**8:08d}"
        h, wd = image.shape[:2]
        K = default_K(wd, h, self.config.default_hfov_deg)
        feats = extract_features(image, self.peer.feature_config)
        fmsg = features_message(self.phone_id, pid, feats, K, {"source": "browser"}, sign=(w.identity, self.session))
        data = jpeg if jpeg is not None else encode_jpeg(image, self.config.snap_jpeg_quality)
        pmsg = PhotoPublished(self.phone_id, pid, wd, h, data, K=fmsg.K, timestamp=fmsg.timestamp)
        sf, sp = w.seal(fmsg), w.seal(pmsg)
        with self._lock:
            self._own[pid] = (sf, sp)
        fkey, pkey = keys.features(self.session, self.phone_id, pid), keys.photo(self.session, self.phone_id, pid)
        self.peer.ingest_local(fkey, sf)
        if self.peer.jpeg_dir is not None:
            self.peer.ingest_local(pkey, sp, "photo")
        w.put(fkey, sealed=sf)
        w.put(pkey, sealed=sp)
        self.heartbeat()
        return keys.global_photo_id(self.phone_id, pid)


class PhoneGuidance:
    """Guidance of one accepted look request on one phone's stream of frames (see module doc)."""

    def __init__(
        self,
        member: PhoneMember,
        req: LookRequest,
        *,
        config: WebConfig,
        guidance: GuidanceConfig,
        net: NetworkConfig,
        cancelled: Any,
    ) -> None:
        self.member, self.req, self.config, self.guidance = member, req, config, guidance
        peer = member.peer
        assert peer.wire is not None
        # The Responder's answer helpers, speaking as this phone (its thread is never started).
        self._answers = Responder(peer.wire, peer.store_replica, None, peer_id=member.phone_id, guidance=guidance,
                                  net=net, closing=threading.Event())
        self._cancelled = cancelled  # request id -> bool
        self.session: GuidanceSession | None = None
        self.K: np.ndarray | None = None
        self.size: tuple[int, int] | None = None
        self.steps = 0
        self.outcome: str | None = None
        self.last_state: OverlayState | None = None
        self._last_capture = 0.0
        self.frames = 0
        self._step_lock = threading.Lock()  # guards _capturing (feed lane and capture lane)
        self._capturing = False

    def accept(self) -> None:
        self._answers._put_answer(
            self.req, GuidanceUpdate(self.req.request_id, self.member.phone_id, ACCEPTED, 0, timestamp=time.time())
        )

    def on_frame(self, frame: np.ndarray) -> tuple[dict[str, Any], bool]:
        """(overlay primitives for this frame (H, W, 3) uint8 BGR, whether this frame is due as the
        next guidance step: the caller then runs ``capture(frame)`` in its capture lane).

        While a capture runs, frames are answered with the last overlay ("capturing": true) without
        touching the session: overlays keep flowing while a step is computed."""
        h, w = frame.shape[:2]
        self.frames += 1
        if self.outcome is None and self._cancelled(self.req.request_id):
            self._finish("cancelled")
        if self.outcome is not None:
            return primitives(self.last_state, self.K, w, h, self.outcome), False
        with self._step_lock:
            if self._capturing:
                out = primitives(self.last_state, self.K, w, h, self.outcome)
                out["capturing"] = True
                return out, False
        due = False
        if self.session is None or self.size != (w, h):
            self.size = (w, h)
            self.K = default_K(w, h, self.config.default_hfov_deg)
            replica = self.member.peer.store_replica
            view = replica.read_view()
            if view is None or not replica.has(self.req.photo_id):
                self._finish(f"cannot help: photo {self.req.photo_id} is not in the gateway's store")
                return primitives(None, self.K, w, h, self.outcome), False
            self.session = GuidanceSession(view, frame, self.K, self.req.photo_id, target=self.req.target,
                                           config=self.guidance)
            self._last_capture = time.monotonic()
            self._answers.send_update(self.req, self.session.step_result, frame, 0, self.session)
            state = self.session.overlay_state()
        else:
            state = self.session.feed(frame)
            due = time.monotonic() - self._last_capture >= self.config.capture_every_s
            due = due or (state.centred and state.final)
        self.last_state = state
        if self.session.done and self.outcome is None:
            self._finish(str(self.session.outcome))
            due = False
        if due:
            with self._step_lock:
                self._capturing = True
        return primitives(state, self.K, w, h, self.outcome), due

    def capture(self, frame: np.ndarray) -> None:
        """The next guidance step from ``frame`` (after on_frame said it is due); streamed to the requester."""
        try:
            s = self.session
            if s is None or self.outcome is not None:
                return
            res = s.capture(frame)
            self.steps += 1
            self._last_capture = time.monotonic()
            self._answers.send_update(self.req, res, frame, self.steps, s)
            self.last_state = s.overlay_state()
            if s.done:
                self._finish(str(s.outcome))
            elif self.steps >= self.config.max_guidance_steps:
                self._finish("budget")
        finally:
            with self._step_lock:
                self._capturing = False

    def _finish(self, outcome: str) -> None:
        self.outcome = outcome
        s = self.session
        res = s.step_result if s is not None else None
        centred = bool(outcome == "success")
        self._answers._send_done(self.req, outcome, steps=self.steps, centred=centred,
                                 support=tuple(getattr(res, "support", ()) or ()))
        log.info("phone %s: look %s ended: %s after %d steps", self.member.phone_id, self.req.request_id, outcome,
                 self.steps)
