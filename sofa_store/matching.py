"""Descriptor matching and robust fundamental matrices: the one module every part takes them from.

The store's word cleaning and bridges (``words``, ``bridge``), the phone's guidance
(``peer.geometry.fundamental`` re-exports these names) and ``simulations.match_quality`` all match
here. Their matchers differ on purpose, and each difference is a parameter (fields of
``MatchConfig``), never a silent change:

- ``matcher``: how nearest neighbours and the ratio test are computed. The three ways round
  floating point differently, so each caller keeps the one it has always used and gets exactly its
  former matches (see ``Matcher``).
- ``ratio``: Lowe's ratio test, nearest distance < ratio x second-nearest distance (a -> b).
- ``mutual``: a must also be the nearest neighbour of its match in b (drops many-to-one matches).
- ``ratio_both_ways``: with ``mutual``, b's nearest must pass the ratio test too (the bridges).
- ``threshold_px``, ``confidence``, ``max_iters``, ``min_inliers``, ``seed``: the robust F fit
  (OpenCV USAC MAGSAC++ in place of the paper's BEEM).

Shapes and units: descriptors (N, 128) float32 (unit-norm RootSIFT from ``Features.descriptors_float``,
or raw SIFT for ``Matcher.OPENCV_BF``); keypoints (N, 2) pixels x, y; matches are index arrays
(M,) int64 into a and b; F (3, 3) with x_b^T F x_a = 0 (x_a in image a, x_b in image b), so the
epipolar line in b of a point of a is ``F @ [x_a, 1]``. Pure arrays in, arrays out (cv2 for the
brute-force matcher and the robust fit).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import cv2
import numpy as np


class Matcher(enum.Enum):
    """How the nearest and second-nearest descriptors are found and the ratio test is computed."""

    # exact L2 by one BLAS product per block of rows (any norms), ratio test on squared distances
    # (the phone's guidance: several times faster than cv2.BFMatcher, same neighbours)
    EXACT_L2 = "exact_l2"
    # one dense product of unit-norm descriptors, distance sqrt(2 - 2 a.b), ratio test on distances
    # (the store's bridges)
    UNIT_DOT = "unit_dot"
    # OpenCV's cv2.BFMatcher(NORM_L2).knnMatch(k=2), ratio test on its distances (match_quality)
    OPENCV_BF = "opencv_bf"


@dataclass(frozen=True)
class MatchConfig:
    """Defaults of matching and of the robust F fit, one place for each (the values guidance has
    always used: the former keyword defaults of ``peer.geometry.fundamental``); callers pass their
    own values of the fields they set differently (the store from ``StoreConfig``, guidance from
    ``GuidanceConfig``, ``match_quality`` from its constants)."""

    matcher: Matcher = Matcher.EXACT_L2  # nearest-neighbour search and ratio-test arithmetic
    ratio: float = 0.8  # Lowe's ratio test: nearest < ratio x second-nearest descriptor distance
    mutual: bool = True  # a must be the nearest neighbour of its match in b (cross check)
    ratio_both_ways: bool = False  # with mutual: b's nearest passes the ratio test too
    threshold_px: float = 1.5  # MAGSAC++ threshold on the epipolar (Sampson) error, pixels
    confidence: float = 0.999  # MAGSAC++ confidence
    max_iters: int = 5000  # MAGSAC++ iterations at most
    min_inliers: int = 15  # fewer F inliers (or putative matches, or 8) than this: no F
    seed: int | None = 0  # cv2.setRNGSeed before each fit; None leaves OpenCV's global RNG as it is


DEFAULT = MatchConfig()

_BLOCK = 1024  # query rows per distance block of EXACT_L2 (1024 x 4000 float32 = 16 MB)
_UNIT_TOL = 1e-6  # half squared norms within this of each other count as one constant (unit rows)


@dataclass(frozen=True)
class TwoView:
    """A robust F between image a and image b with its inlier correspondences."""

    F: np.ndarray  # (3, 3) with x_b^T F x_a = 0, unit Frobenius norm
    idx_a: np.ndarray  # (M,) int64 feature indices in a of the inlier correspondences
    idx_b: np.ndarray  # (M,) int64 feature indices in b of the inlier correspondences
    pts_a: np.ndarray  # (M, 2) float64 inlier pixels in a
    pts_b: np.ndarray  # (M, 2) float64 inlier pixels in b
    n_putative: int  # correspondences given to MAGSAC

    @property
    def n_inliers(self) -> int:
        return int(len(self.idx_a))


def _empty() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(0, np.int64), np.zeros(0, np.int64)


# --- descriptor matching --------------------------------------------------------------------------


def match_descriptors(
    desc_a: np.ndarray,
    desc_b: np.ndarray,
    *,
    ratio: float = DEFAULT.ratio,
    mutual: bool = DEFAULT.mutual,
    ratio_both_ways: bool = DEFAULT.ratio_both_ways,
    matcher: Matcher = DEFAULT.matcher,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-neighbour descriptor matches a -> b that pass Lowe's ratio test.

    desc_a (N, D), desc_b (M, D) float32 (unit-norm for ``Matcher.UNIT_DOT``). Returns index arrays
    (K,), (K,) int64, sorted by a; empty when either side has fewer than 2 rows (no second
    neighbour for the ratio test). Supported: EXACT_L2 and UNIT_DOT with or without ``mutual``,
    ``ratio_both_ways`` (needs ``mutual``) with UNIT_DOT, OPENCV_BF without ``mutual``.
    """
    if ratio_both_ways and not (mutual and matcher is Matcher.UNIT_DOT):
        raise ValueError("ratio_both_ways needs mutual=True and Matcher.UNIT_DOT")
    if mutual and matcher is Matcher.OPENCV_BF:
        raise ValueError("Matcher.OPENCV_BF has no mutual check")
    if len(desc_a) < 2 or len(desc_b) < 2:
        return _empty()
    if matcher is Matcher.EXACT_L2:
        return _match_exact_l2(desc_a, desc_b, ratio, mutual)
    if matcher is Matcher.UNIT_DOT:
        return _match_unit_dot(desc_a, desc_b, ratio, mutual, ratio_both_ways)
    return _match_opencv_bf(desc_a, desc_b, ratio)


