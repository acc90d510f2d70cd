"""Experiment 1: the success test is the true projection of P_T in the centre region of the final view."""

from __future__ import annotations

import numpy as np
import pytest

from peer.config import OverlayConfig
from peer.geometry.camera import Camera
from simulations.evaluate import target_centred, target_offset


def _cam(w: int = 1280, h: int = 720) -> Camera:
    K = np.array([[1000.0, 0, w / 2], [0, 1000.0, h / 2], [0, 0, 1]])
    return Camera(K, np.eye(3), np.zeros(3), w, h)


def test_success_region_is_the_central_fifth():
    cam = _cam()
    assert OverlayConfig().centre_fraction == 0.2
    z = 10.0
    # |x - W/2| <= 0.1 W = 128 px; at depth 10 m and f = 1000 px that is 1.28 m
    assert target_centred(cam, np.array([1.27, 0.0, z]))
    assert not target_centred(cam, np.array([1.29, 0.0, z]))
    # |y - H/2| <= 0.1 H = 72 px -> 0.72 m
    assert target_centred(cam, np.array([0.0, -0.71, z]))
    assert not target_centred(cam, np.array([0.0, 0.73, z]))
    assert not target_centred(cam, np.array([0.0, 0.0, -z]))  # behind the camera
    assert target_offset(cam, np.array([1.28, 0.0, z])) == pytest.approx(0.1)
