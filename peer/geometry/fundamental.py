"""Robust fundamental matrices between a view and a store photo (paper 3.1, 3.3.3), and epipolar lines.

Putative correspondences come from shared visual words and/or descriptor matching (Lowe ratio,
mutual check); F is estimated by OpenCV's USAC MAGSAC++ (in place of the paper's BEEM). Matching
and the robust fit live in ``sofa_store.matching`` (one implementation for the store, the phone and
the simulations); this module re-exports them under the names guidance uses and adds the epipolar
line helpers of the phone's geometry.
Convention everywhere: ``F_ab`` satisfies x_b^T F_ab x_a = 0 (x_a in image a, x_b in image b), so
the epipolar line in b of a point in a is ``F_ab @ [x_a, 1]``. Pure arrays in, arrays out.
"""

from __future__ import annotations

import numpy as np

from sofa_store.matching import (
    GroupedDescriptors,
    TwoView,
    estimate_fundamental,
    fit_two_view,
    match_descriptors,
    match_descriptors_grouped,
    match_grouped,
    two_view,
)

__all__ = [
    "GroupedDescriptors",
    "TwoView",
    "epipolar_distance",
    "epipolar_lines",
    "estimate_fundamental",
    "fit_two_view",
    "match_descriptors",
    "match_descriptors_grouped",
    "match_grouped",
    "normalize_lines",
    "two_view",
]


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
