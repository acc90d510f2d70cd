"""Robust fundamental matrices between a view and a store photo (paper 3.1, 3.3.3).

Putative correspondences come from shared visual words and/or descriptor matching (Lowe ratio,
mutual check); F is estimated by OpenCV's USAC MAGSAC++ (in place of the paper's BEEM).
Convention everywhere: ``F_ab`` satisfies x_b^T F_ab x_a = 0 (x_a in image a, x_b in image b), so
the epipolar line in b of a point in a is ``F_ab @ [x_a, 1]``. Pure arrays in, arrays out.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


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


def match_descriptors(
    desc_a: np.ndarray, desc_b: np.ndarray, *, ratio: float = 0.8, mutual: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-neighbour descriptor matches a -> b with Lowe's ratio test.

    desc_a (N, D), desc_b (M, D) float32 (unit-norm RootSIFT). Returns index arrays (K,), (K,).
    ``mutual`` also requires a to be b's nearest neighbour (removes many-to-one matches).
    """
    desc_a = np.ascontiguousarray(desc_a, np.float32)
    desc_b = np.ascontiguousarray(desc_b, np.float32)
    if len(desc_a) < 2 or len(desc_b) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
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


_BLOCK = 1024  # query rows per distance block (1024 x 4000 float32 = 16 MB)


def _nearest(q: np.ndarray, train: np.ndarray, half_nt: np.ndarray) -> np.ndarray:
    """Index (K,) of the nearest row of train (N, D) to each row of q (K, D); half_nt (N,) = |train|^2 / 2."""
    out = np.empty(len(q), np.int64)
    for s in range(0, len(q), _BLOCK):
        e = min(s + _BLOCK, len(q))
        D = q[s:e] @ train.T
        D -= half_nt[None, :]
        out[s:e] = D.argmax(axis=1)  # |q|^2 is constant per row: not needed for the nearest
    return out


def estimate_fundamental(
    pts_a: np.ndarray,
    pts_b: np.ndarray,
    *,
    threshold_px: float = 1.5,
    confidence: float = 0.999,
    max_iters: int = 5000,
    min_inliers: int = 15,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray] | None:
    """F (3, 3) with x_b^T F x_a = 0 by USAC MAGSAC++ and its inlier mask (M,) bool; None if it fails.

    pts_a, pts_b: (M, 2) pixel coordinates of putative correspondences.
    """
    pts_a = np.asarray(pts_a, np.float64).reshape(-1, 2)
    pts_b = np.asarray(pts_b, np.float64).reshape(-1, 2)
    if len(pts_a) < max(8, min_inliers):
        return None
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


def two_view(
    kp_a: np.ndarray,
    desc_a: np.ndarray,
    kp_b: np.ndarray,
    desc_b: np.ndarray,
    *,
    seed_pairs: tuple[np.ndarray, np.ndarray] | None = None,
    ratio: float = 0.8,
    threshold_px: float = 1.5,
    min_inliers: int = 15,
    seed: int = 0,
) -> TwoView | None:
    """Robust F between images a and b from descriptor matches plus optional word correspondences.

    kp_* (N, 2) pixels, desc_* (N, D) float32 unit-norm. ``seed_pairs`` = (idx_a, idx_b) from shared
    words; they are merged with the ratio-test matches (descriptor matching refines the noisy words).
    Returns None when there are too few inliers for a reliable F.
    """
    ia, ib = match_descriptors(desc_a, desc_b, ratio=ratio)
    if seed_pairs is not None and len(seed_pairs[0]):
        ia = np.r_[ia, np.asarray(seed_pairs[0], np.int64)]
        ib = np.r_[ib, np.asarray(seed_pairs[1], np.int64)]
        pairs = np.unique(np.c_[ia, ib], axis=0)
        ia, ib = pairs[:, 0], pairs[:, 1]
    if len(ia) < max(8, min_inliers):
        return None
    pa = np.asarray(kp_a, np.float64)[ia]
    pb = np.asarray(kp_b, np.float64)[ib]
    est = estimate_fundamental(pa, pb, threshold_px=threshold_px, min_inliers=min_inliers, seed=seed)
    if est is None:
        return None
    F, inl = est
    return TwoView(F=F, idx_a=ia[inl], idx_b=ib[inl], pts_a=pa[inl], pts_b=pb[inl], n_putative=int(len(ia)))


def epipolar_lines(F_ab: np.ndarray, pts_a: np.ndarray) -> np.ndarray:
    """Lines in b (K, 3) of points in a (K, 2), scaled so that (l0, l1) is unit (distance form)."""
    pts_a = np.atleast_2d(np.asarray(pts_a, np.float64))
    lines = np.c_[pts_a, np.ones(len(pts_a))] @ np.asarray(F_ab, np.float64).T
    return normalize_lines(lines)


def normalize_lines(lines: np.ndarray) -> np.ndarray:
    """Scale lines (K, 3) so that a^2 + b^2 = 1; then l . [x, y, 1] is a signed pixel distance."""
    lines = np.atleast_2d(np.asarray(lines, np.float64))
    n = np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    return lines / np.maximum(n, 1e-300)


def epipolar_distance(F_ab: np.ndarray, pts_a: np.ndarray, pts_b: np.ndarray) -> np.ndarray:
    """Symmetric-free distance (K,) in pixels of pts_b to the epipolar lines of pts_a."""
    lines = epipolar_lines(F_ab, pts_a)
    pts_b = np.atleast_2d(np.asarray(pts_b, np.float64))
    return np.abs(np.sum(lines[:, :2] * pts_b, axis=1) + lines[:, 2])
