"""Epipolar point transfer (paper 3.1): the point where the epipolar lines of a target meet.

Each supporting photo j gives a line l_j = F_0j p_T^j in the current view. The transferred point is
the intersection with the most (weighted) inlier lines: every pair of lines proposes a point
(all pairs when there are few, RANSAC over random pairs when there are many), the proposal whose
lines agree best wins, and a weighted least-squares intersection of its inliers refines it.
Lines of a crowd standing on one side are often nearly parallel; the refinement reports how well
the point is pinned down: ``conditioning`` (0 = parallel, 1 = perpendicular) and ``sigma_px``,
the standard deviation along the worst direction. The point may lie far outside the view.
Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from peer.geometry.fundamental import normalize_lines


@dataclass(frozen=True)
class Transfer:
    """Result of an epipolar point transfer in one view."""

    point: np.ndarray | None  # (2,) pixels in the view (may lie outside it); None if undetermined
    inliers: np.ndarray  # (K,) bool, lines that pass near the point
    residuals: np.ndarray  # (K,) pixels, distance from the point to each line (inf when no point)
    conditioning: float  # sqrt(lambda_min / lambda_max) of the weighted line-normal matrix, 0..1
    sigma_px: float  # standard deviation of the point along its worst direction, pixels (inf if unknown)
    weak_axis: np.ndarray  # (2,) unit direction in which the point is least determined
    reason: str  # "ok" or why there is no point ("too few lines", "parallel lines", ...)

    @property
    def n_inliers(self) -> int:
        return int(np.sum(self.inliers))


def intersect(l1: np.ndarray, l2: np.ndarray) -> np.ndarray | None:
    """Intersection (2,) of two lines (3,), None when they are parallel."""
    x = np.cross(l1, l2)
    if abs(x[2]) < 1e-12 * max(1.0, float(np.abs(x[:2]).max())):
        return None
    return x[:2] / x[2]


def crossing_deg(l1: np.ndarray | None, l2: np.ndarray | None) -> float:
    """Angle in degrees (0-90) between two image lines (3,) in distance form (unit normals); 90 when
    one is unknown."""
    if l1 is None or l2 is None:
        return 90.0
    return float(np.degrees(np.arcsin(min(1.0, abs(l1[0] * l2[1] - l1[1] * l2[0])))))


def widest_crossing_deg(lines: np.ndarray) -> float:
    """The largest angle in degrees (0-90) at which two of ``lines`` (K, 3), unit normals, cross (0
    for fewer than 2)."""
    return max((crossing_deg(a, b) for a, b in combinations(np.asarray(lines, float), 2)), default=0.0)


def line_residuals(lines: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Pixel distances (K,) from point p (2,) to normalised lines (K, 3)."""
    return np.abs(lines[:, :2] @ p + lines[:, 2])


