"""The focal length from homographies of a camera turning about its centre (rotation-only
self-calibration with one unknown focal length).

A browser tells no focal length; a phone's preview does, once it turns: two frames of one camera
centre are related by H = K R K^-1. With square pixels and the principal point at the image centre
c, K = [[f, 0, cx], [0, f, cy], [0, 0, 1]] and the only unknown is f. For such an H (scaled to
det 1) the image of the absolute conic w = (K K^T)^-1 is invariant: H^T w H = w (Hartley, "Self-
calibration of stationary cameras", IJCV 1997). In coordinates centred at c and scaled by a guess
f0, w is proportional to diag(1, 1, s) with s = (f / f0)^2, and the invariance is linear in s:

    H^T diag(1, 1, 0) H + s h3 h3^T = diag(1, 1, 0) + s e3 e3^T     (h3: third row of H)

so s is the least-squares solution over the 6 distinct entries of every homography. Turns about
the optical axis alone say nothing of f (their equations vanish); the turns must be a few degrees
about the x or y axis (the function reports how much of them there was).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FocalEstimate:
    """f px, how many homographies gave equations, and the weight of the equations (0: none)."""

    f: float | None  # None: no usable turn (too little rotation off the optical axis, or f^2 <= 0)
    used: int
    weight: float  # sum of squared coefficients of s (dimensionless): more turn, more weight


def focal_from_rotations(
    Hs: np.ndarray | list[np.ndarray],
    width: int,
    height: int,
    f_guess: float,
    min_weight: float = 1e-4,
) -> FocalEstimate:
    """Focal length (px) of frames width x height from homographies Hs (N, 3, 3) between frames of a
    camera turning about its centre (pixels of frame a -> frame b), principal point at the centre.

    f_guess (px) only scales the coordinates (conditioning); the answer does not depend on it beyond
    rounding. Homographies that are singular or not finite are skipped. The estimate is None when the
    equations' weight is below min_weight (turns too small or only about the optical axis)."""
    H = np.asarray(Hs, float).reshape(-1, 3, 3)
    if not f_guess > 0:
        raise ValueError(f"f_guess must be a positive number of pixels, got {f_guess}")
    cx, cy = width / 2.0, height / 2.0
    K0 = np.array([[f_guess, 0.0, cx], [0.0, f_guess, cy], [0.0, 0.0, 1.0]])
    K0i = np.linalg.inv(K0)
    iu = np.triu_indices(3)
    P = np.diag([1.0, 1.0, 0.0])
    E = np.diag([0.0, 0.0, 1.0])
    num = den = 0.0
    used = 0
    for h in H:
        if not np.all(np.isfinite(h)):
            continue
        g = K0i @ h @ K0
        d = np.linalg.det(g)
        if not abs(d) > 1e-12:
            continue
        g = g / np.cbrt(d)
        a = (g.T @ P @ g - P)[iu]  # constant part, moved to the left: a + s b = 0
        b = (np.outer(g[2], g[2]) - E)[iu]
        num -= float(a @ b)
        den += float(b @ b)
        used += 1
    if den < min_weight:
        return FocalEstimate(None, used, den)
    s = num / den
    if not s > 0:
        return FocalEstimate(None, used, den)
    return FocalEstimate(float(f_guess * np.sqrt(s)), used, den)