def _match_exact_l2(
    desc_a: np.ndarray, desc_b: np.ndarray, ratio: float, mutual: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Matcher.EXACT_L2: desc_a (N, D), desc_b (M, D), N, M >= 2. Index arrays (K,), (K,) sorted by a."""
    desc_a = np.ascontiguousarray(desc_a, np.float32)
    desc_b = np.ascontiguousarray(desc_b, np.float32)
    # Exact brute force by one BLAS product per block of rows: |a - b|^2 = |a|^2 + |b|^2 - 2 a.b, so
    # the nearest b of a row maximises a.b - |b|^2 / 2 (|a|^2 is added back to the two best only).
    # The same nearest neighbours as cv2.BFMatcher(NORM_L2), several times faster.
    na = np.einsum("ij,ij->i", desc_a, desc_a)
    half_nb = 0.5 * np.einsum("ij,ij->i", desc_b, desc_b)
    best = np.empty(len(desc_a), np.int64)
    s1 = np.empty(len(desc_a), np.float32)
    s2 = np.empty(len(desc_a), np.float32)
    for s in range(0, len(desc_a), _BLOCK):
        e = min(s + _BLOCK, len(desc_a))
        D = desc_a[s:e] @ desc_b.T
        D -= half_nb[None, :]
        r = np.arange(e - s)
        i1 = D.argmax(axis=1)
        best[s:e] = i1
        s1[s:e] = D[r, i1]
        D[r, i1] = -np.inf
        s2[s:e] = D.max(axis=1)
    d1 = np.maximum(na - 2.0 * s1, 0.0)
    d2 = np.maximum(na - 2.0 * s2, 0.0)
    # ratio test on distances, squared: d1 < ratio d2  <=>  d1^2 < ratio^2 d2^2
    keep = d1 < (ratio * ratio) * d2
    ia_arr = np.flatnonzero(keep).astype(np.int64)
    ib_arr = best[keep]
    if mutual and len(ia_arr):
        back_idx = _nearest(desc_b[ib_arr], desc_a, 0.5 * na)
        keep = back_idx == ia_arr
        ia_arr, ib_arr = ia_arr[keep], ib_arr[keep]
    return ia_arr, ib_arr


def _nearest(q: np.ndarray, train: np.ndarray, half_nt: np.ndarray) -> np.ndarray:
    """Index (K,) of the nearest row of train (N, D) to each row of q (K, D); half_nt (N,) = |train|^2 / 2."""
    out = np.empty(len(q), np.int64)
    for s in range(0, len(q), _BLOCK):
        e = min(s + _BLOCK, len(q))
        D = q[s:e] @ train.T
        D -= half_nt[None, :]
        out[s:e] = D.argmax(axis=1)  # |q|^2 is constant per row: not needed for the nearest
    return out


def _unit_distance(sim: np.ndarray) -> np.ndarray:
    """Euclidean distance of unit vectors from their dot products (same shape)."""
    return np.sqrt(np.maximum(0.0, 2.0 - 2.0 * sim))


def _match_unit_dot(
    da: np.ndarray, db: np.ndarray, ratio: float, mutual: bool, ratio_both_ways: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Matcher.UNIT_DOT: unit-norm da (Na, D), db (Nb, D), Na, Nb >= 2. Index arrays (M,), (M,) sorted by a."""
    sim = da @ db.T
    na, nb = sim.shape
    r, c = np.arange(na), np.arange(nb)
    ab = np.argmax(sim, axis=1)
    s1a = sim[r, ab]
    # the two largest products of each row (and column): the largest, then the largest once it is
    # masked out (a tie between them fails the ratio test, so which of tied entries argmax picked
    # never matters); this is what a partial sort gives, without its copies of the whole product
    if mutual:
        ba = np.argmax(sim, axis=0)
        ia = np.flatnonzero(ba[ab] == r)
    else:
        ia = r
    ib = ab[ia]
    if ratio_both_ways:
        s1b = sim[ba, c]
        sim[ba, c] = -np.inf
        s2b = sim.max(axis=0)
        sim[ba, c] = s1b
    sim[r, ab] = -np.inf
    s2a = sim.max(axis=1)
    ok = _unit_distance(s1a[ia]) < ratio * _unit_distance(s2a[ia])
    if ratio_both_ways:
        ok &= _unit_distance(s1b[ib]) < ratio * _unit_distance(s2b[ib])
    return ia[ok].astype(np.int64), ib[ok].astype(np.int64)


def _match_opencv_bf(da: np.ndarray, db: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Matcher.OPENCV_BF: da (Na, D), db (Nb, D) float32, Na, Nb >= 2. Index arrays (M,), (M,) sorted by a."""
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    return np.array([m.queryIdx for m in good], np.int64), np.array([m.trainIdx for m in good], np.int64)


@dataclass(frozen=True, eq=False)
class GroupedDescriptors:
    """Descriptors laid out by coarse group for ``match_grouped``: the rows of each group contiguous.

    A row listed in k groups appears k times. Build once per descriptor set and reuse it.
    """

    rows: np.ndarray  # (R,) int64 original row of each entry, entries sorted by group
    desc: np.ndarray  # (R, D) float32 the entries' descriptors, contiguous
    half_norms: np.ndarray  # (R,) float32 |d|^2 / 2 of the entries
    starts: np.ndarray  # (G + 1,) int64 entries of group g are starts[g]:starts[g + 1]
    n: int  # number of original rows

    @classmethod
    def build(cls, desc: np.ndarray, groups: np.ndarray, n_groups: int | None = None) -> GroupedDescriptors:
        """desc (N, D) float32; groups (N,) or (N, k) int in [0, n_groups): the group(s) of each row."""
        desc = np.asarray(desc, np.float32)
        n = len(desc)
        groups = np.asarray(groups, np.int64).reshape(n, -1)
        if n and (groups.min() < 0 or (n_groups is not None and groups.max() >= n_groups)):
            raise ValueError(f"groups must lie in [0, {n_groups}), got {groups.min()}..{groups.max()}")
        G = int(n_groups) if n_groups is not None else (int(groups.max()) + 1 if n else 0)
        flat = groups.ravel()
        order = np.argsort(flat, kind="stable")
        rows = order // groups.shape[1]
        d = np.ascontiguousarray(desc[rows])
        starts = np.searchsorted(flat[order], np.arange(G + 1), "left").astype(np.int64)
        return cls(rows, d, 0.5 * np.einsum("ij,ij->i", d, d), starts, n)


def match_grouped(
    a: GroupedDescriptors, b: GroupedDescriptors, *, ratio: float = DEFAULT.ratio, mutual: bool = DEFAULT.mutual
) -> tuple[np.ndarray, np.ndarray]:
    """Ratio-test matches a -> b searched only among entries of the same group.

    a must list each row in one group; b may list a row in k groups (its k nearest, so a match across
    a group border is still found). An a row's nearest and second-nearest are taken among the b
    entries of its group; a match needs both (no second candidate: the ratio test cannot vouch for
    it). ``mutual`` requires a to be b's nearest among the a entries of b's groups. With one group for
    everything this is ``match_descriptors`` (EXACT_L2) exactly. Returns original row indices (K,),
    (K,) int64 sorted by a.
    """
    if len(a.rows) != a.n:
        raise ValueError("a must list every row in exactly one group")
    n, m = a.n, b.n
    if n < 2 or m < 2:
        return _empty()
    s1 = np.full(n, -np.inf, np.float32)  # a.b - |b|^2/2 of the nearest and second-nearest b
    s2 = np.full(n, -np.inf, np.float32)
    best = np.full(n, -1, np.int64)
    back = np.full(m, -1, np.int64)  # nearest a of each b (within b's groups)
    back_s = np.full(m, -np.inf, np.float32)
    # Unit-norm rows (RootSIFT floats): |b|^2 / 2 is one constant, so the nearest b of an a row is its
    # largest product and no per-block subtraction is needed (likewise |a|^2 / 2 for b's nearest a).
    cb, ca = _constant(b.half_norms), _constant(a.half_norms)
    G = min(len(a.starts), len(b.starts)) - 1
    for g in np.flatnonzero((np.diff(a.starts[: G + 1]) > 0) & (np.diff(b.starts[: G + 1]) > 0)).tolist():
        a0, a1, b0, b1 = int(a.starts[g]), int(a.starts[g + 1]), int(b.starts[g]), int(b.starts[g + 1])
        P = a.desc[a0:a1] @ b.desc[b0:b1].T
        if mutual:
            Q = P if ca is not None else P - a.half_norms[a0:a1, None]
            j = Q.argmax(axis=0)
            v = Q[j, np.arange(b1 - b0)]
            B = b.rows[b0:b1]
            up = v > back_s[B]  # a row of b listed in several groups keeps its best over them
            back_s[B[up]] = v[up]
            back[B[up]] = a.rows[a0 + j[up]]
        D = P if cb is not None else P - b.half_norms[None, b0:b1]  # P is not needed after this
        r = np.arange(a1 - a0)
        i1 = D.argmax(axis=1)
        best[a.rows[a0:a1]] = b.rows[b0 + i1]
        s1[a.rows[a0:a1]] = D[r, i1]
        if b1 - b0 > 1:
            D[r, i1] = -np.inf
            s2[a.rows[a0:a1]] = D.max(axis=1)
    if cb is not None:
        s1 -= cb
        s2 -= cb
    half_na = np.empty(n, np.float32)
    half_na[a.rows] = a.half_norms
    d1 = np.maximum(2.0 * half_na - 2.0 * s1, 0.0)
    d2 = np.maximum(2.0 * half_na - 2.0 * s2, 0.0)
    keep = (best >= 0) & np.isfinite(s2) & (d1 < (ratio * ratio) * d2)
    ia_arr = np.flatnonzero(keep).astype(np.int64)
    ib_arr = best[keep]
    if mutual and len(ia_arr):
        ok = back[ib_arr] == ia_arr
        ia_arr, ib_arr = ia_arr[ok], ib_arr[ok]
    return ia_arr, ib_arr


def _constant(v: np.ndarray) -> float | None:
    """The common value of v (its mean) when all entries lie within _UNIT_TOL of each other, else None."""
    if not len(v):
        return 0.0
    lo, hi = float(v.min()), float(v.max())
    return 0.5 * (lo + hi) if hi - lo <= _UNIT_TOL else None


def match_descriptors_grouped(
    desc_a: np.ndarray,
    groups_a: np.ndarray,
    desc_b: np.ndarray,
    groups_b: np.ndarray,
    *,
    ratio: float = DEFAULT.ratio,
    mutual: bool = DEFAULT.mutual,
) -> tuple[np.ndarray, np.ndarray]:
    """``match_grouped`` on arrays: desc_a (N, D), desc_b (M, D) float32 unit-norm; groups_a (N,) int,
    the group of each a row (e.g. its coarse vocabulary-tree node); groups_b (M, k) int, the k groups
    each b row is searched in. Returns index arrays (K,), (K,) int64 sorted by a."""
    groups_a = np.asarray(groups_a, np.int64).ravel()
    if len(groups_a) != len(desc_a):
        raise ValueError(f"groups_a must be ({len(desc_a)},), got {groups_a.shape}")
    groups_b = np.asarray(groups_b, np.int64).reshape(len(desc_b), -1)
    G = int(max(groups_a.max(initial=-1), groups_b.max(initial=-1))) + 1
    return match_grouped(GroupedDescriptors.build(desc_a, groups_a, G), GroupedDescriptors.build(desc_b, groups_b, G),
                         ratio=ratio, mutual=mutual)


# --- robust fundamental matrix --------------------------------------------------------------------


def estimate_fundamental(
    pts_a: np.ndarray,
    pts_b: np.ndarray,
    *,
    threshold_px: float = DEFAULT.threshold_px,
    confidence: float = DEFAULT.confidence,
    max_iters: int = DEFAULT.max_iters,
    min_inliers: int = DEFAULT.min_inliers,
    seed: int | None = DEFAULT.seed,
) -> tuple[np.ndarray, np.ndarray] | None:
    """F (3, 3) with x_b^T F x_a = 0 by USAC MAGSAC++ (unit Frobenius norm) and its inlier mask (M,)
    bool; None with fewer than max(8, min_inliers) correspondences or inliers, or if the fit fails.

    pts_a, pts_b: (M, 2) pixel coordinates of putative correspondences. ``seed`` None: OpenCV's
    global RNG is left as it is (the store and match_quality never set it).
    """
    pts_a = np.ascontiguousarray(pts_a, np.float64).reshape(-1, 2)
    pts_b = np.ascontiguousarray(pts_b, np.float64).reshape(-1, 2)
    if len(pts_a) < max(8, min_inliers):
        return None
    if seed is not None:
        cv2.setRNGSeed(int(seed))
    try:
        F, mask = cv2.findFundamentalMat(
            pts_a, pts_b, cv2.USAC_MAGSAC, float(threshold_px), float(confidence), int(max_iters)
        )
    except cv2.error:  # OpenCV 5 USAC asserts on degenerate samples instead of returning None
        return None
    if F is None or F.shape != (3, 3) or mask is None:
        return None
    inl = mask.ravel().astype(bool)
    if int(inl.sum()) < min_inliers:
        return None
    return F / np.linalg.norm(F), inl


def fit_two_view(
    kp_a: np.ndarray,
    kp_b: np.ndarray,
    ia: np.ndarray,
    ib: np.ndarray,
    *,
    seed_pairs: tuple[np.ndarray, np.ndarray] | None = None,
    threshold_px: float = DEFAULT.threshold_px,
    min_inliers: int = DEFAULT.min_inliers,
    seed: int | None = DEFAULT.seed,
    confidence: float = DEFAULT.confidence,
    max_iters: int = DEFAULT.max_iters,
) -> TwoView | None:
    """Robust F from putative matches ia (K,) -> ib (K,) (feature indices into kp_a (N, 2), kp_b (M, 2)
    pixels) plus optional ``seed_pairs`` (idx_a, idx_b), merged and made unique; None when there are
    too few inliers for a reliable F (``estimate_fundamental``)."""
    if seed_pairs is not None and len(seed_pairs[0]):
        ia = np.r_[ia, np.asarray(seed_pairs[0], np.int64)]
        ib = np.r_[ib, np.asarray(seed_pairs[1], np.int64)]
        pairs = np.unique(np.c_[ia, ib], axis=0)
        ia, ib = pairs[:, 0], pairs[:, 1]
    if len(ia) < max(8, min_inliers):
        return None
    pa = np.asarray(kp_a, np.float64)[ia]
    pb = np.asarray(kp_b, np.float64)[ib]
    est = estimate_fundamental(pa, pb, threshold_px=threshold_px, confidence=confidence, max_iters=max_iters,
                               min_inliers=min_inliers, seed=seed)
    if est is None:
        return None
    F, inl = est
    return TwoView(F=F, idx_a=ia[inl], idx_b=ib[inl], pts_a=pa[inl], pts_b=pb[inl], n_putative=int(len(ia)))


def two_view(
    kp_a: np.ndarray,
    desc_a: np.ndarray,
    kp_b: np.ndarray,
    desc_b: np.ndarray,
    *,
    seed_pairs: tuple[np.ndarray, np.ndarray] | None = None,
    ratio: float = DEFAULT.ratio,
    threshold_px: float = DEFAULT.threshold_px,
    min_inliers: int = DEFAULT.min_inliers,
    seed: int | None = DEFAULT.seed,
    groups: tuple[np.ndarray, np.ndarray] | tuple[GroupedDescriptors, GroupedDescriptors] | None = None,
    confidence: float = DEFAULT.confidence,
    max_iters: int = DEFAULT.max_iters,
) -> TwoView | None:
    """Robust F between images a and b from mutual ratio-test matches plus optional word correspondences.

    kp_* (N, 2) pixels, desc_* (N, D) float32 unit-norm. ``seed_pairs`` = (idx_a, idx_b) from shared
    words; they are merged with the ratio-test matches (descriptor matching refines the noisy words).
    ``groups`` = (groups_a (N,), groups_b (M, k)) or their GroupedDescriptors layouts: match only
    within coarse groups (``match_grouped``); None: exact brute force (Matcher.EXACT_L2).
    Returns None when there are too few inliers for a reliable F.
    """
    if groups is None:
        ia, ib = match_descriptors(desc_a, desc_b, ratio=ratio, mutual=True, matcher=Matcher.EXACT_L2)
    elif isinstance(groups[0], GroupedDescriptors):
        ia, ib = match_grouped(groups[0], groups[1], ratio=ratio, mutual=True)
    else:
        ia, ib = match_descriptors_grouped(desc_a, groups[0], desc_b, groups[1], ratio=ratio, mutual=True)
    return fit_two_view(kp_a, kp_b, ia, ib, seed_pairs=seed_pairs, threshold_px=threshold_px,
                        min_inliers=min_inliers, seed=seed, confidence=confidence, max_iters=max_iters)
