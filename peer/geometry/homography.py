"""Homographies between preview frames (paper 3.4): robust fit, moving points and lines, composing.

Frames of a camera that only rotates are related by H = K R K^-1. A point moves as p_j = H p and a
line (a, b, c) with a x + b y + c = 0 moves as l_j = H^-T l. Pure numpy apart from the robust fit
(OpenCV RANSAC / USAC). Homographies returned here are scaled to det(H) = 1, so the sign of the
third homogeneous coordinate of H p tells whether a point is in front of the camera (> 0) or behind.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

log = logging.getLogger(__name__)


def normalize_homography(H: np.ndarray) -> np.ndarray:
    """H (3, 3) scaled to det(H) = 1 (a rotation homography K R K^-1 then has its true sign).

    Raises ValueError for a singular or non-finite H.
    """
    H = np.asarray(H, float)
    if H.shape != (3, 3) or not np.all(np.isfinite(H)):
        raise ValueError(f"a homography must be a finite (3, 3) array, got shape {H.shape}")
    d = np.linalg.det(H)
    if abs(d) < 1e-300 or not np.isfinite(d):
        raise ValueError("singular homography")
    return H / np.cbrt(d)


def rotation_homography(K: np.ndarray, R: np.ndarray, K_to: np.ndarray | None = None) -> np.ndarray:
    """H = K_to R K^-1 (3, 3): the pixel map of a camera turned by R (camera-frame rotation, see
    Camera.rotated) with intrinsics K before and K_to (default K) after."""
    K = np.asarray(K, float)
    K_to = K if K_to is None else np.asarray(K_to, float)
    return normalize_homography(K_to @ np.asarray(R, float) @ np.linalg.inv(K))


def compose(*Hs: np.ndarray) -> np.ndarray:
    """Chain homographies in the order they happen: compose(H_01, H_12, H_23) = H_23 H_12 H_01 = H_03."""
    if not Hs:
        return np.eye(3)
    out = np.eye(3)
    for H in Hs:
        out = np.asarray(H, float) @ out
    return normalize_homography(out)


def to_homogeneous(points: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 3) with w = 1; (N, 3) is returned as float unchanged."""
    p = np.atleast_2d(np.asarray(points, float))
    if p.shape[1] == 3:
        return p
    if p.shape[1] != 2:
        raise ValueError(f"points must be (N, 2) or (N, 3), got {p.shape}")
    return np.c_[p, np.ones(len(p))]


def transform_points_h(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Homogeneous images H p of points (N, 2) or (N, 3); returns (N, 3), NOT divided by w."""
    return to_homogeneous(points) @ np.asarray(H, float).T


def transform_points(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """p_j = H p for pixels (N, 2) (or (2,)); returns pixels of the same shape.

    Points that go to infinity (w = 0) come back as inf/nan; use transform_points_h to keep the
    sign of w (behind the camera) for points far from the view.
    """
    p = np.asarray(points, float)
    q = transform_points_h(H, p.reshape(-1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        out = q[:, :2] / q[:, 2:3]
    return out.reshape(p.shape)


def normalize_lines(lines: np.ndarray) -> np.ndarray:
    """Lines (K, 3) scaled so that a^2 + b^2 = 1 (then l . (x, y, 1) is a signed distance in px)."""
    lines = np.atleast_2d(np.asarray(lines, float)).reshape(-1, 3)
    n = np.hypot(lines[:, 0], lines[:, 1])
    n[n < 1e-300] = 1.0  # the line at infinity stays as it is
    return lines / n[:, None]


def transform_lines(H: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """l_j = H^-T l for lines (K, 3) a x + b y + c = 0; returns (K, 3) normalised (a^2 + b^2 = 1)."""
    lines = np.atleast_2d(np.asarray(lines, float)).reshape(-1, 3)
    if len(lines) == 0:
        return np.zeros((0, 3))
    return normalize_lines(lines @ np.linalg.inv(np.asarray(H, float)))


def find_homography(
    src: np.ndarray,
    dst: np.ndarray,
    *,
    threshold: float = 2.0,
    method: str = "ransac",
    confidence: float = 0.995,
    max_iters: int = 2000,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Robust H (3, 3) with dst ~ H src from matched pixels src, dst (N, 2); threshold in px.

    method: "ransac" (cv2.RANSAC, fast, used per preview frame) or "magsac" (cv2.USAC_MAGSAC).
    Returns (H normalised to det 1, inlier mask (N,) bool), or None when fewer than 4 points or
    no model is found. Raises ValueError for mismatched shapes or an unknown method.
    """
    src = np.asarray(src, np.float32).reshape(-1, 2)
    dst = np.asarray(dst, np.float32).reshape(-1, 2)
    if src.shape != dst.shape:
        raise ValueError(f"src {src.shape} and dst {dst.shape} must have the same shape")
    flags = {"ransac": cv2.RANSAC, "magsac": cv2.USAC_MAGSAC}
    if method not in flags:
        raise ValueError(f"unknown method {method!r}; use one of {sorted(flags)}")
    if len(src) < 4:
        return None
    try:
        H, mask = cv2.findHomography(
            src, dst, flags[method], ransacReprojThreshold=float(threshold), maxIters=int(max_iters),
            confidence=float(confidence),
        )
    except cv2.error as exc:  # OpenCV 5 USAC asserts on degenerate samples instead of returning None
        log.debug("no homography (degenerate sample): %s", exc)
        return None
    if H is None or mask is None:
        return None
    try:
        H = normalize_homography(H)
    except ValueError as exc:  # singular H
        log.debug("no homography: %s", exc)
        return None
    return H, mask.ravel().astype(bool)


def reprojection_errors(H: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """|H src - dst| in px for matched pixels (N, 2); returns (N,)."""
    return np.linalg.norm(transform_points(H, np.asarray(src, float).reshape(-1, 2))
                          - np.asarray(dst, float).reshape(-1, 2), axis=1)


def map_point_by_inliers(src: np.ndarray, dst: np.ndarray, p: np.ndarray, *, threshold: float = 4.0,
                         min_inliers: int = 12, line: np.ndarray | None = None) -> np.ndarray | None:
    """Point p (2,) px of image a carried into image b by the robust homography of matched pixels
    src -> dst (N, 2) each (a plane's map: right for a facade, only roughly so elsewhere, so the
    result is a way to turn, not a target position), snapped onto ``line`` (3,) (p's epipolar line
    in b, unit normal) when given. None with fewer than ``min_inliers`` RANSAC inliers or when p
    maps to infinity."""
    got = find_homography(src, dst, threshold=threshold)
    if got is None or int(got[1].sum()) < min_inliers:
        return None
    q = transform_points_h(got[0], np.asarray(p, float).reshape(1, 2))[0]
    if not q[2] > 1e-9:
        return None
    q = q[:2] / q[2]
    if line is not None:
        q = q - float(line[:2] @ q + line[2]) * np.asarray(line[:2], float)
    return q
