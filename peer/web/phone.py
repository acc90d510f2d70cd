"""One phone as a member of the session, speaking through the gateway's Peer.

PhoneMember: the phone's own id (``<gateway>-phone-<hex>``), its liveliness token (present to the
others), its photos (features computed here, published as that member's, served from its own
queryables like any peer's), its PeerInfo (answered and re-put as a heartbeat).

PhoneGuidance: the guidance of one look request on that phone's camera: the phone streams frames,
each one answered with the overlay (peer.web.overlay primitives) from the phone's preview tracker:
the last guidance step's overlay state moved into the frame by the homography from that step's
view (a few ms, in a frame worker). A guidance step (the first one sets a GuidanceSession up on
the gateway's store view; later ones ``capture``) is taken only when a frame shows one is needed
(``step_due``: tracking lost, the final point centred, an intermediate point to go on from, a
turn since the last step), on the gateway's shared StepScheduler (peer.web.steps: one pool for
every phone, the newest frame wins), and streamed to the requester as a GuidanceUpdate of that
member. Never on the event loop.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np
import zenoh

from peer.config import GuidanceConfig, NetworkConfig, TrackerConfig
from peer.features import extract_features
from peer.guidance import GuidanceSession
from peer.live.overlay import OverlayState, in_frame, state_in_frame
from peer.live.tracker import FrameTracker
from peer.net.node import Peer
from peer.net.photos import encode_jpeg, features_message
from peer.net.responder import ACCEPTED, Responder
from peer.web.config import WebConfig
from peer.web.focal import FocalEstimate, focal_from_rotations
from peer.web.frames import decode_grey_for, decode_jpeg
from peer.web.orientation import camera_to_earth, predicted_homography
from peer.web.overlay import primitives
from peer.web.steps import StepScheduler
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
        self.focal_per_width: float | None = None  # f / width refined from this phone's preview (PhoneGuidance)

    def open(self) -> None:
        w = self.peer.wire
        assert w is not None, "the gateway's peer is not open"
        s, me = self.session, self.phone_id
        self._decls.append(self._queryable(keys.features_all(s, me), lambda q: w.reply(q, self._matching(q, 0))))
        self._decls.append(self._queryable(keys.photos(s, me), lambda q: w.reply(q, self._matching(q, 1))))
        self._decls.append(
            self._queryable(keys.info(s, me), lambda q: w.reply(q, [(keys.info(s, me), w.seal(self.info()))]))
        )
        self._decls.append(w.z.liveliness().declare_token(keys.peer_token(s, me)))
        log.info("phone %s joined session %s", me, s)

    def _queryable(self, keyexpr: str, callback: Any) -> Any:
        """A queryable of this member whose callback sees verified queries only, as a Peer's
        (Wire.verify_query: a sealed, fresh, unseen Query of a member naming the key expression;
        anything else is dropped unanswered, counted and logged). Declared here, not with
        Wire.queryable, so that it is undeclared when the phone leaves, not kept until the gateway closes."""
        w = self.peer.wire
        assert w is not None, "the gateway's peer is not open"

        def guarded(query: Any) -> None:
            if w.verify_query(query):
                callback(query)

        return w.z.declare_queryable(keyexpr, guarded)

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

    def K_for(self, width: int, height: int) -> np.ndarray:
        """(3, 3) K of this phone's camera at width x height: the focal refined from its preview when
        there is one (same aspect: f scales with the width), else the default field of view."""
        if self.focal_per_width is not None:
            f = self.focal_per_width * width
            return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])
        return default_K(width, height, self.config.default_hfov_deg)

    def snap(self, image: np.ndarray, jpeg: bytes | None = None, K: np.ndarray | None = None) -> str:
        """Publish a (H, W, 3) uint8 BGR frame as this member's photo (features computed here; K given
        (an uploaded photo's EXIF), else ``K_for`` its size); returns its global id."""
        w = self.peer.wire
        assert w is not None, "the gateway's peer is not open"
        with self._lock:
            self._n += 1
            pid = f"snap{self._n:04d}-{int(time.time() * 1000) % 10**8:08d}"
        h, wd = image.shape[:2]
        K = self.K_for(wd, h) if K is None else np.asarray(K, float)
        feats = extract_features(image, self.peer.feature_config)
        fmsg = features_message(self.phone_id, pid, feats, K, {"source": "browser"}, sign=(w.identity, self.session))
        data = jpeg if jpeg is not None else encode_jpeg(image, self.config.snap_jpeg_quality)
        pmsg = PhotoPublished(self.phone_id, pid, wd, h, data, K=fmsg.K, timestamp=fmsg.timestamp)
        sf, sp = w.seal(fmsg), w.seal(pmsg)
        with self._lock:
            self._own[pid] = (sf, sp)
        fkey, pkey = keys.features(self.session, self.phone_id, pid), keys.photo(self.session, self.phone_id, pid)
        if self.peer.jpeg_dir is not None:  # the JPEG first: a listed id's thumbnail is then on disk
            self.peer.ingest_local(pkey, sp, "photo")
        self.peer.ingest_local(fkey, sf)
        w.put(fkey, sealed=sf)
        w.put(pkey, sealed=sp)
        self.heartbeat()
        return keys.global_photo_id(self.phone_id, pid)


class PhoneGuidance:
    """Guidance of one accepted look request on one phone's stream of frames (see module doc).

    Every frame is answered from the preview tracker: the last step's overlay state moved into the
    frame by the homography from that step's view (cheap, in a frame worker). A guidance step (the
    first one sets the GuidanceSession up) runs only when the frame says one is needed
    (``step_due``), on the gateway's shared StepScheduler; frames go on being answered meanwhile.
    Only the step worker touches the GuidanceSession; the frame worker only the preview tracker.
    """

    def __init__(
        self,
        member: PhoneMember,
        req: LookRequest,
        *,
        config: WebConfig,
        guidance: GuidanceConfig,
        net: NetworkConfig,
        cancelled: Any,
        steps: StepScheduler,
    ) -> None:
        self.member, self.req, self.config, self.guidance = member, req, config, guidance
        peer = member.peer
        assert peer.wire is not None
        # The Responder's answer helpers, speaking as this phone (its thread is never started).
        self._answers = Responder(peer.wire, peer.store_replica, None, peer_id=member.phone_id, guidance=guidance,
                                  net=net, closing=threading.Event())
        self._cancelled = cancelled  # request id -> bool
        self._steps = steps
        self._tracker_config = preview_tracker_config(config)
        self.session: GuidanceSession | None = None
        self.K: np.ndarray | None = None
        self.size: tuple[int, int] | None = None
        self.steps = 0  # guidance steps after the first (setup) one
        self.outcome: str | None = None
        self.last_state: OverlayState | None = None
        self.frames = 0
        self._lock = threading.Lock()  # guards the fields below (frame worker, step worker, loop)
        # last step: state, tracker, t, in view, its camera -> earth rotation from the phone's sensor (or None)
        self._ref: tuple[OverlayState, FrameTracker, float, bool, np.ndarray | None] | None = None
        self._last_H: np.ndarray | None = None  # preview homography last step's view -> latest frame
        self._focal_Hs: list[np.ndarray] = []  # one per step: the turn of the preview since the step before
        self.focal_estimate: FocalEstimate | None = None
        self._finished = False
        # the phone's rotation sensor (frames sent with DeviceOrientation, peer.web.orientation)
        self.orientation_frames = 0  # frames that came with the phone's rotation
        self.orientation_carried = 0  # frames the tracker lost, drawn with the rotation's homography instead
        self.orientation_ok = True  # False once the sensor disagreed with the image too often (then ignored)
        self._orient_disagree = 0  # consecutive frames where it disagreed

    @property
    def key(self) -> str:
        return f"{self.member.phone_id}/{self.req.request_id}"

    def accept(self) -> None:
        self._answers._put_answer(
            self.req, GuidanceUpdate(self.req.request_id, self.member.phone_id, ACCEPTED, 0, timestamp=time.time())
        )

    # --- frame worker ------------------------------------------------------------------------

    def on_jpeg(self, data: bytes, max_px: int, orientation: tuple[float, ...] | None = None) -> dict[str, Any]:
        """``on_frame`` of a JPEG frame (frame worker). While the preview tracker follows a step's view,
        the JPEG is decoded straight to the tracker's small grey frame (peer.web.frames.decode_grey_for:
        ~0.4x the full decode, no colour conversion, no downscale); a step due is given the JPEG, and
        the step worker decodes it in full. The first frame, a frame of another size (the phone turned)
        and frames after the end are decoded in full. BadFrame when the bytes are no usable JPEG.
        orientation: the phone's (alpha, beta, gamma, screen angle) degrees when the frame was taken
        (peer.web.orientation), or None."""
        with self._lock:
            ref = self._ref
        size = self.size
        if ref is not None and size is not None and self.outcome is None:
            grey = decode_grey_for(data, size, ref[1].work_size)
            if grey is not None:
                self.frames += 1
                if self._cancelled(self.req.request_id):
                    self._finish("cancelled")
                    return self._ended(*size)
                return self._follow(ref, grey, size, data, max_px, orientation)
        return self.on_frame(decode_jpeg(data, max_px), orientation)

    def on_frame(self, frame: np.ndarray, orientation: tuple[float, ...] | None = None) -> dict[str, Any]:
        """Overlay primitives (peer.web.overlay) for this frame (H, W, 3) uint8 BGR, with "stepping":
        whether a guidance step waits or runs for this phone. Asks for a step when one is due.
        orientation: as in ``on_jpeg``."""
        h, w = frame.shape[:2]
        self.frames += 1
        if self.outcome is None and self._cancelled(self.req.request_id):
            self._finish("cancelled")
        if self.outcome is not None:
            return self._ended(w, h)
        with self._lock:
            ref = self._ref
        if ref is None or self.size != (w, h):  # first frame, or the phone turned portrait/landscape
            if ref is not None:
                log.info("phone %s: frames now %dx%d, guidance starts again", self.member.phone_id, w, h)
            self._ask(frame, self._rotation(orientation))
            return dict(primitives(None, default_K(w, h, self.config.default_hfov_deg), w, h, None), stepping=True,
                        outcome=None, orientation=self._orientation_status(orientation))
        return self._follow(ref, frame, (w, h), frame, 0, orientation)

    def _ended(self, w: int, h: int) -> dict[str, Any]:
        outcome = self.outcome
        return dict(primitives(self.last_state, self.K, w, h, outcome), stepping=False, outcome=outcome)

    def _rotation(self, orientation: tuple[float, ...] | None) -> np.ndarray | None:
        """The camera -> earth rotation (3, 3) of a frame's orientation, None without one (or once
        the sensor is no longer trusted)."""
        if orientation is None:
            return None
        self.orientation_frames += 1
        return camera_to_earth(*orientation[:4]) if self.orientation_ok else None

    def _orientation_status(self, orientation: tuple[float, ...] | None) -> str | None:
        """What the overlay says about the phone's rotation: None (not sent), "used" or "ignored"."""
        return None if orientation is None else "used" if self.orientation_ok else "ignored"

    def _follow(self, ref: tuple[OverlayState, FrameTracker, float, bool, np.ndarray | None], view: np.ndarray,
                size: tuple[int, int], step_input: np.ndarray | bytes, max_px: int,
                orientation: tuple[float, ...] | None = None) -> dict[str, Any]:
        """The overlay of a frame the tracker follows: ``view`` is the full frame or its grey at the
        tracker's work size; ``step_input`` what a step due is given (the frame, or its JPEG bytes,
        decoded in full up to max_px by the step worker). With the phone's rotation for this frame
        and for the step's, the homography of the turn between them (K R K^-1) seeds the tracker,
        and carries the overlay while the tracker has lost the view (a step is still asked then)."""
        w, h = size
        state0, tracker, t_step, was_in_view, R_ref = ref
        Rwc = self._rotation(orientation)
        guess = None
        if Rwc is not None and R_ref is not None and self.K is not None:
            guess = predicted_homography(self.K, R_ref, Rwc)
        H = tracker.update(view, guess)
        if H is not None:
            with self._lock:
                if self._ref is ref:
                    self._last_H = H
        H_draw = H
        if guess is not None and H is not None:
            self._check_sensor(guess, H)
        elif guess is not None:
            H_draw = guess
            self.orientation_carried += 1
        state = state_in_frame(state0, H_draw, (w, h))
        self.last_state = state
        if self.step_due(state, H, time.monotonic() - t_step, was_in_view):
            # a waiting step of this phone takes this newer frame instead
            if isinstance(step_input, bytes):
                self._steps.request(self.key, (step_input, Rwc),
                                    lambda item: self._step(decode_jpeg(item[0], max_px), item[1]))
            else:
                self._ask(step_input, Rwc)
        # one read of the outcome for the drawing and the message: the step worker may end the
        # guidance meanwhile, and an overlay that ends it must show how (done), not the frame's state
        outcome = self.outcome
        return dict(primitives(state, self.K, w, h, outcome), stepping=self._steps.pending(self.key), outcome=outcome,
                    orientation=self._orientation_status(orientation))

    def _check_sensor(self, guess: np.ndarray, H: np.ndarray) -> None:
        """The rotation sensor against the image: a frame whose predicted turn differs from the
        tracked one by more than orientation_max_disagree_deg counts; orientation_distrust_after
        such frames in a row and the sensor is ignored for this guidance (one log line)."""
        c = self.config
        if turn_deg(np.linalg.inv(guess) @ H, self.K) <= c.orientation_max_disagree_deg:
            self._orient_disagree = 0
            return
        self._orient_disagree += 1
        if self._orient_disagree >= c.orientation_distrust_after and self.orientation_ok:
            self.orientation_ok = False
            log.info("phone %s: its rotation sensor disagrees with the camera (%d frames in a row): ignored",
                     self.member.phone_id, self._orient_disagree)

    def step_due(self, state: OverlayState, H: np.ndarray | None, age_s: float, was_in_view: bool) -> bool:
        """Whether this frame should become the next guidance step (WebConfig step_* fields): never
        before step_min_interval_s since the last step; then when tracking is lost, the final point
        is centred (only a step claims success), an intermediate point is capture_every_s old, or a
        final point came into view, the camera turned step_turn_deg, or it is step_max_age_s old."""
        c = self.config
        if age_s < c.step_min_interval_s:
            return False
        if H is None or state.point is None:
            return True
        if not state.final:
            return age_s >= c.capture_every_s
        if state.centred:
            return True
        w, h = self.size or (0, 0)
        if not was_in_view and not state.behind and in_frame(state.point, w, h):
            return True
        return age_s >= c.step_max_age_s or turn_deg(H, self.K) >= c.step_turn_deg

    def _ask(self, frame: np.ndarray, Rwc: np.ndarray | None = None) -> None:
        self._steps.request(self.key, (frame, Rwc), lambda item: self._step(*item))

    # --- step worker -------------------------------------------------------------------------

    def _step(self, frame: np.ndarray, Rwc: np.ndarray | None = None) -> None:
        """One guidance step from ``frame`` (the first sets the session up); streamed to the asker;
        the preview tracker then starts from this frame (Rwc: its camera -> earth rotation, or None)."""
        if self.outcome is None:
            self._take_step(frame, Rwc)

    def _take_step(self, frame: np.ndarray, Rwc: np.ndarray | None = None) -> None:
        h, w = frame.shape[:2]
        if self.session is None or self.size != (w, h):
            self.size = (w, h)
            self.K = self.member.K_for(w, h)  # refined by an earlier look of this phone, if any
            replica = self.member.peer.store_replica
            view = replica.read_view()
            if view is None or not replica.has(self.req.photo_id):
                self._finish(f"cannot help: photo {self.req.photo_id} is not in the gateway's store")
                return
            self.session = GuidanceSession(view, frame, self.K, self.req.photo_id, target=self.req.target,
                                           config=self.guidance)
            res = self.session.step_result
            self._answers.send_update(self.req, res, frame, 0, self.session)
        else:
            self._refine_focal(w, h)
            res = self.session.capture(frame, K=self.K)
            self.steps += 1
            self._answers.send_update(self.req, res, frame, self.steps, self.session)
        s = self.session
        state = s.overlay_state()
        in_view = state.point is not None and not state.behind and in_frame(state.point, w, h)
        # no K: free homographies, so that the focal length can be refined from them (focal_from_rotations)
        tracker = FrameTracker(frame, self._tracker_config)
        with self._lock:
            self._ref = (state, tracker, time.monotonic(), bool(in_view), Rwc)
            self._last_H = None
        self.last_state = state
        if s.done:
            self._finish(str(s.outcome))
        elif self.steps >= self.config.max_guidance_steps:
            self._finish("budget")

    def _refine_focal(self, w: int, h: int) -> None:
        """Step worker, before a step: the preview's homography since the last step joins the focal
        estimate (a turn of at least focal_min_turn_deg); with focal_min_homographies of them, a focal
        length within focal_range of the default becomes this guidance's K (and the phone's snaps')."""
        c = self.config
        with self._lock:
            H = self._last_H
        if H is None or self.K is None or turn_deg(H, self.K) < c.focal_min_turn_deg:
            return
        self._focal_Hs = (self._focal_Hs + [H])[-30:]
        if len(self._focal_Hs) < c.focal_min_homographies:
            return
        f0 = default_K(w, h, c.default_hfov_deg)[0, 0]
        est = focal_from_rotations(self._focal_Hs, w, h, f0)
        if est.f is None or not c.focal_range[0] <= est.f / f0 <= c.focal_range[1]:
            return
        self.focal_estimate = est
        self.K = np.array([[est.f, 0.0, w / 2.0], [0.0, est.f, h / 2.0], [0.0, 0.0, 1.0]])
        self.member.focal_per_width = est.f / w
        log.debug("phone %s: focal %.1f px from %d preview turns (default %.1f)", self.member.phone_id, est.f,
                  est.used, f0)

    def _finish(self, outcome: str) -> None:
        """End this guidance with ``outcome`` (once: later calls do nothing); the asker gets the answer."""
        with self._lock:
            if self._finished:
                return
            self._finished = True
        self.outcome = outcome
        self._steps.cancel(self.key)
        s = self.session
        res = s.step_result if s is not None else None
        centred = bool(outcome == "success")
        self._answers._send_done(self.req, outcome, steps=self.steps, centred=centred,
                                 support=tuple(getattr(res, "support", ()) or ()))
        log.info("phone %s: look %s ended: %s after %d steps", self.member.phone_id, self.req.request_id, outcome,
                 self.steps)


def preview_tracker_config(config: WebConfig) -> TrackerConfig:
    """The TrackerConfig of a phone's preview tracker (WebConfig preview_* fields; no self-calibration:
    its homographies stay free, for peer.web.focal)."""
    return replace(TrackerConfig(), work_width=config.preview_work_width, max_corners=config.preview_max_corners,
                   corner_min_distance=config.preview_min_distance, redetect_below=config.preview_redetect_below,
                   lk_window=config.preview_lk_window, self_calibrate=False)


def turn_deg(H: np.ndarray, K: np.ndarray | None) -> float:
    """Degrees of the rotation R = K^-1 H K (H (3, 3) between two frames of one camera centre)."""
    if K is None:
        return 0.0
    R = np.linalg.inv(K) @ np.asarray(H, float) @ K
    d = np.linalg.det(R)
    if not d > 0:
        return 180.0
    R = R / np.cbrt(d)
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))
