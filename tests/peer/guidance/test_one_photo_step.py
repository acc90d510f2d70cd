"""The way to turn when a view overlaps a single photo holding the target (planner._one_photo_point),
against the ground truth of a planar scene."""

from __future__ import annotations

import numpy as np

from peer.geometry.camera import Camera, fundamental_from_cameras
from peer.geometry.fundamental import TwoView
from peer.geometry.rotation import axis_angle_matrix
from peer.guidance.planner import _one_photo_point


def test_one_linked_photo_holding_the_target_gives_the_way_to_turn_not_a_final_answer():
    # a facade z = 10: photo a holds the target, the view b (1 m aside, turned 20 deg) overlaps a
    # only, and the target lies outside b to the right
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    a = Camera(K, np.eye(3), np.zeros(3), 640, 480)
    b = Camera(K, axis_angle_matrix(np.array([0.0, 1.0, 0.0]), 20.0), np.array([-1.0, 0, 0]), 640, 480)
    rng = np.random.default_rng(1)
    X = np.c_[rng.uniform(-4, 3, (80, 1)), rng.uniform(-3, 3, (80, 1)), np.full((80, 1), 10.0)]
    pa, pb = a.project(X)[0], b.project(X)[0]
    keep = (pb[:, 0] >= 0) & (pb[:, 0] < 640) & (pa[:, 0] >= 0) & (pa[:, 0] < 640)
    pa, pb = pa[keep], pb[keep]
    T = np.array([[3.5, 0.5, 10.0]])
    ta, tb = a.project(T)[0][0], b.project(T)[0][0]
    assert 0 <= ta[0] < 640 and tb[0] > 640  # held by a, outside Bob's view
    link = TwoView(fundamental_from_cameras(a, b), np.arange(len(pa)), np.arange(len(pa)), pa, pb, len(pa))
    sp = _one_photo_point({"a": link}, {"a": (ta, 1.0)}, (640, 480))
    assert sp is not None and sp.support == ["a"] and not np.isfinite(sp.transfer.sigma_px)
    assert np.linalg.norm(sp.point - tb) < 1.0  # the plane's map, on the target's epipolar line
    assert _one_photo_point({"a": link}, {}, (640, 480)) is None  # no linked photo holds it
