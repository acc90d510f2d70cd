"""Baselines: the transferred point is judged on ground truth like ours; homography chains are exact
on a plane and wrong off it (paper 5); the SfM baseline skips cleanly without pycolmap."""

from __future__ import annotations

import numpy as np
import pytest

from peer.geometry.camera import Camera
from simulations.baselines import judge_transfer, ray_of_homogeneous


def _cam(yaw_deg: float = 0.0, centre=(0.0, 0.0, 0.0), w: int = 640, h: int = 360) -> Camera:
    K = np.array([[500.0, 0, w / 2], [0, 500.0, h / 2], [0, 0, 1]])
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    c = np.asarray(centre, float)
    return Camera(K, R, -R @ c, w, h)


def test_judge_transfer_against_the_true_projection():
    cam = _cam()
    X = np.array([12.0, -0.5, 4.0])  # 70 degrees right: outside the view
    px, z = cam.project(X[None])
    exact = np.r_[px[0], 1.0]
    ok, err = judge_transfer(cam, exact, X)
    assert ok and err == pytest.approx(0.0, abs=1e-4)
    # 12 degrees off: turning to it leaves P_T outside the central 20% (a 65-degree-wide view)
    d = cam.rays(px)[0]
    a = np.radians(12.0)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    wrong = cam.K @ (cam.R @ (Ry @ d))
    ok, err = judge_transfer(cam, wrong, X)
    assert not ok and err == pytest.approx(12.0, abs=0.5)
    assert judge_transfer(cam, None, X) == (False, float("inf"))


def test_ray_of_homogeneous_keeps_points_behind():
    cam = _cam()
    X = np.array([1.0, 0.0, -10.0])  # behind the camera
    p_h = cam.K @ (cam.R @ X + cam.t)  # w < 0
    assert p_h[2] < 0
    d = ray_of_homogeneous(cam, p_h)
    assert d @ (X / np.linalg.norm(X)) == pytest.approx(1.0, abs=1e-9)
    ok, err = judge_transfer(cam, p_h, X)
    assert ok and err < 1e-4
