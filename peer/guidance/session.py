"""The guidance session: start from Bob's current frame and Alice's destination, feed preview
frames to move the answer with the live tracker, capture to take the next step.

    s = GuidanceSession(store, frame, K, destination, target=None)
    s.step_result            # StepResult of the current captured view
    s.feed(frame)            # OverlayState in that preview frame (tracked homography)
    s.capture(frame)         # the next StepResult, from the newly captured view
    s.done, s.outcome        # "success" once the target itself is centred in a captured view

The session ends with success when a captured view has the transferred target in its centre
region and that is confirmed by evidence of its own (peer.guidance.confirm: the view matched to
I_d around the target, or the lines of photos that each found the target from I_d); with
"unconfirmed" when the target is there by the transfer but no evidence confirms it (the session
does not claim success); with a failure reason when a step fails, and with "too many steps" after
``config.max_steps`` captures (it never loops forever). When the evidence finds the target
elsewhere in the view, that location is the step's answer and Bob is led there (at most
``config.confirm_max_reaims`` times); so it is when the evidence locates it inside the region but too
near its border to confirm (``confirm_reaim_border``). A confirmed claim's answer is the evidence's
location of the target (``confirm_report_located``).

At setup the target is located in I_d's best-overlapping photos and carried on from them (at most
``target_propagate_photos``; through the rest of the store when fewer than ``target_sparse_below``
hold it). A captured view with no final answer overlaps photos taken near
Bob, which that set may miss: the target is then carried on to them too (``_carry_on``, at most
``carry_on_photos`` per step and ``carry_on_max_hops`` from I_d's photos) and the step is taken
again.

Parts: the session owns one SessionPhotos (peer.guidance.photos: the store, read only through
its query methods, cached), the TargetCarrier (peer.guidance.target) and the StepPlanner
(peer.guidance.planner), which it constructs once setup has located the target.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from functools import partial

import numpy as np

from peer.config import GuidanceConfig
from peer.features import extract_features
from peer.geometry.fundamental import epipolar_lines
from peer.geometry.homography import transform_lines, transform_points_h
from peer.geometry.rotation import axis_angle_to_center
from peer.guidance.confirm import CONFIRMED, ELSEWHERE, Confirmation, confirm_claim
from peer.guidance.graph import photo_hops, spread_order, widest_paths, word_hops
from peer.guidance.link import index_features, match_groups
from peer.guidance.pair_check import PhotoPairCheck
from peer.guidance.photos import SessionPhotos
from peer.guidance.planner import StepPlanner, StepResult
from peer.guidance.shared_setup import SessionSetup, install_setup
from peer.guidance.target import TargetCarrier, carry_targets
from peer.live.overlay import OverlayState, in_centre_region, state_in_frame, with_frame_status
from peer.live.tracker import FrameTracker
from sofa_store.features import Features

log = logging.getLogger(__name__)

TOO_MANY_STEPS = "too many steps"
UNCONFIRMED = "unconfirmed"  # the target looked centred by the transfer, but no evidence confirmed it

_DEFAULT = GuidanceConfig()


def target_ranks(store, dest: Features, dw: np.ndarray, t: np.ndarray, dest_id: str | None,
                 located: dict[str, tuple[np.ndarray, float]],
                 n_photos: int = _DEFAULT.target_rank_photos) -> tuple[float, float] | None:
    """(x rank, y rank) in [0, 1] of the target in SOFA: the median rank of the 10 words nearest
    it (t (2,) px) in I_d (``dest_id`` in the store, or its features ``dest`` and words ``dw``).
    When I_d holds no ranked word (a photo that shares no word with the crowd: park2 pairs 1
    and 6), the words nearest the target in the photos where it was located instead, the most
    reliable first (``located``: photo id -> (target pixel (2,), weight); ``n_photos`` of them):
    without ranks there is no rank box and no intermediate view at all. Reads the store's
    ``words_near`` and ``rank_of``."""
    try:
        if dest_id is not None:
            words = store.words_near(dest_id, t, k=10)
        else:
            ok = np.flatnonzero(dw >= 0)
            d = np.linalg.norm(dest.keypoints[ok] - t, axis=1)
            words = dw[ok[np.argsort(d)[:10]]]
        rx, ry = store.rank_of(words)
        fin = np.isfinite(rx) & np.isfinite(ry)
        if not fin.any():
            best = sorted(located, key=lambda p: (-located[p][1], p))[:n_photos]
            words = np.concatenate([store.words_near(p, located[p][0], k=10) for p in best]
                                   or [np.zeros(0, np.int64)])
            rx, ry = store.rank_of(words)
    except (KeyError, ValueError) as exc:  # a photo the store no longer holds: no ranks
        log.warning("no SOFA ranks for the target: %r", exc)
        return None
    fin = np.isfinite(rx) & np.isfinite(ry)
    if not fin.any():
        return None
    return float(np.median(rx[fin])), float(np.median(ry[fin]))


class GuidanceSession:
    """One guidance from a first captured view to the destination's target (see module doc)."""

    def __init__(self, store, frame: np.ndarray | None, K: np.ndarray | None, destination: np.ndarray | str,
                 target: tuple[float, float] | np.ndarray | None = None,
                 config: GuidanceConfig = _DEFAULT, setup: SessionSetup | None = None,
                 pairs: dict | None = None) -> None:
        # frame None: set up only (the first capture takes step 0); setup: the setup another peer
        # computed for this look, installed instead of computed (peer.guidance.shared_setup; it
        # raises SetupRejected when it does not fit this store); pairs: the photo-photo F cache of
        # earlier sessions on this same store and config (a pure memo: the same answers, sooner)
        self.store = store
        self._setup = setup
        self.config = config
        self.K = None if K is None else np.asarray(K, float)
        if self.K is not None and self.K.shape != (3, 3):
            raise ValueError(f"K must be (3, 3), got {self.K.shape}")
        t0 = time.perf_counter()
        dest_id: str | None = None
        if isinstance(destination, str):
            if destination not in store.photo_ids():
                raise ValueError(f"destination photo {destination!r} is not in the store")
            dest_id = destination
            dest = store.features(destination)
        else:
            dest = extract_features(np.asarray(destination))
        if target is None:
            tgt = np.array([dest.width / 2.0, dest.height / 2.0])
        else:
            tgt = np.asarray(target, float).reshape(2)
            if not np.all(np.isfinite(tgt)):
                raise ValueError(f"target must be a finite pixel, got {target}")
        self.destination_id = dest_id
        self.target = tgt
        self._dest = dest  # I_d's features: the final view is matched to them before a success claim
        self.reaims = 0  # times the confirmation found the target off the centre and led Bob there
        self._photos = SessionPhotos(store, config)
        if pairs is not None:
            self._photos._photo_pairs = pairs
        dw = self._photos.quantize(dest)
        self._carrier, carried_on = self._locate_target(dest, dw, tgt, dest_id)
        self.setup_photos = len(self._carrier.tried)  # photos the target was tried in at setup
        points = self._carrier.points()
        hops = None
        if config.graph_min_shared > 0 and points:
            gids, S = self._photos.shared_graph()
            every = {p: self._photos.words_of(p) for p in store.photo_ids()}
            hops = word_hops(every, photo_hops(gids, S, points, config.graph_min_shared))
        self.planner = StepPlanner(
            store, points, target_ranks(store, dest, dw, tgt, dest_id, points, config.target_rank_photos), config,
            dest=None if dest_id else (dest, tgt), photos=self._photos, word_hops=hops, carried_on=carried_on)
        self.setup_s = time.perf_counter() - t0
        self.steps: list[StepResult] = []
        self.outcome: str | None = None
        self._tracker: FrameTracker | None = None
        self._frame: np.ndarray | None = None
        if frame is not None:
            self.capture(frame, K=self.K)

    def _locate_target(self, dest: Features, dw: np.ndarray, tgt: np.ndarray,
                       dest_id: str | None) -> tuple[TargetCarrier, list[str]]:
        """The target located in the store photos at setup: (the carrier holding it, the photos it
        reached only by the sparse carry-on, which are not chained to)."""
        config = self.config
        order = self._photos.overlap_order(dw)
        # every photo may hold the target (those sharing no word with I_d get it carried photo to
        # photo): first I_d's best-overlapping photos, matched to it directly (locate_targets), then
        # the others as they grow from those along shared words
        gids, S = self._photos.shared_graph()
        head = ([dest_id] if dest_id is not None else []) + [p for p, c in order if c > 0 and p != dest_id]
        head = head[: config.target_max_photos]
        grown = spread_order(gids, S, {p: float(len(head) - i) for i, p in enumerate(head)},
                             config.target_propagate_photos)
        ids = head + [p for p in grown if p not in head][: max(0, config.target_propagate_photos - len(head))]
        photos = {p: self._photos.features(p) for p in ids}  # grows as the target is carried on
        where = {p: i for i, p in enumerate(gids)}

        def affinity(a: str, b: str) -> float:  # photos sharing more SOFA words see more alike
            i, j = where.get(a), where.get(b)  # a photo that came after setup: no words known here
            return 0.0 if i is None or j is None else float(S[i, j])

        check = None
        if config.target_check_px > 0:
            pair = partial(self._photos.photo_pair, min_inliers=config.target_min_f_inliers)
            check = PhotoPairCheck(pair, photos, config.target_check_px)
        if self._setup is not None:  # located once by another peer for this look: installed, not computed
            return install_setup(self._setup, photos, ids, self._photos.features, config, affinity, check, tgt,
                                 set(gids))
        carrier = carry_targets(dest, tgt, photos, ids, dest_photo_id=dest_id, config=config,
                                affinity=affinity, word_pairs=self._word_pairs(dest, dw, tgt), check=check)
        carried_on: list[str] = []
        if 0 < len(carrier.sources()) < config.target_sparse_below:
            # too few photos hold it: on to the rest of the store (a slower setup, only when needed).
            # The photos near Bob's seat are often among those only far-out hops reach (park3 pair 9)
            grow = spread_order(gids, S, {p: 1.0 for p in carrier.located}, config.target_sparse_photos)
            carried_on = self._carry_to(carrier, [p for p in grow if p not in carrier.tried])
        return carrier, carried_on

    @property
    def step_result(self) -> StepResult:
        return self.steps[-1]

    @property
    def done(self) -> bool:
        return self.outcome is not None

    def _word_pairs(self, dest: Features, dw: np.ndarray, t: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Photo id -> (pixels in I_d (M, 2), pixels in the photo (M, 2)) of the words seen near the
        target (the store's ``photos_with_word``)."""
        ok = np.flatnonzero(dw >= 0)
        if not len(ok):
            return {}
        radius = self.config.target_radius * float(np.hypot(dest.width, dest.height))
        d = np.linalg.norm(dest.keypoints[ok] - t, axis=1)
        near = ok[d <= radius]
        pairs: dict[str, tuple[list, list]] = {}
        for i in near:
            try:
                obs = self.store.photos_with_word(int(dw[i]))
            except (KeyError, ValueError) as exc:  # a store-like without that word: no word pairs
                log.warning("no observations of word %d: %r", int(dw[i]), exc)
                return {}
            for pid, _f, xy in obs:
                a, b = pairs.setdefault(pid, ([], []))
                a.append(dest.keypoints[i])
                b.append(xy)
        return {p: (np.asarray(a, float), np.asarray(b, float)) for p, (a, b) in pairs.items()}

    def capture(self, frame: np.ndarray, K: np.ndarray | None = None) -> StepResult:
        """Take the next guidance step from a newly captured view (H, W[, 3]) uint8."""
        if self.done:
            return self.steps[-1]
        frame = np.asarray(frame)
        K = self.K if K is None else np.asarray(K, float)
        t0 = time.perf_counter()
        carried = self._carried(frame, K) if self.config.carry_final else None
        view = extract_features(frame)
        res = self.planner.step(view, K)
        if not res.final and res.point is not None and self._carry_on():
            again = self.planner.step(view, K)  # the photos this view overlaps may now hold the target
            if again.final:  # they serve final answers; the way on stays as it was
                res = again
        if carried is not None and not res.final:
            # the new view gave no precise transfer of the target (parallel or too few lines, or no
            # overlap at all), but the previous view's precise one, moved into this view by the
            # tracker's homography (paper 3.4, as on the live preview), still holds: keep it
            res = replace(carried, extra=dict(res.extra, carried=True, carried_from=res.status))
        res.extra["step_s"] = time.perf_counter() - t0
        res.extra["step"] = len(self.steps)
        if not self.steps:
            res.extra.update(setup_s=self.setup_s, setup_photos=self.setup_photos)
        self.steps.append(res)
        h, w = frame.shape[:2]
        if res.point is None:
            self.outcome = res.status
        elif res.final and not res.behind and in_centre_region(res.point, w, h):  # a point behind is never centred
            res = self._claim(view, res)
            self.steps[-1] = res
        if self.outcome is None and len(self.steps) > self.config.max_steps:
            self.outcome = TOO_MANY_STEPS
        if self.outcome is not None:
            res.extra["outcome"] = self.outcome
        self._frame = frame
        self._tracker = None
        return res

    def _claim(self, view: Features, res: StepResult) -> StepResult:
        """A final answer in the centre region: success when confirmed (peer.guidance.confirm);
        the located target as the step's answer when the evidence finds it elsewhere in the view
        (Bob turns there; at most ``confirm_max_reaims`` times); otherwise the outcome
        ``unconfirmed``, no success claimed. Returns the step's result (diagnostics in extra)."""
        if not self.config.confirm:
            self.outcome = "success"
            return res
        c = self.confirm(view, res)
        extra = dict(res.extra, confirm=c.to_json())
        if c.verdict == CONFIRMED:
            self.outcome = "success"
            if c.point is None or not self.config.confirm_report_located:
                return replace(res, extra=extra)
            # the answer is where the evidence located the target (matched to I_d around it), not
            # the transfer's point: the transfer is the less precise of the two (fountain-p11)
            return _moved(res, c.point, c.sigma_px, view, self.K, dict(extra, transfer_point=_xy(res.point)))
        located = c.point is not None and (c.verdict == ELSEWHERE or self.config.confirm_reaim_border)
        if located and self.reaims < self.config.confirm_max_reaims:
            # found off the centre region, or inside it but too near its border to confirm: Bob is
            # led to where the evidence located it, and the next view centres it
            self.reaims += 1
            return _moved(res, c.point, c.sigma_px, view, self.K, dict(extra, reaim=self.reaims))
        self.outcome = UNCONFIRMED
        return replace(res, status=UNCONFIRMED, extra=dict(extra, outcome=UNCONFIRMED))

    def confirm(self, view: Features, res: StepResult) -> Confirmation:
        """The evidence on final answer ``res`` of captured ``view`` (peer.guidance.confirm)."""
        links = self.planner.last_links
        pts = self._carrier.points()
        lines = {p: epipolar_lines(links[p].F, np.asarray(pts[p][0], float)[None])[0]
                 for p in res.support if p in links and p in pts}
        hops = {p: h for p, (_loc, h) in self._carrier.located.items()}
        dest = index_features(self._dest, self._photos.coarse())
        # photos to locate it through when the view has no F with I_d: the supporting set first,
        # then the other linked photos, each by its overlap with the view (F inliers)
        order = sorted(links, key=lambda p: (p not in res.support, -links[p].n_inliers, p))
        via = {p: (self._photos.features(p), links[p]) for p in order[: self.config.confirm_via_photos]}
        return confirm_claim(view, dest, self.target, lines_by_photo=lines, hops=hops, config=self.config,
                             groups=match_groups(dest, view, self.config), via=via)

    def _carry_on(self) -> list[str]:
        """Carry the target on to the store photos the last step linked that do not hold it yet,
        each along the path of best-overlapping photos from those holding it (graph.widest_paths);
        up to ``carry_on_photos`` new photos per step. At setup only the photos nearest I_d in
        the overlap graph get the target; near the target, Bob's view overlaps photos taken from
        his own seat, far from I_d's (park1 pair 8: 8 such photos see the target, none held
        it). Returns the linked photos that now hold it."""
        n = self.config.carry_on_photos
        if n <= 0 or self._carrier.check is None:
            return []
        c = self._carrier
        want = [p for p in sorted(self.planner.last_links) if p not in c.tried]
        if not want:
            return []
        gids, S = self.planner.shared_graph()
        paths = widest_paths(gids, S, c.sources(), want)
        new: list[str] = []
        for w in want:
            for p in paths.get(w, [w]):
                if p not in c.tried and p not in new and len(new) < n:
                    new.append(p)
        got = self._carry_to(c, new, max_hops=self.config.carry_on_max_hops)
        if got:
            self.planner.retarget(c.points(), carried_on=got)
        return [p for p in got if p in self.planner.last_links]

    def _carry_to(self, carrier: TargetCarrier, ids: list[str], max_hops: int | None = None) -> list[str]:
        """Carry the target on to the store photos ``ids`` (TargetCarrier.extend) after setup's first
        pass; returns those now holding it. They are not to be chained to (planner.carried_on):
        photos reached this late lie near Bob's seat, where rotations that ignore translation err most."""
        for p in ids:
            if p not in carrier.photos:  # the same dict the epipolar check looks photos up in
                carrier.photos[p] = self._photos.features(p)
        return carrier.extend(ids, max_hops=max_hops)

    def _carried(self, frame: np.ndarray, K: np.ndarray | None) -> StepResult | None:
        """The previous captured view's final answer moved into this newly captured frame by the
        tracker's homography (None when there is none, it was not final, is behind, lay outside
        the view it was computed in without being precise to max_final_sigma of the width, or tracking
        is lost)."""
        if not self.steps or self._frame is None:
            return None
        prev = self.steps[-1]
        if not prev.final or prev.behind or prev.point is None:
            return None
        if not (prev.in_view or prev.sigma_px <= self.config.max_final_sigma * self._frame.shape[1]):
            # a final answer outside the view may be only as precise as a share of its distance
            # (GuidanceConfig.max_final_sigma_rel): good for the way to turn, not for centring it
            # without a new transfer (park3 pair 0: 127 px std from 2100 px away, centred 0.55 W off)
            return None
        H = self._track(frame)
        if H is None:
            return None
        q = transform_points_h(H, np.asarray(prev.point, float)[None])[0]
        if not q[2] > 1e-9:  # turned past it: no longer in front
            return None
        p = q[:2] / q[2]
        h, w = np.asarray(frame).shape[:2]
        v = p - np.array([w / 2.0, h / 2.0])
        n = float(np.linalg.norm(v))
        rot = None
        if K is not None:
            rot = float(axis_angle_to_center(np.asarray(K, float), p, np.array([w / 2.0, h / 2.0]))[1])
        return replace(prev, point=p, in_view=bool(0 <= p[0] < w and 0 <= p[1] < h),
                       inlier_lines=transform_lines(H, prev.inlier_lines),
                       outlier_lines=transform_lines(H, prev.outlier_lines),
                       direction=v / n if n > 1e-9 else np.zeros(2), rotation_deg=rot, extra={})

    def overlay_state(self) -> OverlayState:
        """OverlayState of the last captured view (``unconfirmed`` once the session ended so)."""
        r = self.steps[-1]
        st = OverlayState(point=r.point, inlier_lines=r.inlier_lines, outlier_lines=r.outlier_lines,
                          step=len(self.steps) - 1, final=r.final, behind=bool(r.behind),
                          unconfirmed=self.outcome == UNCONFIRMED)
        h, w = self._frame.shape[:2]
        return with_frame_status(st, w, h)

    def feed(self, frame: np.ndarray) -> OverlayState:
        """The overlay state moved into preview frame ``frame`` by the live tracker's homography."""
        state = self.overlay_state()
        H = self._track(frame)
        h, w = np.asarray(frame).shape[:2]
        return state_in_frame(state, H, (w, h))

    def _track(self, frame: np.ndarray) -> np.ndarray | None:
        """Homography (3, 3) from the last captured view to ``frame`` by the session's live tracker
        (made on first use from that view), None when tracking is lost."""
        if self._tracker is None:
            self._tracker = FrameTracker(self._frame, K=self.K)
        return self._tracker.update(np.asarray(frame))


def _xy(p: np.ndarray | None) -> list[float] | None:
    return None if p is None else [round(float(v), 2) for v in np.asarray(p, float).reshape(-1)]


def _moved(res: StepResult, p: np.ndarray, sigma_px: float, view: Features, K: np.ndarray | None,
           extra: dict) -> StepResult:
    """``res`` with its point moved to p (2,) px of ``view`` (the target located directly there):
    in_view, direction and rotation recomputed; the supporting set's lines are kept for the drawing."""
    w, h = int(view.width), int(view.height)
    p = np.asarray(p, float).reshape(2)
    c = np.array([w / 2.0, h / 2.0])
    v = p - c
    n = float(np.linalg.norm(v))
    rot = None if K is None else float(axis_angle_to_center(np.asarray(K, float), p, c)[1])
    return replace(res, point=p, in_view=bool(0 <= p[0] < w and 0 <= p[1] < h), behind=False,
                   direction=v / n if n > 1e-9 else np.zeros(2), rotation_deg=rot,
                   sigma_px=float(sigma_px), extra=extra)
