"""Bob's rotating camera: frames of a fixed centre are related by K R K^-1 (checked with 3D points)."""

from __future__ import annotations

import numpy as np
import pytest

from simulations.rotating import (
    RotatingCamera,
    axis_angle_matrix,
    frame_homography,
    rotation_log,
    rotation_to_center,
    slerp_rotations,
    yaw_pitch,
)
from simulations.world import make_world


def _apply(H, p):
    q = np.c_[p, np.ones(len(p))] @ H.T
    return q[:, :2] / q[:, 2:3]


def test_rotation_helpers():
    R = yaw_pitch(30, 0)
    # turning right by 30 degrees: the new forward axis is 30 degrees right of the old one
    assert np.allclose(R[2], [np.sin(np.radians(30)), 0, np.cos(np.radians(30))])
    up = yaw_pitch(0, 10)
    assert up[2, 1] < 0  # forward tilts towards -y (up)
    axis, ang = rotation_log(axis_angle_matrix(np.array([1.0, 2, 3]), 0.7))
    assert np.isclose(ang, 0.7) and np.allclose(axis, np.array([1, 2, 3]) / np.sqrt(14))
    steps = slerp_rotations(np.eye(3), R, 3)
    assert len(steps) == 3 and np.allclose(steps[-1], R)
    assert np.isclose(np.degrees(rotation_log(steps[0])[1]), 10)
    K = np.array([[1000.0, 0, 640], [0, 1000, 360], [0, 0, 1]])
    Rc = rotation_to_center(K, np.array([900.0, 100.0]))
    d = np.linalg.solve(K, [900.0, 100.0, 1.0])
    e = Rc @ d
    assert np.allclose(e[:2] / e[2], 0, atol=1e-12)


@pytest.mark.slow
def test_frames_are_related_by_rotation_homography():
    w = make_world("urban1", 0)
    cam0 = w.bob_cameras(1, seed=3)[0]
    bob = RotatingCamera(w, cam0, index=2, people=False)
    frames = bob.rotate(yaw_pitch(25, 6, 2), steps=2)
    assert len(frames) == 2 and frames[-1].shape == (720, 1280, 3)
    cam1 = bob.camera
    assert np.allclose(cam1.center, cam0.center)
    H = frame_homography(cam0, cam1)
    assert np.allclose(
        H / H[2, 2],
        (cam1.K @ yaw_pitch(25, 6, 2) @ np.linalg.inv(cam0.K))
        / (cam1.K @ yaw_pitch(25, 6, 2) @ np.linalg.inv(cam0.K))[2, 2],
    )
    # 3D points seen in frame 0 project into frame 1 exactly where H sends their pixels
    rng = np.random.default_rng(0)
    px0 = np.c_[rng.uniform(0, 1279, 400), rng.uniform(0, 719, 400)]
    X = w.point_at(cam0, px0)
    ok = np.isfinite(X[:, 0])
    px1, z = cam1.project(X[ok])
    assert np.all(z > 0)
    assert np.max(np.linalg.norm(px1 - _apply(H, px0[ok]), axis=1)) < 1e-6
    # and the rendered pixels agree: warping frame 0 by H reproduces frame 1 where both see the scene
    r0 = w.render(cam0, index=2, people=False, photometric=False)
    r1 = w.render(cam1, index=2, people=False, photometric=False)
    ys, xs = np.mgrid[40:680:8, 40:1240:8]
    p1 = np.c_[xs.ravel(), ys.ravel()].astype(float)
    p0 = _apply(np.linalg.inv(H), p1)
    inside = (p0[:, 0] > 2) & (p0[:, 0] < 1277) & (p0[:, 1] > 2) & (p0[:, 1] < 717)
    assert inside.mean() > 0.3
    a = r0.points[np.round(p0[inside, 1]).astype(int), np.round(p0[inside, 0]).astype(int)]
    b = r1.points[p1[inside, 1].astype(int), p1[inside, 0].astype(int)]
    both = np.isfinite(a[:, 0]) & np.isfinite(b[:, 0])
    rel = np.linalg.norm(a[both] - b[both], axis=1) / np.linalg.norm(b[both] - cam0.center, axis=1)
    assert np.median(rel) < 2e-3
    img, cam = bob.capture_photo()
    assert img.shape == (720, 1280, 3) and np.allclose(cam.R, cam1.R) and bob.index == 3
    assert bob.capture().shape == (720, 1280, 3) and bob.index == 4
    assert RotatingCamera(w, cam0, seed=5).index == 10_005


def test_point_towards_brings_pixel_to_centre():
    w = make_world("park1", 0)
    cam0 = w.bob_cameras(1, seed=0)[0]
    bob = RotatingCamera(w, cam0, people=False)
    target = np.array([1100.0, 150.0])
    X = w.point_at(cam0, target)
    bob.point_towards(target)
    px, _ = bob.camera.project(X[None])
    assert np.allclose(px[0], bob.camera.K[:2, 2], atol=1e-6)
