"""One guidance step and the multi-step planner (paper 3.1, 3.2, 3.3.3).

From the current view: the photos that overlap it (shared SOFA words, then a reliable F), the
target transferred from its supporting set when one exists (status "ok", final), otherwise the
next intermediate point: B_c (words at the view's centre) and B_T (words at the target in I_d)
give ranks alpha, alpha' and gamma, gamma'; every ranked word between them on both axes is a
candidate, sorted by d(B) = |sx(B) - gamma| + |sy(B) - gamma'|, and the first with a supporting
set is transferred (status "intermediate"). A view that overlaps no stored photo is the failure
the paper names ("no overlapping photo"). The store is only read.

Departures from the paper in the choice of the intermediate point (each where the SOFA ranks were
measured wrong on the park scenes; the paper's rank box and d(B) stay the first choice):
- the way to turn from rotations chained over verified overlapping photos to a photo holding P_T
  (peer.guidance.chain, needs K) overrides the sign of gamma - alpha when they clearly disagree
  (``_chain_side``);
- when no word of the rank box is usable, any shared word on the chosen side (``_toward_side``):
  the sign of gamma - alpha is kept, its size is not trusted;
- when nothing at all is usable, the chain's own direction of P_T (``_chain_point``; with one
  linked photo holding P_T this is the paper's single-image support step of section 5).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np

from peer.config import GuidanceConfig
from peer.geometry.ept import Transfer, widest_crossing_deg
from peer.geometry.fundamental import TwoView, epipolar_lines, two_view
from peer.geometry.homography import map_point_by_inliers
from peer.geometry.rotation import axis_angle_to_center
from peer.guidance.chain import ChainDirection, RotationChains
from peer.guidance.graph import lookup
from peer.guidance.link import IndexedFeatures, index_features, indexed_view, link_view, match_groups
from peer.guidance.photos import SessionPhotos
from peer.guidance.support import SupportedPoint, transfer_supported
from peer.guidance.target import locate_in_photo
from sofa_store.features import Features

NO_OVERLAP = "no overlapping photo"
NO_SUPPORT = "no supporting set"


@dataclass(frozen=True)
class StepResult:
    """The answer of one guidance step, in the pixels of the view it was computed from."""

    status: str  # "ok" (the target), "intermediate" (a point towards it) or a failure reason
    point: np.ndarray | None  # (2,) px in the view, may lie outside it; None on failure
    in_view: bool  # the point lies inside the view
    final: bool  # the point is P_T itself (False: intermediate point, or failure)
    support: list[str]  # photo ids of the supporting set
    inlier_lines: np.ndarray  # (K, 3) epipolar lines of the supporting set, a x + b y + c = 0, unit normal
    outlier_lines: np.ndarray  # (K, 3) candidate lines rejected by the transfer
    direction: np.ndarray | None  # (2,) unit (dx, dy) from the view centre to the point, y down
    rotation_deg: float | None  # rotation that centres the point (paper 3.4), when K is known
    confidence: float  # 0..1, from the supporting set's size and the transfer's conditioning
    sigma_px: float = float("inf")  # std of the point along its worst direction, px
    conditioning: float = 0.0  # 0 (parallel lines) .. 1 (perpendicular)
    word: int | None = None  # the intermediate word B (None for the target)
    extra: dict = field(default_factory=dict)  # diagnostics (candidate counts, timings)
    behind: bool = False  # the point is behind the view (> 90 deg away): `point` is its mirror pixel

    def to_json(self) -> dict:
        def arr(a):
            return None if a is None else [float(v) for v in np.asarray(a).ravel()]

        return {
            "status": self.status,
            "point": arr(self.point),
            "in_view": bool(self.in_view),
            "final": bool(self.final),
            "support": list(self.support),
            "inlier_lines": np.asarray(self.inlier_lines, float).tolist(),
            "outlier_lines": np.asarray(self.outlier_lines, float).tolist(),
            "direction": arr(self.direction),
            "rotation_deg": None if self.rotation_deg is None else float(self.rotation_deg),
            "confidence": float(self.confidence),
            "sigma_px": float(self.sigma_px) if np.isfinite(self.sigma_px) else None,
            "conditioning": float(self.conditioning),
            "word": self.word,
            "behind": bool(self.behind),
            **{k: v for k, v in self.extra.items() if isinstance(v, int | float | str | list | bool | dict)},
        }


def failure(reason: str, extra: dict | None = None) -> StepResult:
    z = np.zeros((0, 3))
    return StepResult(reason, None, False, False, [], z, z, None, None, 0.0, extra=extra or {})


def _one_photo_point(links: Mapping[str, TwoView], target_points: Mapping[str, tuple[np.ndarray, float]],
                     size: tuple[int, int]) -> SupportedPoint | None:
    """No supporting set and no word to lead to, but a linked photo holds the target (entry-p10
    case_03: Bob's view at the end of the row overlaps one photo only, which had the target
    right): the target carried into the view by that link's homography, snapped onto its line
    (peer.geometry.homography.map_point_by_inliers); the best-linked such photo. An intermediate
    point, never final: it says which way to turn, and the next view overlaps more photos."""
    held = sorted((p for p in links if p in target_points), key=lambda p: (-links[p].n_inliers, p))
    for pid in held:
        tv, t = links[pid], np.asarray(target_points[pid][0], float)
        line = epipolar_lines(tv.F, t[None])[0]
        q = map_point_by_inliers(tv.pts_a, tv.pts_b, t, line=line)
        if q is None:
            continue
        tr = Transfer(q, np.ones(1, bool), np.zeros(1), 0.0, float("inf"), np.array([1.0, 0.0]), "one photo")
        return SupportedPoint(tr, [pid], line[None], np.zeros((0, 3)), [pid])
    return None


def _result(sp: SupportedPoint, view_size: tuple[int, int], K: np.ndarray | None, *, final: bool,
            word: int | None, config: GuidanceConfig, extra: dict) -> StepResult:
    w, h = view_size
    p = np.asarray(sp.point, float)
    behind = bool(sp.behind)
    # behind the view the pixel is the mirror image of the point: Bob must turn the other way
    v = (p - np.array([w / 2.0, h / 2.0])) * (-1.0 if behind else 1.0)
    n = float(np.linalg.norm(v))
    direction = v / n if n > 1e-9 else np.zeros(2)
    rot = None
    if K is not None:
        ph = np.r_[p, 1.0] * (-1.0 if behind else 1.0)  # homogeneous: the sign keeps "behind"
        rot = float(axis_angle_to_center(np.asarray(K, float), ph, np.array([w / 2.0, h / 2.0]))[1])
    t = sp.transfer
    conf = min(1.0, len(sp.support) / max(config.max_support, 1)) / (1.0 + t.sigma_px / (0.05 * w))
    return StepResult(
        status="ok" if final else "intermediate", point=p,
        in_view=bool(not behind and 0 <= p[0] < w and 0 <= p[1] < h), final=final, support=list(sp.support),
        inlier_lines=sp.inlier_lines, outlier_lines=sp.outlier_lines, direction=direction,
        rotation_deg=rot, confidence=float(conf), sigma_px=float(t.sigma_px),
        conditioning=float(t.conditioning), word=word, extra=dict(extra, side_vote=float(sp.side_vote)),
        behind=behind,
    )


_DEFAULT = GuidanceConfig()


class StepPlanner:
    """One session's guidance steps: reads the store (through ``photos``), holds what the steps
    learn about the target and keeps what one step leaves for the next.

    ``target_points``: photo id -> (pixel of P_T in that photo, weight), from peer.guidance.target.
    ``target_ranks``: (gamma, gamma') SOFA ranks of B_T, or None when I_d has no ranked word.
    ``dest``: features of I_d and the target pixel, to find the target directly in a view that
    sees it (the most precise observation once Bob looks at it); None when I_d is a store photo.
    ``photos``: the session's cached reads of the store (a new SessionPhotos when None).
    ``word_hops``: (word ids, hops) of the photo-overlap graph from the target's photos
    (peer.guidance.graph); None: intermediate words are chosen by the SOFA ranks alone (paper 3.3.3).
    ``carried_on``: photos given the target after setup's first pass (not chained to).
    """

    def __init__(self, store, target_points: Mapping[str, tuple[np.ndarray, float]],
                 target_ranks: tuple[float, float] | None, config: GuidanceConfig = _DEFAULT,
                 dest: tuple[Features, np.ndarray] | None = None, *, photos: SessionPhotos | None = None,
                 word_hops: tuple[np.ndarray, np.ndarray] | None = None, carried_on: Iterable[str] = ()) -> None:
        self.store = store
        self.config = config
        self.photos = SessionPhotos(store, config) if photos is None else photos
        self.target_points = dict(target_points)
        self.target_ranks = target_ranks
        self.dest = dest
        self.word_hops = word_hops
        self.carried_on: set[str] = set(carried_on)  # photos given the target during guidance (not chained to)
        self.last_links: dict[str, TwoView] = {}  # the photos the last step linked (photo -> view F)
        # (view, its F's by photo) of the last step, for a step taken again on the same view
        self._view_memo: tuple[Features, dict[str, TwoView | None]] | None = None
        self._chains: RotationChains | None = None  # built on first use
        self._step_chain: ChainDirection | None = None  # the chain's direction found in this step
        self._ranks_contradicted = False  # the chain has clearly contradicted the ranks in this session
        self._chain_turn: float | None = None  # the way to turn the chain last said (-1 / +1)

    def retarget(self, target_points: Mapping[str, tuple[np.ndarray, float]], carried_on: Iterable[str] = ()) -> None:
        """The target now lies in ``target_points`` (the carrier carried it on); ``carried_on``:
        the photos newly given it, which the rotation chains do not go to."""
        self.target_points = dict(target_points)
        self.carried_on.update(carried_on)

    # --- the store, as this session reads it (peer.guidance.photos) ---------------------------

    def features(self, pid: str) -> Features:
        return self.photos.features(pid)

    def words_of(self, pid: str) -> np.ndarray:
        return self.photos.words_of(pid)

    def _quantize(self, view: Features) -> np.ndarray:
        return self.photos.quantize(view)

    def overlap_order(self, view_words: np.ndarray) -> list[tuple[str, int]]:
        """Stored photos by the number of words they share with the view, best first."""
        return self.photos.overlap_order(view_words)

    def word_pairs(self, pid: str, view_words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(photo feature, view feature) of each shared word (SessionPhotos.word_pairs)."""
        return self.photos.word_pairs(pid, view_words)

    def shared_graph(self) -> tuple[list[str], np.ndarray]:
        """(store photo ids, shared SOFA word counts (P, P)) of the session, built once."""
        return self.photos.shared_graph()

    def photo_pair(self, a: str, b: str, min_inliers: int) -> TwoView | None:
        """The robust F between store photos a and b, cached (SessionPhotos.photo_pair)."""
        return self.photos.photo_pair(a, b, min_inliers)

    # --- one step -----------------------------------------------------------------------------

    def step(self, view: Features, K: np.ndarray | None = None) -> StepResult:
        cfg = self.config
        size = (int(view.width), int(view.height))
        vw = self._quantize(view)
        order = self.overlap_order(vw)
        have_words = any(s > 0 for _, s in order)
        # Photos to link: those holding the target first (most shared words first), then others.
        ranked = [pid for pid, s in order if s > 0 or not have_words]
        tgt = [p for p in ranked if p in self.target_points][: cfg.max_f_candidates]
        photos = {p: self.features(p) for p in ranked}
        wp = {p: self.word_pairs(p, vw) for p in ranked} if have_words else None
        cache: dict[str, TwoView | None] = {}
        # the F's of this view, kept for a step taken again on it (session._carry_on)
        last = self._view_memo
        memo = last[1] if last is not None and last[0] is view else {}
        self._view_memo = (view, memo)
        extra: dict = {}
        if cfg.early_final_sigma > 0:
            # photo by photo: stop once the target's lines already pin it down (~20 ms CPU per photo not linked)
            links = {}
            for i, pid in enumerate(tgt):
                links.update(link_view(view, photos, [pid], cfg, wp, cache, memo))
                if len(links) < max(cfg.min_final_support, cfg.min_support) or i + 1 == len(tgt):
                    continue
                sp0 = transfer_supported(links, self.target_points, size, cfg)
                if (sp0.point is not None and not sp0.behind and len(sp0.support) >= cfg.min_final_support
                        and sp0.transfer.sigma_px <= cfg.early_final_sigma * size[0]
                        and widest_crossing_deg(sp0.inlier_lines) >= cfg.early_final_pin_deg):
                    extra["early_stop"] = i + 1
                    break
        else:
            links = link_view(view, photos, tgt, cfg, wp, cache, memo)
        self.last_links = links  # the photos this step overlaps (filled in below as more are linked)
        extra.update(linked=len(links), shared_word_photos=sum(1 for _, s in order if s > 0))
        sp = transfer_supported(links, self.target_points, size, cfg)
        direct = self._direct(view)
        if direct is None:
            direct = self._direct_linked(view, links, photos)
        if direct is not None:
            extra["direct"] = True
        weak: SupportedPoint | None = None
        if sp.point is not None and len(sp.support) >= cfg.min_support:
            if direct is not None and not sp.behind and np.linalg.norm(direct - sp.point) < 0.1 * size[0]:
                sp = _replace_point(sp, direct)
                return _result(sp, size, K, final=True, word=None, config=cfg, extra=extra)
            if _well_determined(sp, size, cfg, angular=True) and not _split_side(sp, cfg):
                return _result(sp, size, K, final=True, word=None, config=cfg, extra=extra)
            # nearly parallel lines pin the target down across them only: along them it may be
            # far off (repeated arches). Lead Bob towards it as an intermediate point instead
            # (paper 3.2): from the next view the target is seen, and transferred, better.
            weak = sp
        if direct is not None:  # the target is seen in the view: no lines needed
            z = np.zeros((0, 3))
            t = Transfer(direct, np.zeros(0, bool), np.zeros(0), 1.0, 1.0, np.array([1.0, 0.0]), "ok")
            return _result(SupportedPoint(t, [], z, sp.inlier_lines, sp.candidates), size, K,
                           final=True, word=None, config=cfg, extra=extra)
        # Intermediate point: link the other overlapping photos as well.
        others = [p for p in ranked if p not in cache][: max(0, cfg.max_f_candidates * 2 - len(cache))]
        links.update(link_view(view, photos, others, cfg, wp, cache, memo))
        extra["linked"] = len(links)
        if not links:
            return failure(NO_OVERLAP, extra)
        inter = self._intermediate(view, vw, links, size, K, extra, weak)
        more = [p for p in ranked if p not in cache][: max(0, cfg.max_link_photos - len(cache))]
        if inter is None and more:  # no candidate among the best-overlapping photos: link more of them
            links.update(link_view(view, photos, more, cfg, wp, cache, memo))
            extra["linked"] = len(links)
            inter = self._intermediate(view, vw, links, size, K, extra, weak)
        if inter is not None:
            return inter
        if weak is not None:  # nothing better: the weak transfer of the target, as an intermediate point
            return _result(weak, size, K, final=False, word=None, config=cfg, extra=dict(extra, weak=True))
        one = _one_photo_point(links, self.target_points, size) if cfg.one_photo_step else None
        if one is not None:  # one linked photo holds the target: the way to turn from it alone
            return _result(one, size, K, final=False, word=None, config=cfg, extra=dict(extra, one_photo=True))
        return failure(NO_SUPPORT, extra)

    def _direct(self, view: Features) -> np.ndarray | None:
        """The target found in the view itself from I_d (when the view sees its neighbourhood)."""
        if self.dest is None:
            return None
        df, t = self.dest
        cfg = self.config
        if not isinstance(df, IndexedFeatures):  # I_d with matching caches, once per session
            df = index_features(df, self.photos.coarse())
            self.dest = (df, t)
        view = indexed_view(view, df.coarse)  # shares the step's view caches with the linking
        pair = two_view(df.keypoints, df.descriptors_float(), view.keypoints, view.descriptors_float(),
                        ratio=cfg.ratio, threshold_px=cfg.f_threshold_px, min_inliers=cfg.min_f_inliers,
                        seed=cfg.seed, groups=match_groups(df, view, cfg))
        if pair is None:
            return None
        diag = float(np.hypot(df.width, df.height))
        loc = locate_in_photo(t, pair, min_local=cfg.view_min_local, max_radius_px=cfg.target_radius * diag,
                              seed=cfg.seed, k_near=cfg.target_k_near, affine_px=cfg.target_affine_px,
                              near_k=cfg.target_near_k,
                              near_px=cfg.target_near_share * float(np.hypot(view.width, view.height)))
        return None if loc is None else loc.point

    def chains(self) -> RotationChains:
        """The session's RotationChains (peer.guidance.chain) over the store photos, built once."""
        if self._chains is None:
            cfg = self.config
            ids, A = self.shared_graph()
            # the chains' photo-photo F's come from (and stay in) the session's photo cache
            pair = partial(self.photos.photo_pair, min_inliers=cfg.min_f_inliers)
            self._chains = RotationChains(ids, A, pair, self.photos.photo_K, cfg.chain_min_shared,
                                          cfg.chain_max_verify, cfg.min_f_inliers)
        return self._chains

    def _direct_linked(self, view: Features, links: Mapping[str, TwoView],
                       photos: Mapping[str, Features]) -> np.ndarray | None:
        """The target found in the view from a linked photo where it is exact (I_d itself when it
        is a store photo, weight 1): the link's F inliers near the target carry it into the view
        (a local affine, or a consensus of single-match similarities when Bob sees it from 2-4x
        farther than I_d), snapped onto its epipolar line. No extra matching: the link exists."""
        cfg = self.config
        exact = sorted((p for p, (_xy, w) in self.target_points.items() if w >= 0.999 and p in links),
                       key=lambda p: -links[p].n_inliers)
        for pid in exact:
            f = photos[pid]
            diag = float(np.hypot(f.width, f.height))
            sim = cfg.target_min_similar + 1 if cfg.target_min_similar > 0 else 0
            loc = locate_in_photo(np.asarray(self.target_points[pid][0], float), links[pid],
                                  min_local=cfg.view_min_local, max_radius_px=cfg.target_radius * diag,
                                  seed=cfg.seed, k_near=cfg.target_k_near, affine_px=cfg.target_affine_px,
                                  similar_tol=cfg.target_similar_tol,
                                  similar_min_tol_px=cfg.target_similar_min_tol_px,
                                  frames=(f, view), min_similar=sim, near_k=cfg.target_near_k,
                                  min_scale_gap=cfg.target_similar_scale_gap,
                                  near_px=cfg.target_near_share * float(np.hypot(view.width, view.height)))
            if loc is not None:
                return loc.point
        return None

    def _intermediate(self, view: Features, vw: np.ndarray, links: Mapping[str, TwoView],
                      size: tuple[int, int], K: np.ndarray | None, extra: dict,
                      weak: SupportedPoint | None = None) -> StepResult | None:
        """The next intermediate point (paper 3.2, 3.3.3): a word of the rank box between B_c and
        B_T, by d(B). Where none is usable: ``weak`` (an imprecise transfer of P_T itself) when it
        lies within a view width of the centre, in front; then the fallbacks that depart from the
        paper (a word on B_T's side, the chained rotations' direction)."""
        cfg = self.config
        if self.target_ranks is None:
            return None
        w, h = size
        ok = vw >= 0
        if not ok.any():
            return None
        rx, ry = self.store.rank_of(vw[ok])
        d = np.linalg.norm(view.keypoints[ok] - np.array([w / 2, h / 2]), axis=1)
        fin = np.isfinite(rx)
        if not fin.any():
            return None
        near = np.argsort(np.where(fin, d, np.inf))[: min(10, int(fin.sum()))]
        alpha, alpha_p = float(np.median(rx[near])), float(np.median(ry[near]))
        gamma, gamma_p = self.target_ranks
        words, sx, sy = self.store.ranks()
        # the box between B_c and B_T on both axes, widened by the ranks' noise: when both sit at
        # about the same height the y interval alone would be empty of words
        m = cfg.rank_margin
        lo_x, hi_x = sorted((alpha, gamma))
        lo_y, hi_y = sorted((alpha_p, gamma_p))
        sel = (sx >= lo_x - m) & (sx <= hi_x + m) & (sy >= lo_y - m) & (sy <= hi_y + m)
        cand = words[sel]
        dB = np.abs(sx[sel] - gamma) + np.abs(sy[sel] - gamma_p)
        cand = cand[np.argsort(dB, kind="stable")]
        # word -> observations in the linked photos, built once for this step
        obs: dict[int, dict[str, np.ndarray]] = {}
        for pid in links:
            pw = self.words_of(pid)
            kp = self.features(pid).keypoints
            for i in np.flatnonzero(pw >= 0):
                obs.setdefault(int(pw[i]), {})[pid] = kp[i].astype(np.float64)
        graph = False
        if self.word_hops is not None:
            h_c = lookup(self.word_hops, vw[ok][near])
            h_c = float(np.median(h_c[np.isfinite(h_c)])) if np.isfinite(h_c).any() else np.inf
            seen = np.array([b for b, o in obs.items() if len(o) >= cfg.min_support], np.int64)
            hb = lookup(self.word_hops, seen)
            closer = np.isfinite(hb) & (hb < h_c)
            extra.update(hop_centre=h_c if np.isfinite(h_c) else None)
            if np.isfinite(h_c) and closer.any():
                # the overlap graph knows which words lie closer to the target than the view's centre:
                # fewest hops first, then the paper's d(B) (no rank box and no rank side: on a circle
                # cut open they may point the long way round)
                graph = True
                seen, hb = seen[closer], hb[closer]
                rxs, rys = self.store.rank_of(seen)
                db = np.where(np.isfinite(rxs) & np.isfinite(rys), np.abs(rxs - gamma) + np.abs(rys - gamma_p), 2.0)
                cand = seen[np.lexsort((db, hb))]
        extra.update(ranks=[round(alpha, 3), round(alpha_p, 3), round(gamma, 3), round(gamma_p, 3)])
        tried = 0
        why = {"no_transfer": 0, "parallel": 0, "near": 0, "side": 0}  # rejected candidates, by reason
        extra.update(cand_box=int(len(cand)), cand_why=why, graph=graph)
        side = 0.0 if graph or abs(gamma - alpha) <= 0.05 else float(np.sign(gamma - alpha))
        chain = self._chain_side(links, K, side, extra)
        if chain is not None:  # the chained rotations contradict the ranks (or the ranks cannot tell)
            turn, yaw = chain
            # aim about as far as the chain says (it is coarse: never less than the "near" fifth of the view)
            goal = float(np.asarray(K, float)[0, 0] * np.tan(np.radians(min(abs(yaw), 80.0))))
            r = self._toward_side(links, obs, size, K, turn, alpha, dict(extra, chain_side=True), goal_px=goal)
            if r is not None:
                return r
            side = turn  # nothing that way among the shared words: the rank box, on the chain's side
        for b in cand:
            o = obs.get(int(b))
            if o is None or len(o) < cfg.min_support:
                continue
            tried += 1
            if tried > cfg.max_candidates:
                break
            sp, v, reason = self._candidate(links, o, size, side)
            if reason is not None:
                why[reason] += 1
                continue
            extra = dict(extra, candidates_tried=tried)
            return _result(sp, size, K, final=False, word=int(b), config=cfg, extra=extra)
        if weak is not None and not weak.behind and weak.point is not None:
            # Bob is near the target (B_c about B_T: the box is empty) and its own lines say where it
            # is, if loosely: a word "on B_T's side" would send him away from it (herz-jesus case 8,
            # park1 pair 8: centred on the target, sent 30 deg off, back, off again)
            if np.hypot(*(np.asarray(weak.point, float) - [w / 2, h / 2])) <= w:
                return _result(weak, size, K, final=False, word=None, config=cfg, extra=dict(extra, weak=True))
        if cfg.side_fallback:
            # no clear rank side: as a last resort the sign of even a small rank difference
            weak = side if side != 0.0 else float(np.sign(gamma - alpha)) if not graph else 0.0
            if weak != 0.0:
                r = self._toward_side(links, obs, size, K, weak, alpha, dict(extra, weak_side=side == 0.0))
                if r is not None:
                    return r
        return self._chain_point(links, size, K, extra)

    def _chain_point(self, links: Mapping[str, TwoView], size: tuple[int, int], K: np.ndarray | None,
                     extra: dict) -> StepResult | None:
        """Last resort when no shared word can be transferred usefully: the chain's direction of
        P_T itself (peer.guidance.chain) as the intermediate point. With one hop (a linked photo
        holds P_T, the paper's single-image support set, section 5) that point lies on the target's
        epipolar line from that photo (the line is drawn): Bob turns to bring it into the frame,
        and the next view links more of the target's photos. Coarse (translation ignored): only a
        way to go on, not an answer."""
        cd = self._step_chain
        if cd is None or K is None or cd.angle_deg < 5.0:
            return None
        ph = np.asarray(K, float) @ cd.direction
        if abs(ph[2]) < 1e-9:
            return None
        p = ph[:2] / ph[2]  # behind the view (d_z < 0): the mirror pixel
        w, h = size
        lines = np.zeros((0, 3))
        if len(cd.path) == 1 and cd.path[0] in self.target_points and cd.path[0] in links:
            lines = epipolar_lines(links[cd.path[0]].F, np.asarray(self.target_points[cd.path[0]][0])[None])
        dist = float(np.hypot(p[0] - w / 2.0, p[1] - h / 2.0))
        t = Transfer(p, np.ones(len(lines), bool), np.zeros(len(lines)), 0.0, 0.5 * dist, np.array([1.0, 0.0]), "ok")
        sp = SupportedPoint(t, list(cd.path[:1]), lines, np.zeros((0, 3)), list(cd.path[:1]),
                            behind=bool(cd.direction[2] <= 0))
        return _result(sp, size, K, final=False, word=None, config=self.config, extra=dict(extra, chain_point=True))

    def _candidate(self, links: Mapping[str, TwoView], o: Mapping[str, np.ndarray], size: tuple[int, int],
                   side: float) -> tuple[SupportedPoint | None, np.ndarray | None, str | None]:
        """Transfer one intermediate word from its observations ``o`` (photo id -> pixel (2,)) and
        check it: (supported point, its offset from the view centre (2,) px, mirrored when behind,
        rejection reason or None). ``side`` -1/+1: the point must lie to that side (0: any)."""
        cfg = self.config
        w, h = size
        sp = transfer_supported(links, {p: (xy, 1.0) for p, xy in o.items()}, size, cfg)
        if sp.point is None or len(sp.support) < cfg.min_support:
            return sp, None, "no_transfer"
        if not _well_determined(sp, size, cfg, sigma=cfg.inter_sigma, sigma_rel=cfg.inter_sigma_rel):
            return sp, None, "parallel"  # nearly parallel lines: the point could lie anywhere along them
        # progress: the point must lead Bob away from where he looks (a fifth of the view at least)
        # and, when the x ranks of B_c and B_T clearly differ, to the same side as B_T. Behind
        # the view the pixel is the point's mirror image: it is far away, the other way.
        v = (sp.point - np.array([w / 2, h / 2])) * (-1.0 if sp.behind else 1.0)
        if not sp.behind and np.hypot(v[0], v[1]) < 0.2 * w:
            return sp, v, "near"
        if side != 0.0 and np.sign(v[0]) != side:
            return sp, v, "side"
        return sp, v, None

    def _chain_side(self, links: Mapping[str, TwoView], K: np.ndarray | None, side: float,
                    extra: dict) -> tuple[float, float] | None:
        """(The way to turn, -1 left / +1 right, and the chain's yaw in degrees) by rotations chained
        to a photo holding the target (peer.guidance.chain; departs from paper 3.3.3), when it
        overrides the ranks' ``side``: the chain's yaw reaches ``cfg.chain_min_yaw`` degrees and the
        ranks say the other way, or the ranks cannot tell (then a third of it suffices; also once
        the chain has contradicted the ranks in this session). None: the ranks decide."""
        cfg = self.config
        self._step_chain = None
        if not cfg.chain_turn or K is None or not self.target_points:
            return None
        if len(self.store.photo_ids()) > cfg.chain_max_photos:  # the word graph is a dense (P, P) matrix
            return None
        # not to photos the target was carried on to during guidance (session._carry_on): those
        # are near Bob's seat, where rotations that ignore translation are the most wrong
        # (park1 pair 5: -11 deg against a true -43 deg, where the setup's photos gave -41 deg)
        chain_to = {p: v for p, v in self.target_points.items() if p not in self.carried_on}
        cd = self.chains().direction(links, np.asarray(K, float), chain_to)
        self._step_chain = cd  # for _chain_point in this step
        if cd is None:
            return None
        extra.update(chain_yaw=round(cd.yaw_deg, 1), chain_hops=len(cd.path))
        turn = float(np.sign(cd.yaw_deg))
        # once the chain has clearly contradicted the ranks in this session, B_T's rank is known to
        # be wrong: the chain decides from then on from a third of the yaw (the chain's yaw is coarse,
        # translation is ignored: 15 deg for a target 51 deg away beside the crowd on park1)
        contradicted = self._ranks_contradicted
        need = cfg.chain_min_yaw / 3.0 if side == 0.0 or contradicted else cfg.chain_min_yaw
        last = self._chain_turn
        if abs(cd.yaw_deg) < need and contradicted and last is not None and last != side:
            # the ranks are known wrong and a small yaw is within the chain's error (a target
            # photo near the target: large parallax): keep turning the way the chain last said
            return last, cd.yaw_deg
        if abs(cd.yaw_deg) < need or turn == side:
            return None
        if abs(cd.yaw_deg) >= cfg.chain_min_yaw and side != 0.0:
            self._ranks_contradicted = True
        self._chain_turn = turn
        return turn, cd.yaw_deg

    def _toward_side(self, links: Mapping[str, TwoView], obs: Mapping[int, Mapping[str, np.ndarray]],
                     size: tuple[int, int], K: np.ndarray | None, side: float, alpha: float,
                     extra: dict, goal_px: float | None = None) -> StepResult | None:
        """Fallback when no word of the rank box B_c..B_T can be transferred usefully (departs from
        paper 3.3.3, which then has no next view): the SIGN of gamma - alpha is kept (which way
        to turn), its size is not trusted. On park3 the x rank of a stage backdrop's B_T was 0.47
        while the words at the left edge of Bob's view, 27 deg nearer the target, ranked 0.1-0.2:
        the box held only words near the view's centre ("near"). Here every word the linked photos
        share is a candidate, most x-rank beyond B_c towards that side first; of the first
        ``cfg.side_candidates`` that pass the checks, the one leading farthest that way (its offset
        capped at ``cfg.side_max_offset`` view widths: a point far out is transferred less surely) is
        the intermediate point; with ``goal_px`` (how far that way the target is thought to be, px)
        the one whose offset is nearest to it. Points behind the view are not taken here (their
        transfers were the least reliable: a mirror pixel sends Bob far round)."""
        cfg = self.config
        w, _ = size
        many = np.array([b for b, o in obs.items() if len(o) >= cfg.min_support], np.int64)
        if not len(many):
            return None
        rx, _ = self.store.rank_of(many)
        ahead = side * (np.where(np.isfinite(rx), rx, alpha) - alpha)
        order = many[np.argsort(-ahead, kind="stable")]
        best: tuple[float, int, SupportedPoint] | None = None
        passed = tried = 0
        for b in order[: cfg.max_candidates * 2]:
            tried += 1
            sp, v, reason = self._candidate(links, obs[int(b)], size, side)
            if reason is not None:
                continue
            if sp.behind:
                continue
            passed += 1
            off = min(abs(float(v[0])), cfg.side_max_offset * w)
            score = off if goal_px is None else -abs(off - min(goal_px, cfg.side_max_offset * w))
            if best is None or score > best[0]:
                best = (score, int(b), sp)
            if passed >= cfg.side_candidates:
                break
        if best is None:
            # nothing leads a fifth of the view that way: a smaller step that way (a tenth at least)
            # rather than no next view
            for b in order[: cfg.max_candidates * 2]:
                sp, v, reason = self._candidate(links, obs[int(b)], size, side)
                if reason == "near" and np.sign(v[0]) == side and abs(float(v[0])) >= 0.1 * w:
                    if best is None or abs(float(v[0])) > best[0]:
                        best = (abs(float(v[0])), int(b), sp)
            extra = dict(extra, side_small=best is not None)
        extra = dict(extra, side_fallback=True, side_tried=tried, side_passed=passed)
        if best is None:
            return None
        return _result(best[2], size, K, final=False, word=best[1], config=cfg, extra=extra)


def _well_determined(sp: SupportedPoint, size: tuple[int, int], cfg: GuidanceConfig,
                     sigma: float | None = None, sigma_rel: float | None = None, angular: bool = False) -> bool:
    """Whether a transfer of the target is precise enough for a final answer: its std along the
    weakest direction (sigma_px) small against the view width, or, for a point far outside the
    view, against its distance from the centre (what matters there is the direction to turn;
    the views on the way refine it). Nearly parallel lines give a large sigma along them."""
    t = sp.transfer
    if t.point is None or not np.isfinite(t.sigma_px):
        return False
    w, h = size
    dist = float(np.hypot(t.point[0] - w / 2.0, t.point[1] - h / 2.0))
    sig = cfg.max_final_sigma if sigma is None else sigma
    rel = cfg.max_final_sigma_rel if sigma_rel is None else sigma_rel
    s = float(t.sigma_px)
    if angular and cfg.final_line_angle_err > 0 and len(sp.inlier_lines) >= 2:
        # each line's direction errs by ~final_line_angle_err rad (its F is fitted inside the view,
        # the line is extrapolated): at ``dist`` px that moves it dist * err across itself, and
        # their crossing dist * err / sin(crossing angle) along them. Two lines 3 deg apart 90 deg
        # off (park2 seed 1 pair 0, step 2) put the target on the wrong side: not a final answer
        ext = dist * cfg.final_line_angle_err / max(np.sin(np.radians(widest_crossing_deg(sp.inlier_lines))), 1e-3)
        s = float(np.hypot(s, ext))
    return bool(s <= max(sig * w, rel * dist))


def _split_side(sp: SupportedPoint, cfg: GuidanceConfig) -> bool:
    """Whether the supporting photos disagree on whether the point is in front of the view or behind
    it (|side vote| below ``cfg.final_min_side_vote``; 0 exactly: nothing could tell). Far off to
    the side the two are a turn of the other way: on park2 a vote of -0.09 said "behind, 99 deg
    left" of a target 66 deg to the right."""
    v = float(sp.side_vote)
    return v != 0.0 and abs(v) < cfg.final_min_side_vote


def _replace_point(sp: SupportedPoint, p: np.ndarray) -> SupportedPoint:
    return replace(sp, transfer=replace(sp.transfer, point=np.asarray(p, float)))
