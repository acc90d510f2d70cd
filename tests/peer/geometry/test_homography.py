"""Homographies between preview frames: robust fit against a known K R K^-1, points, lines, composing."""

from __future__ import annotations

import numpy as np
import pytest

from peer.geometry.camera import Camera
from peer.geometry.homography import (
    compose,
    find_homography,
    map_point_by_inliers,
    normalize_homography,
    reprojection_errors,
    rotation_homography,
    transform_lines,
    transform_points,
    transform_points_h,
)
from peer.geometry.rotation import axis_angle_matrix

K = np.array([[900.0, 0, 640.0], [0, 900.0, 360.0], [0, 0, 1]])


def _R(seed: int, max_deg: float = 20.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return axis_angle_matrix(rng.normal(size=3), rng.uniform(1, max_deg))


def test_rotation_homography_matches_camera_projection():
    rng = np.random.default_rng(0)
    cam = Camera(K, _R(1, 90), rng.normal(size=3), 1280, 720)
    R_delta = _R(2)
    X = cam.center + (cam.rays(rng.uniform([0, 0], [1280, 720], (50, 2))) * rng.uniform(2, 30, (50, 1)))
    p0, _ = cam.project(X)
    p1, _ = cam.rotated(R_delta).project(X)
    np.testing.assert_allclose(transform_points(rotation_homography(K, R_delta), p0), p1, atol=1e-8)


def test_lines_move_with_points():
    H = rotation_homography(K, _R(3))
    a, b = np.array([100.0, 200.0]), np.array([900.0, 650.0])
    line = np.cross(np.r_[a, 1], np.r_[b, 1])
    moved = transform_lines(H, line[None])[0]
    pa, pb = transform_points(H, np.array([a, b]))
    assert abs(moved @ np.r_[pa, 1]) < 1e-9 and abs(moved @ np.r_[pb, 1]) < 1e-9
    assert np.hypot(moved[0], moved[1]) == pytest.approx(1.0)  # normalised: signed distance in px
    assert transform_lines(H, np.zeros((0, 3))).shape == (0, 3)


def test_compose_is_in_time_order():
    Hs = [rotation_homography(K, _R(s)) for s in range(4)]
    p = np.array([[321.0, 123.0], [1000.0, 600.0]])
    step = p
    for H in Hs:
        step = transform_points(H, step)
    np.testing.assert_allclose(transform_points(compose(*Hs), p), step, atol=1e-6)
    np.testing.assert_allclose(compose(), np.eye(3))


def test_det_one_keeps_behind_the_camera_sign():
    H = rotation_homography(K, axis_angle_matrix([0, 1, 0], 120.0))
    assert np.linalg.det(H) == pytest.approx(1.0)
    q = transform_points_h(H, np.array([[640.0, 360.0]]))  # the old optical axis is now 120 deg off
    assert q[0, 2] < 0
    q = transform_points_h(-3.0 * H, np.array([[640.0, 360.0]]))  # unnormalised, wrong sign
    assert q[0, 2] > 0
    q = transform_points_h(normalize_homography(-3.0 * H), np.array([[640.0, 360.0]]))
    assert q[0, 2] < 0


@pytest.mark.parametrize("method", ["ransac", "magsac"])
def test_robust_fit_recovers_true_homography_despite_outliers(method):
    rng = np.random.default_rng(5)
    H_true = rotation_homography(K, _R(6, 10))
    src = rng.uniform([0, 0], [1280, 720], (300, 2))
    dst = transform_points(H_true, src) + rng.normal(0, 0.5, (300, 2))
    bad = rng.random(300) < 0.3
    dst[bad] = rng.uniform([0, 0], [1280, 720], (bad.sum(), 2))
    H, mask = find_homography(src, dst, threshold=2.0, method=method)
    assert (mask & bad).sum() <= 3  # outliers rejected
    assert mask[~bad].mean() > 0.95
    corners = np.array([[0, 0], [1280, 0], [1280, 720], [0, 720]], float)
    err = reprojection_errors(H, corners, transform_points(H_true, corners))
    assert err.max() < 1.5
    assert np.linalg.det(H) == pytest.approx(1.0)


def test_fit_too_few_points_and_bad_input():
    assert find_homography(np.zeros((3, 2)), np.zeros((3, 2))) is None
    with pytest.raises(ValueError, match="same shape"):
        find_homography(np.zeros((5, 2)), np.zeros((6, 2)))
    with pytest.raises(ValueError, match="unknown method"):
        find_homography(np.zeros((5, 2)), np.zeros((5, 2)), method="beem")
    with pytest.raises(ValueError, match="singular"):
        normalize_homography(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        normalize_homography(np.full((3, 3), np.nan))


def test_a_point_is_carried_by_the_plane_of_its_matches_and_snapped_onto_its_line():
    # a facade z = 10 seen by two cameras 1 m apart: the plane's homography carries a point of it
    # exactly, also one outside both images' matches; with too few matches there is no answer
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    a = Camera(K, np.eye(3), np.zeros(3), 640, 480)
    b = Camera(K, axis_angle_matrix(np.array([0.0, 1.0, 0.0]), 5.0), np.array([-1.0, 0, 0]), 640, 480)
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-3, 3, (60, 2)), np.full(60, 10.0)]
    pa, pb = a.project(X)[0], b.project(X)[0]
    T = np.array([[6.0, 1.5, 10.0]])  # on the plane, beside the matches
    ta, tb = a.project(T)[0][0], b.project(T)[0][0]
    line = np.array([0.0, 1.0, -tb[1] - 7.0])  # a line 7 px off the truth: the result lies on it
    q = map_point_by_inliers(pa, pb, ta)
    assert q is not None and np.linalg.norm(q - tb) < 1e-3
    q = map_point_by_inliers(pa, pb, ta, line=line)
    assert abs(line[:2] @ q + line[2]) < 1e-9 and np.linalg.norm(q - tb) < 7.0 + 1e-6
    assert map_point_by_inliers(pa[:8], pb[:8], ta) is None  # fewer than min_inliers
