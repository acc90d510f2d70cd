"""Locating the target point p_T^j of the destination view in another photo (paper 3.1, 3.3.3).

The paper takes the word B_T at the centre of I_d and reads its feature in each photo. Here the
point is transferred more precisely: descriptor matches between I_d and photo j (cleaned by a
robust F), the correspondences nearest to the target in I_d, and a local affine map fitted to
them by RANSAC moves the target into j; the result is then snapped onto the epipolar line of the
target in j (the affine map is approximate, the epipolar constraint is exact). Pure arrays.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from itertools import islice

import cv2
import numpy as np

from peer.config import GuidanceConfig
from peer.geometry.ept import crossing_deg, orientation, point_side
from peer.geometry.fundamental import (
    GroupedDescriptors,
    TwoView,
    epipolar_lines,
    match_descriptors,
    match_grouped,
    two_view,
)
from sofa_store.features import Features

_DEFAULT = GuidanceConfig()


@dataclass(frozen=True)
class Located:
    """The target found in one photo."""

    point: np.ndarray  # (2,) pixels in the photo
    n_local: int  # local correspondences that agree with the affine map
    radius_px: float  # distance in I_d from the target to the farthest correspondence used
    residual_px: float  # median residual of the local affine fit, pixels in the photo
    snapped_px: float  # how far the epipolar snap moved the point, pixels
    similar: bool = False  # from a few matches' similarities (similar_consensus), not an affine fit
    line: np.ndarray | None = None  # (3,) the epipolar line in the photo it was snapped onto, if any
    leaf: bool = False  # no second line at an angle could pin it: kept, but the target goes no further from it


def locate_in_photo(
    target: np.ndarray,
    pair: TwoView,
    *,
    min_local: int,
    max_radius_px: float,
    seed: int,
    k_near: int = _DEFAULT.target_k_near,
    affine_px: float = _DEFAULT.target_affine_px,
    frames: tuple[Features, Features] | None = None,
    min_similar: int = 0,
    min_affine_inliers: int = 0,
    near_px: float = float("inf"),
    near_k: int = 0,
    min_scale_gap: float = 1.0,
    similar_tol: float = _DEFAULT.target_similar_tol,
    similar_min_tol_px: float = _DEFAULT.target_similar_min_tol_px,
) -> Located | None:
    """Map ``target`` (2,) pixels in image a into image b using the inliers of ``pair`` (a -> b).

    Uses the ``k_near`` inlier correspondences nearest to the target in a (only those within
    ``max_radius_px``); needs ``min_local`` of them to agree with a RANSAC affine (``affine_px``).
    When they are fewer (a close-up I_d against photos seen from 2-4x farther: a few matches on the
    target's surface) and ``frames`` (the Features of a and b) is given, ``similar_consensus`` of
    the nearest matches (at least ``min_similar`` agreeing) gives the point instead; the affine
    needs ``min_affine_inliers`` F inliers (an F with fewer is only trusted with that consensus).
    The point must have ``near_k`` of the correspondences used within ``near_px`` of it in b
    (``supported_near``); similarities agree within ``similar_tol`` of b's diagonal (at least
    ``similar_min_tol_px``). Pixels throughout; the defaults are GuidanceConfig's. Returns None
    when the target's neighbourhood is not matched in b (not visible or no texture).
    """
    t = np.asarray(target, np.float64).reshape(2)
    d = np.linalg.norm(pair.pts_a - t, axis=1)
    order = np.argsort(d)
    near = order[d[order] <= max_radius_px][: max(k_near, min_local)]
    A = mask = None
    if len(near) >= min_local and pair.n_inliers >= max(min_local, min_affine_inliers):
        src = pair.pts_a[near].astype(np.float32)
        dst = pair.pts_b[near].astype(np.float32)
        cv2.setRNGSeed(int(seed))
        A, mask = cv2.estimateAffine2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=affine_px,
                                       maxIters=2000, confidence=0.999)
    if A is None or mask is None or mask.ravel().astype(bool).sum() < min_local:
        if frames is None or min_similar <= 0 or not len(near):
            return None
        fa, fb = frames
        got = similar_consensus(t, pair.pts_a[near], pair.pts_b[near],
                                fa.scales[pair.idx_a[near]], fb.scales[pair.idx_b[near]],
                                fa.angles[pair.idx_a[near]], fb.angles[pair.idx_b[near]],
                                tol_px=max(similar_min_tol_px, similar_tol * float(np.hypot(fb.width, fb.height))),
                                min_agree=min_similar, min_scale_gap=min_scale_gap)
        if got is None:
            return None
        p, n, r = got
        line = epipolar_lines(pair.F, t[None])[0]
        dist = float(line[:2] @ p + line[2])
        q = p - dist * line[:2]
        if not supported_near(q, pair.pts_b[near], near_px, near_k):
            return None
        return Located(point=q, n_local=n, radius_px=r, residual_px=0.0, snapped_px=abs(dist), similar=True,
                       line=line)
    src = pair.pts_a[near].astype(np.float32)
    dst = pair.pts_b[near].astype(np.float32)
    m = mask.ravel().astype(bool)
    # Refit on the inliers with weights falling with the distance to the target (locality).
    A = _weighted_affine(src[m].astype(np.float64), dst[m].astype(np.float64), d[near][m])
    res = np.linalg.norm(src[m] @ A[:, :2].T + A[:, 2] - dst[m], axis=1)
    p = A[:, :2] @ t + A[:, 2]
    line = epipolar_lines(pair.F, t[None])[0]
    dist = float(line[:2] @ p + line[2])
    q = p - dist * line[:2]
    if not supported_near(q, dst[m], near_px, near_k):
        return None
    return Located(point=q, n_local=int(m.sum()), radius_px=float(d[near][m].max()),
                   residual_px=float(np.median(res)), snapped_px=abs(dist))


def supported_near(q: np.ndarray, pts_b: np.ndarray, near_px: float, k: int) -> bool:
    """Whether at least k of the correspondences used (pts_b (M, 2) px in image b) lie within
    near_px of the located point q (2,) in b. Measured in b: what is extrapolated there from
    matches farther off (another surface at another depth) lands 100-400 px along the epipolar
    line (park3, I_d's neighbourhood unmatched within 0.1 of the diagonal, matched beyond it)."""
    if k <= 0 or not np.isfinite(near_px):
        return True
    d = np.linalg.norm(np.asarray(pts_b, np.float64).reshape(-1, 2) - np.asarray(q, np.float64), axis=1)
    return bool(np.sum(d <= near_px) >= k)


def similar_consensus(
    t: np.ndarray, pa: np.ndarray, pb: np.ndarray, scale_a: np.ndarray, scale_b: np.ndarray,
    angle_a: np.ndarray, angle_b: np.ndarray, *, tol_px: float, min_agree: int, min_scale_gap: float = 1.0,
) -> tuple[np.ndarray, int, float] | None:
    """The target t (2,) px in a moved into b by each match alone: q_k = pb_k + s_k R_k (t - pa_k),
    s_k, R_k the match's SIFT scale ratio and rotation (a similarity per feature). pa, pb (M, 2) px,
    nearest to t first; scales (M,), angles (M,) degrees. Returns (median of the largest group of
    estimates within ``tol_px`` of each other, its size, farthest distance in a used) or None when
    fewer than ``min_agree`` agree: matches on other depths or objects disagree with each other.
    Also None unless the group's median scale ratio differs from 1 by ``min_scale_gap`` (either
    way): at about equal scales enough matches survive for the affine, which is more precise
    (herz-jesus guide case 06: 3.6% of the width by similarities vs 1.5% without them).
    """
    t = np.asarray(t, np.float64).reshape(2)
    s = np.asarray(scale_b, np.float64) / np.maximum(np.asarray(scale_a, np.float64), 1e-6)
    th = np.radians(np.asarray(angle_b, np.float64) - np.asarray(angle_a, np.float64))
    v = t - np.asarray(pa, np.float64)
    c, sn = np.cos(th), np.sin(th)
    # OpenCV SIFT angles grow clockwise on screen (atan2 in y-down pixels; measured: a 25 deg
    # counter-clockwise warp changes them by -25): the offset turns by the plain rotation matrix
    q = np.asarray(pb, np.float64) + s[:, None] * np.c_[c * v[:, 0] - sn * v[:, 1], sn * v[:, 0] + c * v[:, 1]]
    if len(q) < min_agree:
        return None
    dq = np.linalg.norm(q[:, None] - q[None], axis=2)
    close = dq <= tol_px
    counts = close.sum(axis=1)
    best = int(np.argmax(counts))  # the first (nearest) of the largest groups
    if counts[best] < min_agree:
        return None
    grp = np.flatnonzero(close[best])
    ratio = float(np.median(s[grp]))
    if max(ratio, 1.0 / max(ratio, 1e-9)) < min_scale_gap:
        return None
    dist = np.linalg.norm(np.asarray(pa, np.float64)[grp] - t, axis=1)
    return np.median(q[grp], axis=0), int(len(grp)), float(dist.max())


def _weighted_affine(src: np.ndarray, dst: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Weighted least-squares affine (2, 3) src -> dst, weight 1 / (1 + (dist / median)^2)."""
    s = max(float(np.median(dist)), 1.0)
    w = 1.0 / (1.0 + (dist / s) ** 2)
    X = np.c_[src, np.ones(len(src))] * np.sqrt(w)[:, None]
    Y = dst * np.sqrt(w)[:, None]
    sol, *_ = np.linalg.lstsq(X, Y, rcond=None)
    return sol.T


def locate_local(
    point: np.ndarray,
    kp_a: np.ndarray,
    desc_a: np.ndarray,
    kp_b: np.ndarray,
    desc_b: np.ndarray,
    *,
    radius_px: float,
    min_local: int,
    ratio: float = _DEFAULT.propagate_ratio,
    k_near: int = _DEFAULT.target_k_near,
    affine_px: float = _DEFAULT.target_affine_px,
    seed: int = _DEFAULT.seed,
    shape_a: tuple[np.ndarray, np.ndarray] | None = None,
    shape_b: tuple[np.ndarray, np.ndarray] | None = None,
    min_similar: int = 0,
    similar_tol_px: float = 12.0,
    near_px: float = float("inf"),
    near_k: int = 0,
    min_scale_gap: float = 1.0,
    match_sel: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray] | None] | None = None,
) -> Located | None:
    """Map ``point`` (2,) of image a into image b from descriptor matches of a's features near it.

    Only a's features within ``radius_px`` of the point are matched against all of b (cheap, and
    local: the neighbourhood of the target is what must be seen in b). A RANSAC affine fitted to
    the ``k_near`` nearest matches moves the point; None when fewer than ``min_local`` agree.
    With ``shape_a``/``shape_b`` ((scales (N,), angles (N,) degrees) of the features of a and b)
    and ``min_similar`` > 0, fewer matches may do: ``similar_consensus`` of the nearest ones.
    ``match_sel(rows)``: a faster matcher of those rows of a against b (e.g. within coarse tree
    nodes), returning (positions in rows, rows of b) like ``match_descriptors``, or None (exact).
    Pixels throughout; the defaults are GuidanceConfig's.
    """
    p = np.asarray(point, np.float64).reshape(2)
    d = np.linalg.norm(np.asarray(kp_a, np.float64) - p, axis=1)
    sim = min_similar > 0 and shape_a is not None and shape_b is not None
    least = min(min_local, min_similar) if sim else min_local
    sel = np.flatnonzero(d <= radius_px)
    if len(sel) < least:
        return None
    got = match_sel(sel) if match_sel is not None else None
    ia, ib = got if got is not None else match_descriptors(desc_a[sel], desc_b, ratio=ratio, mutual=False)
    if len(ia) < least:
        return None
    ia = sel[ia]
    order = np.argsort(d[ia])[: max(3 * k_near, min_local)]
    src = np.asarray(kp_a, np.float64)[ia[order]]
    dst = np.asarray(kp_b, np.float64)[ib[order]]
    dd = d[ia[order]]
    fit = None
    if len(src) >= min_local:
        fit = _fit_local_affine(src, dst, dd, k_near=k_near, min_local=min_local, affine_px=affine_px, seed=seed)
    if fit is None:
        if not sim:
            return None
        a_, b_ = ia[order][:k_near], ib[order][:k_near]
        got = similar_consensus(p, src[:k_near], dst[:k_near], shape_a[0][a_], shape_b[0][b_], shape_a[1][a_],
                                shape_b[1][b_], tol_px=similar_tol_px, min_agree=min_similar,
                                min_scale_gap=min_scale_gap)
        if got is None:
            return None
        q, n, r = got
        if not supported_near(q, dst[:k_near], near_px, near_k):
            return None
        return Located(point=q, n_local=n, radius_px=r, residual_px=0.0, snapped_px=0.0, similar=True)
    A, idx, n_inliers, res = fit
    q = A[:, :2] @ p + A[:, 2]
    if not supported_near(q, dst[idx], near_px, near_k):
        return None
    return Located(point=q, n_local=n_inliers, radius_px=float(dd[idx].max()),
                   residual_px=float(np.median(res)), snapped_px=0.0)


def _fit_local_affine(
    src: np.ndarray, dst: np.ndarray, dist: np.ndarray, *, k_near: int, min_local: int, affine_px: float, seed: int
) -> tuple[np.ndarray, np.ndarray, int, np.ndarray] | None:
    """RANSAC affine src (M, 2) -> dst (M, 2) px, sorted nearest-first (dist (M,) px to the target),
    refined on the k_near nearest inliers. Returns (A (2, 3), those rows, inlier count, their
    residuals px) or None when fewer than min_local agree."""
    cv2.setRNGSeed(int(seed))
    A, mask = cv2.estimateAffine2D(src.astype(np.float32), dst.astype(np.float32), method=cv2.RANSAC,
                                   ransacReprojThreshold=affine_px, maxIters=2000, confidence=0.999)
    if A is None or mask is None:
        return None
    m = mask.ravel().astype(bool)
    if m.sum() < min_local:
        return None
    # Keep the k_near nearest agreeing matches: locality matters more than count.
    idx = np.flatnonzero(m)[:k_near]
    A = _weighted_affine(src[idx], dst[idx], dist[idx])
    res = np.linalg.norm(src[idx] @ A[:, :2].T + A[:, 2] - dst[idx], axis=1)
    return A, idx, int(m.sum()), res


def locate_from_pairs(
    target: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    *,
    min_local: int,
    seed: int,
    k_near: int = _DEFAULT.target_k_near,
    affine_px: float = _DEFAULT.target_words_affine_px,
    near_px: float = float("inf"),
    near_k: int = 0,
) -> Located | None:
    """Map ``target`` (2,) by a RANSAC affine fitted to correspondences src (M, 2) -> dst (M, 2).

    Used with the observations of the visual words near the target (the paper's B_T, made local):
    every photo holding those words gets the target without a chain of photo-to-photo hops.
    """
    t = np.asarray(target, np.float64).reshape(2)
    src = np.asarray(src, np.float64).reshape(-1, 2)
    dst = np.asarray(dst, np.float64).reshape(-1, 2)
    if len(src) < min_local:
        return None
    d = np.linalg.norm(src - t, axis=1)
    order = np.argsort(d)[: 3 * k_near]
    src, dst, d = src[order], dst[order], d[order]
    fit = _fit_local_affine(src, dst, d, k_near=k_near, min_local=min_local, affine_px=affine_px, seed=seed)
    if fit is None:
        return None
    A, idx, _, res = fit
    q = A[:, :2] @ t + A[:, 2]
    if not supported_near(q, dst[idx], near_px, near_k):
        return None
    return Located(point=q, n_local=int(len(idx)), radius_px=float(d[idx].max()),
                   residual_px=float(np.median(res)), snapped_px=0.0)


Check = Callable[[str, str, np.ndarray, np.ndarray], "np.ndarray | None"]


def epipolar_check(pair: TwoView, p_a: np.ndarray, p_b: np.ndarray, tol_px: float) -> np.ndarray | None:
    """Whether p_b (2,) in image b can be the scene point seen at p_a (2,) in image a, by the
    geometry of ``pair`` (a -> b): within ``tol_px`` of the epipolar line of p_a and in front of
    camera b by the oriented epipolar constraint (the F's inliers fix its sign). Returns p_b
    snapped onto the line, or None. A local appearance match alone is not enough: repeated
    textures (a tiled wall, a row of arches) give affine-consistent matches on the wrong object.
    """
    pa = np.asarray(p_a, np.float64).reshape(2)
    pb = np.asarray(p_b, np.float64).reshape(2)
    line = epipolar_lines(pair.F, pa[None])[0]
    dist = float(line[:2] @ pb + line[2])
    if not abs(dist) <= tol_px:
        return None
    sign, agree = orientation(pair.F, pair.pts_a, pair.pts_b)
    if sign == 0.0 or agree < 0.75 or point_side(pair.F, sign, pa, pb) <= 0.0:
        return None
    return pb - dist * line[:2]


def _checked(loc: Located | None, check: Check | None, src: str, dst: str, p_src: np.ndarray,
             root: tuple[str, np.ndarray] | None = None,
             others: list[tuple[str, np.ndarray]] | None = None, max_refs: int = _DEFAULT.check_max_refs,
             pin_deg: float = 0.0) -> Located | None:
    """loc checked against the photo it came from and, when given, against the root photo (the
    target's most reliable observation): one epipolar line leaves the point free along it, and
    hop after hop the error along the lines would add up; two lines at an angle pin it down.
    When the check can tell which photo pairs have a geometry (``check.has_geometry(a, b)``) and
    the root has none with ``dst`` (seen from too far apart: on park1 the photos near Bob's seat
    share no reliable F with I_d 40 m away), the other lines come from ``others`` (photos already
    holding the target, most reliable first): of the first ``max_refs`` with a geometry to ``dst``,
    at least one and at least as many must agree as disagree. Not the first alone: two photos
    matched to I_d on the same look-alike texture agree with each other; not all: one wrong
    reference would then refuse every right location after it.

    ``pin_deg`` > 0: the second line must also cross the first at ``pin_deg`` or more
    (``check.line(a, b, p_a)`` gives the lines). Photos along a path towards the target see nearly
    the same epipolar line from every other photo: on park3 a 3-match hop 876 px off (the target
    not even in that photo) lay within 8 px of three lines crossing at 0.7-2.4 degrees, and 10 more
    photos were carried from it; on park2 an affine hop of 15 matches slid 81 px along its two
    lines, and 8 more photos followed it. An affine fit that no reference at such an angle can pin
    is kept by the lines it has, as a ``leaf``: it may support a transfer, but the target goes no
    further from it (refusing those left park3 pair 0's first final answer without supports)."""
    if loc is None or check is None:
        return loc
    q = check(src, dst, np.asarray(p_src, np.float64), loc.point)
    if q is None:
        return None
    line = getattr(check, "line", None)
    need_pin = pin_deg > 0 and line is not None
    first = line(src, dst, np.asarray(p_src, np.float64)) if need_pin else None

    def pins(ref: tuple[str, np.ndarray]) -> bool:
        return not need_pin or crossing_deg(first, line(ref[0], dst, np.asarray(ref[1], np.float64))) >= pin_deg

    geom = getattr(check, "has_geometry", None)
    pinned = not need_pin
    if root is not None and root[0] not in (src, dst):
        if geom is None or geom(root[0], dst):
            q2 = check(root[0], dst, np.asarray(root[1], np.float64), q)
            if q2 is None:
                return None
            q = q2  # on the root's line (the exact observation)
            pinned = pinned or pins(root)
            if geom is None and not pinned:
                return None
        elif geom is not None:
            pinned = False  # the second line must come from the others
    if not pinned and geom is not None:
        skip = {src, dst} | ({root[0]} if root is not None else set())
        # lazily: each candidate reference may cost a photo-photo F
        refs = list(islice((r for r in (others or []) if r[0] not in skip and geom(r[0], dst) and pins(r)), max_refs))
        if not refs and need_pin and not loc.similar:
            # an affine fit that nothing can pin: kept as by the lines it has, but as a leaf
            got = _checked(loc, check, src, dst, p_src, root, others, max_refs, 0.0)
            return None if got is None else replace(got, leaf=True)
        q = _voted(check, refs, dst, q)
        if q is None:
            return None  # no second line (the point is free along the first), or outvoted
    elif not pinned:
        return None
    return replace(loc, point=np.asarray(q, np.float64), snapped_px=float(np.linalg.norm(q - loc.point)))


def _voted(check: Check, refs: list[tuple[str, np.ndarray]], dst: str, q: np.ndarray) -> np.ndarray | None:
    """q (2,) in photo dst checked by the lines of refs ((photo, target pixel), each with a
    geometry to dst): at least one and at least as many must agree as disagree. Returns q on the
    first agreeing line, or None."""
    votes = [check(r[0], dst, np.asarray(r[1], np.float64), q) for r in refs]
    agree = [v for v in votes if v is not None]
    if not agree or len(agree) < len(votes) - len(agree):
        return None
    return agree[0]


def pinned_direct(direct: dict[str, Located], check: Check, root: str, pin_deg: float,
                  max_refs: int = _DEFAULT.check_max_refs) -> dict[str, Located]:
    """The photos matched to I_d (``root``) directly, without those located by a few matches'
    similarities that no second line pins down. Such a point was only snapped onto I_d's line
    (``Located.line``) and is free along it: on park2 an occluded target 3-6 matches placed 136 px
    along the line was the seed of 19 wrong locations. Its second lines come from the other
    direct photos (affine fits first) with a geometry to it crossing I_d's line at ``pin_deg`` or
    more; the vote of ``_voted``."""
    geom, line = getattr(check, "has_geometry", None), getattr(check, "line", None)
    if geom is None or line is None or pin_deg <= 0:
        return direct
    order = sorted(direct.items(), key=lambda kv: (kv[1].similar, -kv[1].n_local, kv[0]))
    out = dict(direct)
    for pid, loc in order:
        if not loc.similar or pid == root or loc.line is None:
            continue
        refs = list(islice(((r, rl.point) for r, rl in order if r not in (pid, root) and r in out and geom(r, pid)
                            and crossing_deg(loc.line, line(r, pid, rl.point)) >= pin_deg), max_refs))
        q = _voted(check, refs, pid, loc.point)
        if q is None:
            del out[pid]
        else:
            out[pid] = replace(loc, point=q, snapped_px=loc.snapped_px + float(np.linalg.norm(q - loc.point)))
    return out


def propagate(
    located: dict[str, Located],
    features: dict[str, tuple[np.ndarray, np.ndarray]],
    *,
    min_local: int,
    radius_px: float,
    affinity: Callable[[str, str], float] | None = None,
    max_hops: int = 3,
    max_attempts: int | None = None,
    seed: int = _DEFAULT.seed,
    check: Check | None = None,
    min_similar: int = 0,
    similar_tol_px: float = 12.0,
    near_px: float = float("inf"),
    near_k: int = 0,
    min_scale_gap: float = 1.0,
    match: Callable[[str, str, np.ndarray], tuple[np.ndarray, np.ndarray] | None] | None = None,
    pin_deg: float = 0.0,
    start: dict[str, tuple[Located, int]] | None = None,
    max_refs: int = _DEFAULT.check_max_refs,
    ratio: float = _DEFAULT.propagate_ratio,
    k_near: int = _DEFAULT.target_k_near,
) -> dict[str, tuple[Located, int]]:
    """Carry the target from the photos where it was found to the other photos, edge by edge.

    ``located``: photo id -> the target found directly from I_d (hop 0). ``features``: photo id ->
    (keypoints (N, 2), descriptors (N, D) float32) of every candidate photo. ``affinity(a, b)``:
    how alike two photos are (e.g. shared SOFA words); the target always moves along the most alike
    pair (located, not located) first, like a maximum spanning tree grown from the seeds, so that
    it crosses a wide baseline in several short steps: a single long jump lands on the wrong arch
    of a repeated facade. Without ``affinity`` the local match count decides. ``check(j, k, p_j,
    p_k)`` (e.g. ``epipolar_check`` with the two photos' F) accepts a hop from j to k or rejects it
    (None); it returns the point to keep. ``match(j, k, rows)``: the ``match_sel`` of
    ``locate_local`` for a hop from j to k. ``pin_deg``: see ``_checked``. ``start``: photo id ->
    (Located, hops) already carried (a later call carries on from them; ``located`` stays the
    root). Returns photo id -> (Located, hops). Like a visual word tracked across the store, this
    reaches photos that share no view with I_d.
    """
    out: dict[str, tuple[Located, int]] = {k: (v, 0) for k, v in located.items()}
    out.update({k: v for k, v in (start or {}).items() if k not in out})
    root = None
    if located:
        r = max(sorted(located), key=lambda k: located[k].n_local)  # I_d itself when it is a store photo
        root = (r, located[r].point)
    todo = [p for p in sorted(features) if p not in out]
    budget = 3 * len(todo) if max_attempts is None else max_attempts
    # (keypoints, descriptors[, scales, angles]) per photo: with the last two, few matches may do
    shape = {k: (v[2], v[3]) if len(v) >= 4 else None for k, v in features.items()}
    sim = dict(min_similar=min_similar, similar_tol_px=similar_tol_px, near_px=near_px, near_k=near_k,
               min_scale_gap=min_scale_gap, ratio=ratio, k_near=k_near)
    tried: set[tuple[str, str]] = set()
    aff = affinity or (lambda a, b: 0.0)
    while todo and budget > 0:
        best = None
        for k in todo:
            for j, (_loc, hop) in out.items():
                if hop >= max_hops or (k, j) in tried or j not in features or _loc.leaf:
                    continue
                key = (aff(k, j), -hop, j, k)
                if best is None or key > best[0]:
                    best = (key, k, j)
        if best is None:
            break
        _, k, j = best
        tried.add((k, j))
        budget -= 1
        src, hop = out[j]
        ka, da = features[j][:2]
        kb, db = features[k][:2]
        got = locate_local(src.point, ka, da, kb, db, radius_px=radius_px, min_local=min_local, seed=seed,
                           shape_a=shape[j], shape_b=shape[k], match_sel=_sel(match, j, k), **sim)
        got = _checked(got, check, j, k, src.point, root, _refs(out), max_refs, pin_deg)
        if got is not None:
            out[k] = (got, hop + 1)
            todo.remove(k)
    # What the short steps did not reach: one direct jump from the best-found photos (fewest hops,
    # most local agreement), for photos seen from far off the chain.
    roots = [(k, v) for k, v in out.items() if not v[0].leaf]  # not from leaves: nothing pinned them
    sources = sorted(roots, key=lambda kv: (kv[1][1], -kv[1][0].n_local))[:3]
    for k in list(todo):
        best_loc: tuple[Located, int] | None = None
        for j, (src, hop) in sources:
            if (k, j) in tried or j not in features:
                continue
            got = locate_local(src.point, *features[j][:2], *features[k][:2], radius_px=radius_px,
                               min_local=min_local, seed=seed, shape_a=shape[j], shape_b=shape[k],
                               match_sel=_sel(match, j, k), **sim)
            got = _checked(got, check, j, k, src.point, root, _refs(out), max_refs, pin_deg)
            if got is not None and (best_loc is None or got.n_local > best_loc[0].n_local):
                best_loc = (got, hop + 1)
        if best_loc is not None:
            out[k] = best_loc
            todo.remove(k)
    return out


def _coarse_matcher(photos: dict[str, Features], cfg: GuidanceConfig):
    """match(j, k, rows) for ``propagate``: photo j's rows (target neighbourhood) matched against
    photo k within shared coarse vocabulary-tree nodes (j's rows by their node, k's features by
    their ``cfg.coarse_view_nodes`` nearest), as the view is linked in a step: several times faster
    than exact matching, the same matches but for a few near node borders. None (exact matching)
    without coarse nodes (photos not from peer.guidance.link.index_features) or when turned off."""
    if not cfg.coarse_match:
        return None

    def match(j: str, k: str, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        fj, fk = photos.get(j), photos.get(k)
        coarse = getattr(fj, "coarse", None)
        if coarse is None or getattr(fk, "coarse", None) is None or not len(rows):
            return None
        a = GroupedDescriptors.build(fj.descriptors_float()[rows], fj.nodes(1)[rows], len(coarse.centroids))
        return match_grouped(a, fk.layout(cfg.coarse_view_nodes, keep=False), ratio=cfg.propagate_ratio, mutual=False)

    return match


def _sel(match, j: str, k: str):
    return None if match is None else (lambda rows: match(j, k, rows))


def _refs(out: dict[str, tuple[Located, int]]) -> list[tuple[str, np.ndarray]]:
    """(photo id, target pixel) of the photos holding the target, fewest hops and most local
    agreement first: the references a carried target is checked against."""
    return [(k, v[0].point) for k, v in sorted(out.items(), key=lambda kv: (kv[1][1], -kv[1][0].n_local, kv[0]))
            if not v[0].leaf]


def locate_targets(dest: Features, target: np.ndarray, photos: dict[str, Features], ids: list[str],
                   **kw) -> dict[str, tuple[np.ndarray, float]]:
    """Where the target lies in each store photo: photo id -> (pixel (2,), weight in (0, 1]);
    see ``carry_targets`` (same arguments)."""
    return carry_targets(dest, target, photos, ids, **kw).points()


def carry_targets(
    dest: Features,
    target: np.ndarray,
    photos: dict[str, Features],
    ids: list[str],
    *,
    dest_photo_id: str | None = None,
    config: GuidanceConfig | None = None,
    affinity: Callable[[str, str], float] | None = None,
    word_pairs: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
    check: Check | None = None,
) -> TargetCarrier:
    """Where the target lies in each store photo (``TargetCarrier.points``: photo id -> (pixel
    (2,), weight in (0, 1])).

    dest: features of I_d; target: (2,) pixels in I_d; photos: features of the candidate photos
    ``ids`` (best overlap with I_d first). When I_d is itself a store photo (``dest_photo_id``) the
    target is exact there. Photos matched to I_d by a reliable F get the target by
    ``locate_in_photo`` (hop 0); the rest get it carried from those (``propagate``). Weight falls
    with hops and rises with local agreement. ``check`` (see ``propagate``) verifies every location
    carried photo to photo, and those from I_d's words when I_d is a store photo.
    """
    cfg = config or _DEFAULT
    t = np.asarray(target, np.float64).reshape(2)
    if not (np.all(np.isfinite(t))):
        raise ValueError(f"target must be a finite pixel, got {target}")
    dd = dest.descriptors_float()
    diag = float(np.hypot(dest.width, dest.height))
    direct: dict[str, Located] = {}
    for pid in ids[: cfg.target_max_photos]:
        f = photos[pid]
        if pid == dest_photo_id:
            direct[pid] = Located(point=t.copy(), n_local=10**6, radius_px=0.0, residual_px=0.0,
                                  snapped_px=0.0)
            continue
        sim = cfg.target_min_similar > 0
        pair = two_view(dest.keypoints, dd, f.keypoints, f.descriptors_float(), ratio=cfg.ratio,
                        threshold_px=cfg.f_threshold_px, seed=cfg.seed,
                        min_inliers=min(cfg.target_min_f_inliers, cfg.target_min_f_inliers_similar)
                        if sim else cfg.target_min_f_inliers)
        if pair is None:
            continue
        loc = locate_in_photo(t, pair, min_local=cfg.target_min_local,
                              max_radius_px=cfg.target_radius * diag, seed=cfg.seed, k_near=cfg.target_k_near,
                              affine_px=cfg.target_affine_px, similar_tol=cfg.target_similar_tol,
                              similar_min_tol_px=cfg.target_similar_min_tol_px,
                              frames=(dest, f) if sim else None, min_similar=cfg.target_min_similar,
                              min_affine_inliers=cfg.target_min_f_inliers, near_k=cfg.target_near_k,
                              min_scale_gap=cfg.target_similar_scale_gap,
                              near_px=cfg.target_near_share * float(np.hypot(f.width, f.height)))
        if loc is not None:
            direct[pid] = loc
    # Photos holding the words seen near the target in I_d: the target from those words (hop 0)
    for pid, (src, dst) in sorted((word_pairs or {}).items()):
        if pid in direct or pid not in photos:
            continue
        f = photos[pid]
        loc = locate_from_pairs(t, src, dst, min_local=cfg.target_min_local, seed=cfg.seed, k_near=cfg.target_k_near,
                                affine_px=cfg.target_words_affine_px, near_k=cfg.target_near_k,
                                near_px=cfg.target_near_share * float(np.hypot(f.width, f.height)))
        if dest_photo_id is not None:
            loc = _checked(loc, check, dest_photo_id, pid, t, max_refs=cfg.check_max_refs)
        if loc is not None:
            direct[pid] = loc
    if check is not None and (dest_photo_id is not None or cfg.target_pin_image_dest):
        # also when I_d is an image (a guide case's crop): entry-p10 case_03, photo 0007 placed it
        # by 4 matches' similarities 969 px along I_d's line, within 1 px of the 7 other direct
        # photos' lines (all near parallel to it), and 0008 took it from there
        direct = pinned_direct(direct, check, dest_photo_id or "", cfg.target_pin_deg, cfg.check_max_refs)
    carrier = TargetCarrier(direct, photos, cfg, affinity, check)
    carrier.extend(ids)
    return carrier


class TargetCarrier:
    """The target carried from the photos where it was found from I_d (``direct``, hop 0) to other
    store photos (``located``: photo id -> (Located, hops)); ``extend`` carries it on to more
    photos later (the session does so for the photos a new view overlaps). ``photos``: Features of
    every photo tried so far (shared with ``check``, which looks photos up in it)."""

    def __init__(self, direct: dict[str, Located], photos: dict[str, Features], cfg: GuidanceConfig,
                 affinity: Callable[[str, str], float] | None, check: Check | None) -> None:
        self.direct, self.photos, self.cfg = direct, photos, cfg
        self.affinity, self.check = affinity, check
        self.located: dict[str, tuple[Located, int]] = {}
        self.tried: set[str] = set()  # photos the target was carried (or tried to be carried) to
        self._feats: dict[str, tuple] = {}

    def extend(self, ids: list[str], max_hops: int | None = None) -> list[str]:
        """Carry the target on to the photos ``ids`` (their Features in ``self.photos``), from every
        photo holding it; returns the ids newly holding it."""
        cfg = self.cfg
        new = [p for p in ids if p not in self.tried]
        self.tried.update(new)
        for pid in new:
            f = self.photos[pid]
            self._feats[pid] = (f.keypoints.astype(np.float64), f.descriptors_float(), f.scales, f.angles)
        keep = set(self.located) | set(self.direct) | set(new)
        feats = {p: self._feats[p] for p in keep if p in self._feats}
        # lengths relative to the median diagonal of these photos (none: nothing to carry to)
        diags = [np.hypot(self.photos[p].width, self.photos[p].height) for p in feats]
        d = float(np.median(diags)) if diags else 0.0
        # a hop by few matches' similarities only when it can be checked (two epipolar lines)
        sim = cfg.target_min_similar if self.check is not None else 0
        before = set(self.located)
        self.located = propagate(
            self.direct, feats, affinity=self.affinity, min_local=cfg.propagate_min_local,
            radius_px=cfg.target_radius * d,
            max_hops=cfg.propagate_rounds if max_hops is None else max_hops, seed=cfg.seed,
            check=self.check, match=_coarse_matcher(self.photos, cfg), min_similar=sim,
            similar_tol_px=cfg.target_similar_tol * d, near_k=cfg.target_near_k,
            min_scale_gap=cfg.target_similar_scale_gap,
            near_px=cfg.target_near_share * d, pin_deg=cfg.target_pin_deg,
            start=self.located, max_refs=cfg.check_max_refs, ratio=cfg.propagate_ratio, k_near=cfg.target_k_near)
        return sorted(set(self.located) - before)

    def sources(self) -> list[str]:
        """The photos holding the target that it may be carried on from (not leaves)."""
        return [p for p, (loc, _h) in self.located.items() if not loc.leaf]

    def points(self) -> dict[str, tuple[np.ndarray, float]]:
        """Photo id -> (pixel (2,), weight in (0, 1]): weight falls with hops and rises with local
        agreement."""
        out: dict[str, tuple[np.ndarray, float]] = {}
        for pid, (loc, hop) in self.located.items():
            agree = min(1.0, loc.n_local / 16.0)
            out[pid] = (loc.point, agree / (1.0 + 0.5 * hop))
        return out
