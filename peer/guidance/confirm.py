"""Evidence before a success claim: is the target really in the centre region of the final view?

The planner's final answer comes from epipolar lines of photos that hold the target (paper 3.1).
Those locations can be wrong together: a location carried photo to photo from one look-alike is
the projection of one wrong scene point in every photo, and their lines then agree on it. Before
the session says "centred" the target's place in the view is checked by evidence that does not
rest on that chain:

1. ``destination``: the view matched directly against I_d; the robust F's inliers within a window
   around the target in I_d fit a local affine map (RANSAC), the target is mapped into the view
   and snapped onto its epipolar line; its uncertainty is the spread of the same fit over
   bootstrap resamples of those inliers (std along the worst direction, px). Tried with the F
   inliers alone, then with I_d's features around the target matched along their epipolar lines
   (``guided_pair``); the matches closest to the target must agree with the map (a map of the
   surface behind a near target is refused).
1b. ``via``: when the view does not locate it from I_d itself (no F with I_d after a wide turn,
   or a check fails), the same direct location I_d -> store photo -> view through the step's
   supporting photos (``_confirm_via``).
2. ``supports`` (only with ``confirm_supports``, off by default: see its comment): when the view
   does not place the target by matches around it (another viewpoint
   or scale, or the target before a farther surface), the epipolar lines of supporting photos that
   each found the target from I_d itself (hop 0, independent matches), and the target's line from
   the view's own F with I_d when there is one, must agree: every crossing of two of them at a
   pinning angle inside the centre region, their spread well inside it.

A located point (1) is ``confirmed`` when it lies in the centre region shrunk by
``confirm_sigma_k`` of its std on every side, ``elsewhere`` when it lies out of the region by
as much (the session leads Bob there instead of claiming), else ``unconfirmed``. Pure arrays;
the thresholds are GuidanceConfig's ``confirm_*`` fields.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np

from peer.config import GuidanceConfig
from peer.geometry.ept import intersect, widest_crossing_deg
from peer.geometry.fundamental import TwoView, epipolar_lines, two_view
from peer.live.overlay import centre_region
from sofa_store.features import Features

CONFIRMED, ELSEWHERE, UNCONFIRMED = "confirmed", "elsewhere", "unconfirmed"

_DEFAULT = GuidanceConfig()


@dataclass(frozen=True)
class Confirmation:
    """The verdict on a claimed final view."""

    verdict: str  # CONFIRMED, ELSEWHERE (the target found off the centre region) or UNCONFIRMED
    how: str  # "destination", "supports" or "" (no evidence)
    point: np.ndarray | None = None  # (2,) px of the target in the view by that evidence
    sigma_px: float = float("inf")  # its std along the worst direction, px
    n_local: int = 0  # destination: local matches agreeing on the map; supports: hop-0 lines
    reason: str = ""  # why it is not confirmed (for the diagnostics)
    detail: dict = field(default_factory=dict)  # figures of both kinds of evidence

    def to_json(self) -> dict:
        return {
            "verdict": self.verdict, "how": self.how,
            "point": None if self.point is None else [float(v) for v in self.point],
            "sigma_px": float(self.sigma_px) if np.isfinite(self.sigma_px) else None,
            "n_local": int(self.n_local), "reason": self.reason, **self.detail,
        }


@dataclass(frozen=True)
class LocalFix:
    """The target mapped into the view by a local affine of view <-> I_d matches."""

    point: np.ndarray  # (2,) px in the view
    sigma_px: float  # bootstrap std along the worst direction, px
    n_local: int  # RANSAC inliers of the local affine
    n_f_inliers: int  # inliers of the view <-> I_d F


def _affine(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> np.ndarray | None:
    """Weighted least-squares affine (2, 3) src (N, 2) -> dst (N, 2), weights w (N,); None if singular."""
    X = np.c_[src, np.ones(len(src))] * np.sqrt(w)[:, None]
    if np.linalg.matrix_rank(X) < 3:
        return None
    sol, *_ = np.linalg.lstsq(X, dst * np.sqrt(w)[:, None], rcond=None)
    return sol.T


def _snap(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    return p - float(line[:2] @ p + line[2]) * line[:2]


def local_fix(t: np.ndarray, pair: TwoView, *, radius_px: float, min_local: int, affine_px: float,
              near_px: float, near_k: int, seed: int, bootstrap: int, k_near: int = 24,
              closest_k: int = 0) -> tuple[LocalFix | None, str]:
    """Map target t (2,) px in I_d (image a of ``pair``) into the view (image b) by the ``k_near`` F
    inliers nearest to it within ``radius_px``: a RANSAC affine (``affine_px`` px) needing ``min_local`` inliers,
    refitted with weights falling with the distance to t, snapped onto t's epipolar line; at
    least ``near_k`` of its inliers within ``near_px`` of the point in the view (not a map
    extrapolated from another depth). Std: ``bootstrap`` resamples of the inliers (seeded).
    Returns (fix or None, reason when None)."""
    t = np.asarray(t, np.float64).reshape(2)
    d = np.linalg.norm(pair.pts_a - t, axis=1)
    order = np.argsort(d, kind="stable")
    near = order[d[order] <= radius_px][:k_near]  # the nearest: a window as small as the texture allows
    if len(near) < min_local:
        return None, f"{len(near)} matches near the target in I_d"
    src = pair.pts_a[near].astype(np.float32)
    dst = pair.pts_b[near].astype(np.float32)
    cv2.setRNGSeed(int(seed))
    A, mask = cv2.estimateAffine2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=affine_px,
                                   maxIters=2000, confidence=0.999)
    if A is None or mask is None or int(mask.sum()) < min_local:
        return None, f"{0 if mask is None else int(mask.sum())} local matches agree"
    m = mask.ravel().astype(bool)
    s, q = pair.pts_a[near][m], pair.pts_b[near][m]
    hull = cv2.convexHull(s.astype(np.float32))
    if cv2.pointPolygonTest(hull, (float(t[0]), float(t[1])), False) < 0:
        # extrapolated from matches on one side only (often another surface at another depth)
        return None, "the target lies outside the local matches in I_d"
    dist = d[near][m]
    wts = 1.0 / (1.0 + (dist / max(float(np.median(dist)), 1.0)) ** 2)
    line = epipolar_lines(pair.F, t[None])[0]
    A = _affine(s, q, wts)
    if A is None:
        return None, "degenerate local matches"
    p = _snap(A[:, :2] @ t + A[:, 2], line)
    if near_k > 0 and int(np.sum(np.linalg.norm(q - p, axis=1) <= near_px)) < near_k:
        return None, "no local match near the mapped target in the view"
    if closest_k > 0:
        # the matches closest to the target (RANSAC's outliers too) are its own surface: when the
        # map is another surface's (a trunk before a building, park2), they disagree with it
        c = near[:closest_k]
        res = np.linalg.norm(pair.pts_a[c] @ A[:, :2].T + A[:, 2] - pair.pts_b[c], axis=1)
        if float(np.median(res)) > affine_px:
            return None, "the matches closest to the target disagree with its local map"
    rng = np.random.default_rng(seed)
    pts = []
    for _ in range(bootstrap):
        k = rng.integers(0, len(s), len(s))
        Ab = _affine(s[k], q[k], wts[k])
        if Ab is not None:
            pts.append(_snap(Ab[:, :2] @ t + Ab[:, 2], line))
    if len(pts) < max(3, bootstrap // 2):
        return None, "local map not determined"
    C = np.cov(np.asarray(pts).T)
    sigma = float(np.sqrt(max(np.linalg.eigvalsh(C).max(), 0.0)))
    # matches on other depths around the target (a trunk before a building: the window's matches
    # on the building map it 68 px off, park2) bias every resample alike: leave out the matches
    # of one side at a time; how far the target moves is its std as well
    ang = np.arctan2(s[:, 1] - t[1], s[:, 0] - t[0])
    sector = np.floor((ang + np.pi) / (np.pi / 2)).astype(int) % 4
    for k in range(4):
        keep = sector != k
        if keep.sum() == len(s) or keep.sum() < max(3, min_local // 2):
            continue
        Ak = _affine(s[keep], q[keep], wts[keep])
        if Ak is not None:
            sigma = max(sigma, float(np.linalg.norm(_snap(Ak[:, :2] @ t + Ak[:, 2], line) - p)))
    return LocalFix(p, sigma, int(m.sum()), pair.n_inliers), ""


_GUIDED_BLOCK = 1 << 18  # guided_pair: (rows x view features) entries per block of its distance matrix


def guided_pair(pair: TwoView, dest: Features, view: Features, t: np.ndarray, *, radius_px: float,
                band_px: float, ratio: float, scale_tol: float, angle_tol_deg: float) -> tuple[TwoView, int]:
    """``pair`` (I_d = a, view = b) with more correspondences around target t (2,) px in I_d: every
    I_d keypoint within ``radius_px`` of t (not yet an inlier) matched to the view keypoints within
    ``band_px`` of its epipolar line only (guided matching: the ratio test among those few
    candidates, mutual, the scale ratio within ``scale_tol`` x and the orientation change within
    ``angle_tol_deg`` of the F inliers' medians). Wide turns leave few putative matches near the
    target (park2 wide turns: 17-26 F inliers, 6 agreeing near it); a match on the line is the
    target's own surface at its own depth, not an extrapolation. Returns (the pair with the new
    correspondences appended to its inliers, how many were added)."""
    t = np.asarray(t, float).reshape(2)
    if pair.n_inliers < 3:
        return pair, 0
    ka, kb = dest.keypoints.astype(np.float64), view.keypoints.astype(np.float64)
    used_a = np.zeros(len(ka), bool)
    used_a[pair.idx_a] = True
    used_b = np.zeros(len(kb), bool)
    used_b[pair.idx_b] = True
    ia = np.flatnonzero((np.linalg.norm(ka - t, axis=1) <= radius_px) & ~used_a)
    ib = np.flatnonzero(~used_b)
    if not len(ia) or len(ib) < 2:
        return pair, 0
    lines = epipolar_lines(pair.F, ka[ia])  # (M, 3) in the view
    # scale and orientation of the view's features against I_d's, as the F inliers have them
    sr = np.log(view.scales[pair.idx_b].astype(float) / np.maximum(dest.scales[pair.idx_a].astype(float), 1e-6))
    da = (view.angles[pair.idx_b].astype(float) - dest.angles[pair.idx_a].astype(float) + 180.0) % 360.0 - 180.0
    s0, a0 = float(np.median(sr)), float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(da))))))
    A_all = dest.descriptors_float()
    B = view.descriptors_float()[ib]
    hb = np.c_[kb[ib], np.ones(len(ib))].T  # (3, N)
    sb, ab, nb2 = view.scales[ib].astype(float), view.angles[ib].astype(float), np.sum(B * B, 1)
    # (M, N) distances row block by row block (memory: a few (rows, N) float64 arrays at a time,
    # not a dozen (M, N) ones: ~150 MB for M ~ 1,000 window features and N = 4,000 view features);
    # per row the same sort as on the whole matrix, per column the first minimum: the same result
    M, N = len(ia), len(ib)
    order = np.zeros((M, 2), np.int64)
    d1, d2 = np.full(M, np.inf), np.full(M, np.inf)
    col_min, best_a = np.full(N, np.inf), np.zeros(N, np.int64)
    any_band = False
    step = max(1, _GUIDED_BLOCK // max(N, 1))
    for r0 in range(0, M, step):
        r1 = min(M, r0 + step)
        rows_ia = ia[r0:r1]
        band = np.abs(lines[r0:r1] @ hb) <= band_px  # (m, N)
        srab = np.log(sb[None, :] / np.maximum(dest.scales[rows_ia].astype(float)[:, None], 1e-6))
        dang = ab[None, :] - dest.angles[rows_ia].astype(float)[:, None] - a0
        dang = (dang + 180.0) % 360.0 - 180.0
        band &= (np.abs(srab - s0) <= np.log(scale_tol)) & (np.abs(dang) <= angle_tol_deg)
        del srab, dang
        if not band.any():  # no candidate for these rows: d1 stays inf, they match nothing
            continue
        any_band = True
        A = A_all[rows_ia]
        D = np.sum(A * A, 1)[:, None] + nb2[None, :] - 2.0 * (A @ B.T)
        D = np.where(band, np.maximum(D, 0.0), np.inf)
        o = np.argsort(D, axis=1)[:, :2]
        rr = np.arange(r1 - r0)
        order[r0:r1] = o
        d1[r0:r1] = D[rr, o[:, 0]]
        d2[r0:r1] = D[rr, o[:, 1]]
        cm = np.argmin(D, axis=0)  # mutual: each view feature's best among the window's on its line
        cv = D[cm, np.arange(N)]
        better = cv < col_min  # strictly: an earlier block keeps a tie, as argmin keeps the first
        col_min[better], best_a[better] = cv[better], cm[better] + r0
    if not any_band:
        return pair, 0
    rows = np.arange(M)
    # a lone candidate in the band passes the ratio test; the mutual check below still applies
    ok = np.isfinite(d1) & (d1 < (ratio ** 2) * d2)
    j = order[:, 0]
    ok &= best_a[j] == rows
    if not ok.any():
        return pair, 0
    na, nb = ia[ok], ib[j[ok]]
    grown = TwoView(pair.F, np.r_[pair.idx_a, na], np.r_[pair.idx_b, nb],
                    np.r_[pair.pts_a, ka[na]], np.r_[pair.pts_b, kb[nb]], pair.n_putative)
    return grown, int(len(na))


def direct_fix(t: np.ndarray, a: Features, b: Features, pair: TwoView,
               cfg: GuidanceConfig = _DEFAULT) -> tuple[LocalFix | None, str, dict]:
    """Target t (2,) px of image a located in image b by their robust F ``pair`` (a -> b): guided
    matches around it added (``confirm_guided``), then ``local_fix`` with the nearest matches and
    with the whole window; the first fix with a std of at most ``confirm_max_sigma`` of b's width.
    Returns (fix or None, reason when None, figures)."""
    d: dict = {}
    radius = cfg.confirm_window * float(np.hypot(a.width, a.height))
    pairs = [pair]
    if cfg.confirm_guided:
        grown, added = guided_pair(pair, a, b, t, radius_px=radius, band_px=cfg.confirm_guided_band_px,
                                   ratio=cfg.ratio, scale_tol=cfg.confirm_guided_scale,
                                   angle_tol_deg=cfg.confirm_guided_angle_deg)
        d["guided"] = added
        if added:
            pairs.append(grown)  # the F inliers alone first, then with the guided matches
    reason = "no local fix"
    # the nearest matches first (a window as small as the texture allows: fountain-p11 case 00,
    # where the whole window's affine is another plane's), then the whole window (park1 seed 0
    # pairs 0 and 5: the nearest 24 all on one side of the target); each must pass every check
    for pr in pairs:
        for k_near in (cfg.confirm_k_near, len(pr.pts_a)):
            fix, why = local_fix(
                t, pr, radius_px=radius, min_local=cfg.confirm_min_local, affine_px=cfg.confirm_affine_px,
                near_px=cfg.target_near_share * float(np.hypot(b.width, b.height)), near_k=cfg.target_near_k,
                seed=cfg.seed, bootstrap=cfg.confirm_bootstrap, k_near=k_near, closest_k=cfg.confirm_closest_k)
            if fix is None:
                reason = why
                continue
            d.update(sigma_px=round(fix.sigma_px, 2), local=fix.n_local, k_near=k_near, with_guided=pr is not pair)
            if fix.sigma_px <= cfg.confirm_max_sigma * b.width:
                return fix, "", d
            reason = f"the direct location's std {fix.sigma_px:.1f} px is too large"
    d["reason"] = reason
    return None, reason, d


def _confirm_via(t: np.ndarray, dest: Features, view: Features, via: Mapping[str, tuple[Features, TwoView]],
                 cfg: GuidanceConfig, detail: dict) -> Confirmation | None:
    """The target located in the view through store photos (I_d -> photo -> view, each hop a
    ``direct_fix``), at most ``confirm_via_photos`` of them, in the given order. Each located point's
    std: its last hop's, plus the first hop's carried through the last hop's local map. CONFIRMED
    when one is and no other places it elsewhere (beyond both their stds); ELSEWHERE when those
    located agree on a point off the centre; None when none is located."""
    w, h = int(view.width), int(view.height)
    found: list[tuple[str, np.ndarray, float, int]] = []
    tried = 0
    for pid, (feats, link) in via.items():
        if tried >= cfg.confirm_via_photos:
            break
        tried += 1
        dp = two_view(dest.keypoints, dest.descriptors_float(), feats.keypoints, feats.descriptors_float(),
                      ratio=cfg.ratio, threshold_px=cfg.f_threshold_px, min_inliers=cfg.confirm_min_f_inliers,
                      seed=cfg.seed)
        if dp is None:
            continue
        f1, _, _ = direct_fix(t, dest, feats, dp, cfg)
        if f1 is None:
            continue
        f2, _, _ = direct_fix(f1.point, feats, view, link, cfg)
        if f2 is None:
            continue
        # the first hop's std through the second hop's map: scaled by its (local) magnification
        near = np.argsort(np.linalg.norm(link.pts_a - f1.point, axis=1))[: max(cfg.confirm_k_near, 3)]
        A = _affine(link.pts_a[near], link.pts_b[near], np.ones(len(near)))
        gain = 1.0 if A is None else float(np.linalg.norm(A[:, :2], 2))
        found.append((pid, f2.point, float(np.hypot(f2.sigma_px, gain * f1.sigma_px)), f2.n_local))
    detail["via_tried"] = tried
    detail["via_located"] = [[pid, round(float(p[0]), 1), round(float(p[1]), 1), round(sd, 2)]
                             for pid, p, sd, _ in found]
    if not found:
        return None
    verdicts = [judge_point(p, sd, w, h, cfg.confirm_sigma_k) for _, p, sd, _ in found]
    for i, (pid, p, sd, n) in enumerate(found):
        agree = all(np.linalg.norm(p - q) <= cfg.confirm_sigma_k * (sd + sq) + cfg.confirm_affine_px
                    for _, q, sq, _ in found)
        if not agree:
            continue
        if verdicts[i] == CONFIRMED:
            return Confirmation(CONFIRMED, f"via {pid}", p, sd, n, "", detail)
        if verdicts[i] == ELSEWHERE:
            return Confirmation(ELSEWHERE, f"via {pid}", p, sd, n, "target found elsewhere via a store photo", detail)
    return Confirmation(UNCONFIRMED, "", None, float("inf"), 0, "store photos place the target apart", detail)


def judge_point(p: np.ndarray, sigma: float, width: int, height: int, k: float) -> str:
    """CONFIRMED when p (2,) px +- k sigma lies inside the centre region of a width x height view,
    ELSEWHERE when it lies outside by as much, else UNCONFIRMED."""
    x0, y0, x1, y1 = centre_region(width, height)
    m = k * sigma
    if x0 + m <= p[0] <= x1 - m and y0 + m <= p[1] <= y1 - m:
        return CONFIRMED
    if p[0] < x0 - m or p[0] > x1 + m or p[1] < y0 - m or p[1] > y1 + m:
        return ELSEWHERE
    return UNCONFIRMED


def supports_agree(lines: np.ndarray, width: int, height: int, k: float, min_lines: int,
                   pin_deg: float) -> tuple[str, np.ndarray | None, float]:
    """Whether independent lines (K, 3) (unit normals) place the point in the centre region: every
    pair of lines crossing at ``pin_deg`` degrees or more meets there and the spread of those
    crossings (std, worst direction, px) is small against the region (``k`` of it inside). Needs
    ``min_lines`` lines. Returns (CONFIRMED or UNCONFIRMED, the median crossing or None, std)."""
    lines = np.asarray(lines, float).reshape(-1, 3)
    if len(lines) < min_lines or widest_crossing_deg(lines) < pin_deg:
        return UNCONFIRMED, None, float("inf")
    pts = []
    for i in range(len(lines)):
        for j in range(i + 1, len(lines)):
            if widest_crossing_deg(lines[[i, j]]) >= pin_deg:
                x = intersect(lines[i], lines[j])
                if x is not None:
                    pts.append(x)
    if len(pts) < min_lines - 1:
        return UNCONFIRMED, None, float("inf")
    P = np.asarray(pts)
    c = np.median(P, axis=0)
    spread = float(np.sqrt(max(np.linalg.eigvalsh(np.cov(P.T)).max(), 0.0))) if len(P) > 1 else float("inf")
    x0, y0, x1, y1 = centre_region(width, height)
    inside = all(x0 <= x[0] <= x1 and y0 <= x[1] <= y1 for x in P)
    if inside and judge_point(c, spread, width, height, k) == CONFIRMED:
        return CONFIRMED, c, spread
    return UNCONFIRMED, c, spread


def confirm_claim(view: Features, dest: Features, target: np.ndarray, *, lines_by_photo: Mapping[str, np.ndarray],
                  hops: Mapping[str, int], config: GuidanceConfig = _DEFAULT,
                  groups=None, via: Mapping[str, tuple[Features, TwoView]] | None = None) -> Confirmation:
    """The verdict on a final answer claimed in the centre region of ``view``.

    ``dest``: features of I_d, ``target`` (2,) px in I_d. ``lines_by_photo``: the supporting set's
    epipolar lines of the target in the view (photo id -> (3,)); ``hops``: photo id -> hops from
    I_d of the target's location there (0: matched to I_d itself). ``groups``: coarse matching
    layouts (I_d, view) or None (exact matching). ``via``: store photo id -> (its features, its F
    with the view, a = photo, b = view): when the view does not locate the target from I_d itself
    (no F with I_d: a wide turn, Bob far from Alice's seat), it is located in such a photo from I_d
    and from there in the view, every hop by the same direct checks (``_confirm_via``)."""
    cfg = config
    w, h = int(view.width), int(view.height)
    t = np.asarray(target, float).reshape(2)
    detail: dict = {}
    pair = two_view(dest.keypoints, dest.descriptors_float(), view.keypoints, view.descriptors_float(),
                    ratio=cfg.ratio, threshold_px=cfg.f_threshold_px, min_inliers=cfg.confirm_min_f_inliers,
                    seed=cfg.seed, groups=groups)
    reason = "no F between the view and I_d"
    if pair is not None:
        detail["dest_f_inliers"] = pair.n_inliers
        fix, reason, d = direct_fix(t, dest, view, pair, cfg)
        detail.update({f"dest_{k}": v for k, v in d.items()})
        if fix is not None:
            v = judge_point(fix.point, fix.sigma_px, w, h, cfg.confirm_sigma_k)
            return Confirmation(v, "destination", fix.point, fix.sigma_px, fix.n_local,
                                "" if v == CONFIRMED else f"target found {v} in the view", detail)
    if via:
        c = _confirm_via(t, dest, view, via, cfg, detail)
        if c is not None:
            return c
    detail["dest_reason"] = reason
    if not cfg.confirm_supports:
        return Confirmation(UNCONFIRMED, "", None, float("inf"), 0, reason, detail)
    own = np.array([lines_by_photo[p] for p in sorted(lines_by_photo) if hops.get(p) == 0], float).reshape(-1, 3)
    if pair is not None:  # the view's own F with I_d: the target's line from I_d itself, independent of them all
        own = np.vstack([own, epipolar_lines(pair.F, t[None])])
    detail["supports_hop0"] = int(len(own))
    v, c, spread = supports_agree(own, w, h, cfg.confirm_sigma_k, cfg.confirm_min_support, cfg.target_pin_deg)
    if v == CONFIRMED:
        return Confirmation(v, "supports", c, spread, len(own), "", detail)
    why = f"{reason}; {len(own)} lines from photos matched to I_d" + ("" if c is None else " disagree")
    return Confirmation(UNCONFIRMED, "", None, float("inf"), 0, why, detail)
