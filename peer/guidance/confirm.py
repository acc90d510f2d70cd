"""Evidence before a success claim: is the target really in the centre region of the final view?

The planner's final answer comes from epipolar lines of photos that hold the target (paper 3.1).
Those locations can be wrong together: a location carried photo to photo from one look-alike is
the projection of one wrong scene point in every photo, and their lines then agree on it. Before
the session says "centred" the target's place in the view is checked by evidence that does not
rest on that chain:

1. ``destination``: the view matched directly against I_d; the robust F's inliers within a window
   around the target in I_d fit a local affine map (RANSAC), the target is mapped into the view
   and snapped onto its epipolar line; its uncertainty is the spread of the same fit over
   bootstrap resamples of those inliers (std along the worst direction, px).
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
              near_px: float, near_k: int, seed: int, bootstrap: int, k_near: int = 24) -> tuple[LocalFix | None, str]:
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
                  groups=None) -> Confirmation:
    """The verdict on a final answer claimed in the centre region of ``view``.

    ``dest``: features of I_d, ``target`` (2,) px in I_d. ``lines_by_photo``: the supporting set's
    epipolar lines of the target in the view (photo id -> (3,)); ``hops``: photo id -> hops from
    I_d of the target's location there (0: matched to I_d itself). ``groups``: coarse matching
    layouts (I_d, view) or None (exact matching)."""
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
        # the nearest matches first (a window as small as the texture allows: fountain-p11 case 00,
        # where the whole window's affine is another plane's), then the whole window (park1 seed 0
        # pairs 0 and 5: the nearest 24 all on one side of the target); each must pass every check
        for k_near in (cfg.confirm_k_near, len(pair.pts_a)):
            fix, why = local_fix(
                t, pair, radius_px=cfg.confirm_window * float(np.hypot(dest.width, dest.height)),
                min_local=cfg.confirm_min_local, affine_px=cfg.confirm_affine_px,
                near_px=cfg.target_near_share * float(np.hypot(w, h)), near_k=cfg.target_near_k,
                seed=cfg.seed, bootstrap=cfg.confirm_bootstrap, k_near=k_near)
            if fix is None:
                reason = why
                continue
            detail.update(dest_sigma_px=round(fix.sigma_px, 2), dest_local=fix.n_local, dest_k_near=k_near)
            if fix.sigma_px <= cfg.confirm_max_sigma * w:
                v = judge_point(fix.point, fix.sigma_px, w, h, cfg.confirm_sigma_k)
                return Confirmation(v, "destination", fix.point, fix.sigma_px, fix.n_local,
                                    "" if v == CONFIRMED else f"target found {v} in the view", detail)
            reason = f"the direct location's std {fix.sigma_px:.1f} px is too large"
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
