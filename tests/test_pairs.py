"""Pair selection geometry against ground truth (pure cameras), and pairs chosen in a real world."""

from __future__ import annotations

import numpy as np
import pytest

from peer.geometry.camera import Camera
from simulations.pairs import (
    face_point,
    heading_camera,
    in_frame,
    is_occluded,
    overlap_share,
    rotation_to_face,
)


def _cam(yaw_deg: float = 0.0, centre=(0.0, 0.0, 0.0), w: int = 640, h: int = 360) -> Camera:
    K = np.array([[500.0, 0, (w - 1) / 2], [0, 500.0, (h - 1) / 2], [0, 0, 1]])
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    c = np.asarray(centre, float)
    return Camera(K, R, -R @ c, w, h)


def test_face_point_centres_the_point_and_rotation_matches():
    cam = _cam()
    X = np.array([10.0, -1.0, 3.0])  # far right, a little up
    rot = rotation_to_face(cam, X)
    expected = np.degrees(np.arccos(X[2] / np.linalg.norm(X)))
    assert rot == pytest.approx(expected, abs=1e-6)
    faced = face_point(cam, X)
    px, z = faced.project(X[None])
    assert z[0] > 0
    assert px[0] == pytest.approx([(cam.width - 1) / 2, (cam.height - 1) / 2], abs=1e-6)
    assert np.allclose(faced.center, cam.center)


def test_face_point_behind_the_camera():
    cam = _cam()
    X = np.array([0.5, 0.0, -5.0])  # nearly behind: > 170 degrees
    assert rotation_to_face(cam, X) > 170
    faced = face_point(cam, X)
    px, z = faced.project(X[None])
    assert z[0] > 0 and px[0] == pytest.approx([(cam.width - 1) / 2, (cam.height - 1) / 2], abs=1e-6)


def test_overlap_share_and_in_frame():
    cam = _cam()
    pts = np.array([[0, 0, 5.0], [100, 0, 5.0], [0, 0, -5.0], [np.nan, 0, 1]])
    assert list(in_frame(cam, pts[:3])) == [True, False, False]
    assert overlap_share(cam, pts) == pytest.approx(1 / 3)
    turned = heading_camera(cam, 90.0, 0.0)
    assert overlap_share(turned, pts[:1]) == 0.0


def test_is_occluded_by_depth_map():
    cam = _cam()
    X = np.array([0.0, 0.0, 10.0])  # at the centre pixel, depth 10
    far = np.full((cam.height, cam.width), 10.0, np.float32)
    near = far.copy()
    v, u = (cam.height - 1) // 2, (cam.width - 1) // 2
    near[v - 5 : v + 6, u - 5 : u + 6] = 4.0  # a pole in front of the target
    assert not is_occluded(far, cam, X, 0.02)
    assert is_occluded(near, cam, X, 0.02)
    assert is_occluded(far, cam, np.array([0.0, 0.0, -10.0]), 0.02)  # behind: not visible
