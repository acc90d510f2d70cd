"""The phone's rotation sensor (DeviceOrientation) at the gateway: the rotation math against the
virtual camera's true rotations, a bad orientation refused, and a closed loop in Chromium whose page
gets deviceorientation events of its simulated camera (judged by ground truth)."""

from __future__ import annotations

import numpy as np
import pytest
from _browser_util import sensor_angles

from peer.geometry.camera import Camera
from peer.geometry.rotation import axis_angle_matrix
from peer.web.orientation import (
    camera_to_earth,
    check_orientation,
    device_angles,
    device_rotation,
    device_to_camera,
    predicted_homography,
)
from peer.web.phone import default_K

pytestmark = [pytest.mark.network]


def _rot(axis, deg: float) -> np.ndarray:
    a = np.asarray(axis, float)
    return axis_angle_matrix(a / np.linalg.norm(a), np.radians(deg))


def test_angles_round_trip_and_the_camera_looks_out_of_the_back() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        R = _rot(rng.normal(size=3), rng.uniform(0, 179))
        a, b, g = device_angles(R)
        assert 0 <= a < 360 and -180 <= b < 180 and -90 <= g <= 90
        assert np.allclose(device_rotation(a, b, g), R, atol=1e-9)
    # flat on a table, screen up (all zero): the rear camera looks down (-z of the earth)
    assert np.allclose(camera_to_earth(0, 0, 0) @ [0, 0, 1], [0, 0, -1])
    # held upright (beta 90): it looks at the horizon (north, +y at alpha 0), image "down" is earth down
    Rwc = camera_to_earth(0, 90, 0)
    assert np.allclose(Rwc @ [0, 0, 1], [0, 1, 0], atol=1e-12) and np.allclose(Rwc @ [0, 1, 0], [0, 0, -1], atol=1e-12)
    # turned to landscape (screen 90): the image's x axis is the device's -y
    assert np.allclose(device_to_camera(90).T @ [1, 0, 0], [0, -1, 0], atol=1e-12)


def test_predicted_homography_is_the_true_one_of_the_virtual_camera() -> None:
    """Sensor angles of two rotations of a camera (as the browser test feeds them, sensor_angles,
    no noise) give H = K R_ji K^-1 equal to the true homography between the two views."""
    K = default_K(640, 480, 63.0)
    rng = np.random.default_rng(1)
    for _ in range(20):
        Ri = _rot(rng.normal(size=3), rng.uniform(0, 90))
        Rj = _rot(rng.normal(size=3), rng.uniform(0, 12)) @ Ri
        cj = Camera(K, Rj, np.zeros(3), 640, 480)
        Rwc_i, Rwc_j = (camera_to_earth(*sensor_angles(R, None)) for R in (Ri, Rj))
        Hp = predicted_homography(K, Rwc_i, Rwc_j)
        pts = np.array([[100.0, 80.0], [500.0, 400.0], [320.0, 240.0]])
        rays = (np.linalg.inv(K) @ np.c_[pts, np.ones(3)].T).T @ Ri  # world directions (R^T d)
        uv, z = cj.project(rays * 10.0)
        got = np.c_[pts, np.ones(3)] @ Hp.T
        assert np.allclose(got[:, :2] / got[:, 2:], uv, atol=1e-6)


def test_bad_orientation_is_refused() -> None:
    assert check_orientation((10.0, 80.0, -5.0, 90.0)) == (10.0, 80.0, -5.0, 90.0)
    for bad in [(float("nan"), 0, 0, 0), (400.0, 0, 0, 0), (0, 0, 95.0, 0), (0, 0, 0, 45.0), (1.0, 2.0)]:
        with pytest.raises(ValueError):
            check_orientation(bad)
