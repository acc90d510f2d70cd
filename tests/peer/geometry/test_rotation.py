"""Paper 3.4 axis-angle (PTZ) and the user-facing turn direction against known rotations."""

from __future__ import annotations

import json

import numpy as np
import pytest

from peer.geometry.camera import Camera
from peer.geometry.rotation import (
    axis_angle_matrix,
    axis_angle_to_center,
    direction,
    pan_tilt_rotation,
    rotation_direction,
    rotation_to_center,
)

K = np.array([[1000.0, 0, 640.0], [0, 1000.0, 360.0], [0, 0, 1]])


def _camera(seed: int) -> Camera:
    rng = np.random.default_rng(seed)
    R = axis_angle_matrix(rng.normal(size=3), rng.uniform(0, 180))
    return Camera(K, R, -R @ rng.normal(size=3) * 5, 1280, 720)


def _point_seen_after_body_turn(cam: Camera, axis, angle_deg, depth=7.0) -> np.ndarray:
    """World point that comes to the optical axis once the camera body turns by (axis, angle)."""
    new_axis_cam = axis_angle_matrix(axis, angle_deg) @ np.array([0.0, 0.0, 1.0])
    return cam.center + depth * (cam.R.T @ new_axis_cam)


@pytest.mark.parametrize("seed", range(6))
def test_axis_and_angle_recovered_from_a_known_rotation(seed):
    rng = np.random.default_rng(100 + seed)
    cam = _camera(seed)
    phi = rng.uniform(0, 2 * np.pi)
    axis = np.array([np.cos(phi), np.sin(phi), 0.0])  # perpendicular to the optical axis: minimal
    angle = rng.uniform(3, 80)
    X = _point_seen_after_body_turn(cam, axis, angle)
    p, z = cam.project(X[None])
    assert z[0] > 0
    a, theta = axis_angle_to_center(K, p[0])
    assert theta == pytest.approx(angle, abs=1e-6)
    np.testing.assert_allclose(a, axis, atol=1e-6)
    # turning by R_delta = inverse body rotation puts X at the principal point
    px, z2 = cam.rotated(rotation_to_center(K, p[0])).project(X[None])
    assert z2[0] > 0
    np.testing.assert_allclose(px[0], K[:2, 2], atol=1e-6)


def test_point_behind_the_camera_needs_more_than_90_degrees():
    cam = _camera(7)
    axis = np.array([0.0, 1.0, 0.0])
    X = _point_seen_after_body_turn(cam, axis, 130.0)
    Xc = cam.R @ X + cam.t
    p_h = K @ Xc  # homogeneous pixel with w < 0: behind
    assert p_h[2] < 0
    a, theta = axis_angle_to_center(K, p_h)
    assert theta == pytest.approx(130.0, abs=1e-6)
    np.testing.assert_allclose(a, axis, atol=1e-6)
    px, z = cam.rotated(rotation_to_center(K, p_h)).project(X[None])
    assert z[0] > 0 and np.allclose(px[0], K[:2, 2], atol=1e-6)
    hint = rotation_direction(K, p_h)
    assert hint.pan_deg == pytest.approx(130.0, abs=1e-6)  # positive y-axis body turn = to the right


def test_centre_gives_zero_angle_and_direction_is_unit():
    a, theta = axis_angle_to_center(K, K[:2, 2])
    assert theta == 0.0 and np.all(a == 0)
    d = direction(K, [100.0, 50.0])
    assert np.linalg.norm(d) == pytest.approx(1.0)
    assert d[0] < 0 and d[1] < 0 and d[2] > 0


@pytest.mark.parametrize(
    "p, words",
    [((1100, 360), ["right"]), ((100, 360), ["left"]), ((640, 50), ["up"]), ((640, 700), ["down"]),
     ((1000, 100), ["right", "up"]), ((200, 650), ["left", "down"])],
)
def test_turn_direction_words_and_signs(p, words):
    hint = rotation_direction(K, np.array(p, float))
    for w in words:
        assert w in hint.text
    for w in {"right", "left", "up", "down"} - set(words):
        assert w not in hint.text
    assert ("right" in words) == (hint.pan_deg > 0) or abs(hint.pan_deg) < 0.5
    assert ("up" in words) == (hint.tilt_deg > 0) or abs(hint.tilt_deg) < 0.5


@pytest.mark.parametrize("seed", range(4))
def test_pan_then_tilt_centres_the_point(seed):
    rng = np.random.default_rng(seed)
    cam = _camera(seed)
    X = _point_seen_after_body_turn(cam, rng.normal(size=3), rng.uniform(5, 70))
    p, _ = cam.project(X[None])
    hint = rotation_direction(K, p[0])
    px, z = cam.rotated(pan_tilt_rotation(hint.pan_deg, hint.tilt_deg)).project(X[None])
    assert z[0] > 0
    np.testing.assert_allclose(px[0], K[:2, 2], atol=1e-6)
    _, theta = axis_angle_to_center(K, p[0])
    assert hint.angle_deg == pytest.approx(theta)


def test_real_camera_and_explicit_image_centre(shared_data):
    """Herz-Jesu camera 0000: principal point off the image centre; centring on (W/2, H/2)."""
    d = json.loads((shared_data / "herz-jesus-p25" / "cameras.json").read_text())["cameras"]["0000.jpg"]
    cam = Camera.from_json(d)
    centre = np.array([cam.width / 2, cam.height / 2])
    X = cam.center + 9.0 * cam.rays(np.array([[1400.0, 100.0]]))[0]
    p, _ = cam.project(X[None])
    R_delta = rotation_to_center(cam.K, p[0], center=centre)
    px, z = cam.rotated(R_delta).project(X[None])
    assert z[0] > 0
    np.testing.assert_allclose(px[0], centre, atol=1e-2)  # the stored R is orthonormal to ~1e-6
    hint = rotation_direction(cam.K, p[0], center=centre)
    assert "right" in hint.text and "up" in hint.text


def test_bad_inputs_raise_value_error():
    with pytest.raises(ValueError, match="K must be"):
        axis_angle_to_center(np.zeros((3, 3)), [1.0, 2.0])
    with pytest.raises(ValueError, match="point must be"):
        direction(K, [1.0, 2.0, 3.0, 4.0])
    with pytest.raises(ValueError, match="no direction"):
        direction(K, [0.0, 0.0, 0.0])