def weighted_intersection(lines: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """Weighted least-squares point minimising sum w_i (n_i . p + c_i)^2 and the 2x2 normal matrix.

    lines (K, 3) normalised, weights (K,) >= 0. Returns (point (2,) or None, normal matrix (2, 2)).
    """
    n = lines[:, :2]
    N = (n * weights[:, None]).T @ n
    b = -(n * weights[:, None]).T @ lines[:, 2]
    ev = np.linalg.eigvalsh(N)
    if ev[-1] <= 0 or ev[0] <= 1e-10 * ev[-1]:
        return None, N
    return np.linalg.solve(N, b), N


def _threshold(p: np.ndarray, inlier_px: float, inlier_rel: float, center: np.ndarray | None) -> float:
    """Inlier distance at p: lines extrapolated far from the view deserve a wider band."""
    if center is None:
        return inlier_px
    return inlier_px + inlier_rel * float(np.linalg.norm(p - center))


def transfer_point(
    lines: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    inlier_px: float = 6.0,
    inlier_rel: float = 0.02,
    center: np.ndarray | None = None,
    min_angle_deg: float = 0.3,
    ransac_above: int = 12,
    ransac_iters: int = 300,
    line_sigma_px: float | None = None,
    seed: int = 0,
) -> Transfer:
    """Transfer a point from its epipolar lines.

    lines: (K, 3) homogeneous lines in the view (any scale); weights: (K,) confidence of each line
    (default 1). A line is an inlier of point p when its distance is below
    ``inlier_px + inlier_rel * |p - center|`` (``center`` = the view centre, or None for a fixed band).
    Pairs meeting at less than ``min_angle_deg`` propose no point (their intersection is noise).
    Above ``ransac_above`` lines, ``ransac_iters`` random pairs (seeded) are tried instead of all.
    ``line_sigma_px`` sets the line noise for ``sigma_px``; default: from the inlier residuals.
    """
    lines = normalize_lines(np.asarray(lines, np.float64).reshape(-1, 3)) if len(lines) else np.zeros((0, 3))
    k = len(lines)
    w = np.ones(k) if weights is None else np.asarray(weights, np.float64).reshape(k)
    if np.any(w < 0) or not np.all(np.isfinite(lines)):
        raise ValueError("line weights must be >= 0 and lines finite")
    none = Transfer(None, np.zeros(k, bool), np.full(k, np.inf), 0.0, np.inf, np.array([1.0, 0.0]), "")
    if k < 2:
        return _with_reason(none, "too few lines")
    c = None if center is None else np.asarray(center, np.float64).reshape(2)
    if k <= ransac_above:
        ii, jj = np.triu_indices(k, 1)
    else:
        rng = np.random.default_rng(seed)
        ii = rng.integers(0, k, ransac_iters)
        jj = rng.integers(0, k, ransac_iters)
        keep = ii != jj
        ii, jj = ii[keep], jj[keep]
    sin_min = np.sin(np.radians(min_angle_deg))
    best: tuple[float, float, np.ndarray] | None = None
    for a, b in zip(ii, jj, strict=True):
        s = abs(lines[a, 0] * lines[b, 1] - lines[a, 1] * lines[b, 0])
        if s < sin_min:
            continue
        p = intersect(lines[a], lines[b])
        if p is None:
            continue
        r = line_residuals(lines, p)
        thr = _threshold(p, inlier_px, inlier_rel, c)
        inl = r < thr
        score = float(w[inl].sum())
        cost = float(np.sum(np.minimum(r, thr) * w))  # MSAC-like tie break
        if best is None or score > best[0] + 1e-9 or (abs(score - best[0]) <= 1e-9 and cost < best[1]):
            best = (score, cost, p)
    if best is None:
        return _with_reason(none, "parallel lines")
    p = best[2]
    inl = line_residuals(lines, p) < _threshold(p, inlier_px, inlier_rel, c)
    N = np.eye(2)
    for _ in range(3):  # refine on the inliers, re-select, refine again
        q, N = weighted_intersection(lines[inl], w[inl])
        if q is None:
            break
        p = q
        new = line_residuals(lines, p) < _threshold(p, inlier_px, inlier_rel, c)
        if new.sum() < 2 or np.array_equal(new, inl):
            break
        inl = new
    r = line_residuals(lines, p)
    _, N = weighted_intersection(lines[inl], w[inl])
    ev, evec = np.linalg.eigh(N)
    cond = float(np.sqrt(max(ev[0], 0.0) / ev[1])) if ev[1] > 0 else 0.0
    if line_sigma_px is None:
        dof = int(inl.sum()) - 2
        if dof > 0:
            mse = np.sum(w[inl] * r[inl] ** 2) / max(w[inl].sum(), 1e-12)
            sig = float(np.sqrt(mse * inl.sum() / dof))
        else:
            sig = inlier_px
        sig = max(sig, 0.5)
    else:
        sig = float(line_sigma_px)
    # Var along the weak axis of the weighted LS (weights normalised to mean 1 over the inliers).
    mean_w = float(w[inl].mean()) if inl.any() else 1.0
    sigma = float(sig * np.sqrt(mean_w / ev[0])) if ev[0] > 0 else np.inf
    return Transfer(p, inl, r, cond, sigma, evec[:, 0], "ok")


def _with_reason(t: Transfer, reason: str) -> Transfer:
    return Transfer(t.point, t.inliers, t.residuals, t.conditioning, t.sigma_px, t.weak_axis, reason)


# --- the oriented epipolar constraint (Chum, Werner, Matas 2004) ------------------------------
#
# With F_ab (x_b^T F x_a = 0) and the epipole e_b of image b (F^T e_b = 0), a scene point in front
# of both cameras satisfies  e_b x x_b  ~+  F x_a  (equal up to a POSITIVE scale) once the signs of
# F and e_b are fixed; if it is behind camera b the scale is negative. The sign is fixed by the F's
# own inlier correspondences (real scene points, in front of both cameras). A projective
# intersection [x, y, 1] of epipolar lines cannot tell a point in front from one behind the view:
# for a target more than 90 degrees away the pixel is its mirror image. This tells them apart.


def epipole_b(F: np.ndarray) -> np.ndarray:
    """Epipole (3,) of image b for F_ab (x_b^T F x_a = 0): the left null vector, F^T e_b = 0, unit norm."""
    U, _, _ = np.linalg.svd(np.asarray(F, np.float64))
    return U[:, 2]


def _side_cos(F: np.ndarray, e_b: np.ndarray, x_a: np.ndarray, x_b: np.ndarray) -> np.ndarray:
    """cos of the angle between lines e_b x x_b and F x_a (N,), x_a (N, 2), x_b (N, 3) homogeneous."""
    xa = np.c_[np.asarray(x_a, np.float64).reshape(-1, 2), np.ones(len(x_a))]
    la = xa @ np.asarray(F, np.float64).T  # F x_a, rows
    lb = np.cross(np.broadcast_to(e_b, x_b.shape), x_b)
    num = np.einsum("ij,ij->i", la, lb)
    den = np.linalg.norm(la, axis=1) * np.linalg.norm(lb, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(den > 0, num / den, 0.0)
    return np.nan_to_num(c)


def orientation(F: np.ndarray, pts_a: np.ndarray, pts_b: np.ndarray) -> tuple[float, float]:
    """(sign, agreement) of F's oriented constraint from its inlier correspondences (M, 2), (M, 2).

    sign in {-1, +1}: the sign of (e_b x x_b) . (F x_a) for points in front of both cameras
    (majority of the inliers); agreement: the share of the inliers that have it (0.5 .. 1; near 0.5
    the orientation is unknown). (0, 0) without correspondences.
    """
    pts_a = np.asarray(pts_a, np.float64).reshape(-1, 2)
    pts_b = np.asarray(pts_b, np.float64).reshape(-1, 2)
    if len(pts_a) == 0:
        return 0.0, 0.0
    e = epipole_b(F)
    c = _side_cos(F, e, pts_a, np.c_[pts_b, np.ones(len(pts_b))])
    s = np.sign(c[np.abs(c) > 1e-6])
    if len(s) == 0:
        return 0.0, 0.0
    pos = float(np.mean(s > 0))
    return (1.0, pos) if pos >= 0.5 else (-1.0, 1.0 - pos)


def point_side(F: np.ndarray, sign: float, x_a: np.ndarray, p_b: np.ndarray) -> float:
    """Where the scene point seen at x_a (2,) in image a lies for image b, given its pixel p_b.

    p_b: (2,) pixels or (3,) homogeneous point in b on (or near) the epipolar line of x_a, e.g. an
    epipolar transfer. sign: from ``orientation``. Returns a value in [-1, 1]: > 0 the point is
    in front of camera b at p_b, < 0 it is behind (its true direction is -K^-1 p_b); near 0
    undetermined (p_b at the epipole, or far off the line). Pure arrays.
    """
    p = np.asarray(p_b, np.float64).reshape(-1)
    if p.shape == (2,):
        p = np.r_[p, 1.0]
    if p.shape != (3,):
        raise ValueError(f"p_b must be (2,) or (3,), got {np.shape(p_b)}")
    c = _side_cos(F, epipole_b(F), np.asarray(x_a, np.float64).reshape(1, 2), p[None])[0]
    return float(sign * c)
