"""Epipolar point transfer against ground truth: synthetic lines and the real herz-jesus cameras."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _camera_util import oriented_world

from peer.geometry.camera import Camera, fundamental_from_cameras
from peer.geometry.ept import intersect, transfer_point
from peer.geometry.fundamental import epipolar_lines


def lines_through(p: np.ndarray, angles_deg: np.ndarray, noise_px: float = 0.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = np.radians(angles_deg)
    n = np.c_[-np.sin(a), np.cos(a)]  # normal of a line with direction angle a
    c = -(n @ p) + rng.normal(0, noise_px, len(a)) if noise_px else -(n @ p)
    return np.c_[n, c]


def test_two_lines_meet_exactly():
    p = np.array([123.0, -45.0])
    t = transfer_point(lines_through(p, np.array([10.0, 80.0])))
    assert t.reason == "ok" and np.allclose(t.point, p, atol=1e-6)
    assert intersect(np.array([0, 1.0, -1]), np.array([0, 2.0, -5])) is None  # parallel


def test_noisy_lines_point_outside_the_view():
    p = np.array([-900.0, 250.0])  # far left of a 640x480 view
    L = lines_through(p, np.linspace(-20, 25, 8), noise_px=1.0, seed=1)
    t = transfer_point(L, center=np.array([320.0, 240.0]))
    assert t.n_inliers == 8
    assert np.linalg.norm(t.point - p) < 15.0
    assert 0.0 < t.conditioning < 1.0 and np.isfinite(t.sigma_px)


def test_outlier_lines_are_rejected():
    p = np.array([400.0, 300.0])
    good = lines_through(p, np.array([0.0, 30.0, 60.0, 100.0, 140.0]), noise_px=0.5, seed=2)
    bad = lines_through(np.array([900.0, -200.0]), np.array([15.0, 75.0]), seed=3)
    L = np.vstack([good, bad])
    t = transfer_point(L)
    assert t.inliers.tolist() == [True] * 5 + [False] * 2
    assert np.linalg.norm(t.point - p) < 2.0
    # naive least squares on all lines is pulled far away: the robust step matters
    from peer.geometry.ept import weighted_intersection

    q, _ = weighted_intersection(L, np.ones(len(L)))
    assert np.linalg.norm(q - p) > 20.0


def test_ransac_over_many_lines_is_deterministic():
    p = np.array([50.0, 60.0])
    rng = np.random.default_rng(4)
    good = lines_through(p, rng.uniform(0, 180, 30), noise_px=0.7, seed=5)
    bad = np.c_[rng.normal(size=(15, 2)), rng.uniform(-500, 500, 15)]
    L = np.vstack([good, bad])
    t1 = transfer_point(L, ransac_above=12, seed=7)
    t2 = transfer_point(L, ransac_above=12, seed=7)
    assert np.array_equal(t1.point, t2.point)
    assert np.linalg.norm(t1.point - p) < 1.0
    assert t1.inliers[:30].mean() > 0.9 and t1.inliers[30:].mean() < 0.2


def test_near_parallel_lines_are_badly_conditioned():
    p = np.array([300.0, 200.0])
    wide = transfer_point(lines_through(p, np.array([0.0, 45.0, 90.0])))
    narrow = transfer_point(lines_through(p, np.array([0.0, 1.0, 2.0])))
    assert narrow.conditioning < 0.05 < 0.5 < wide.conditioning
    assert narrow.weak_axis[0] ** 2 > 0.99  # undetermined along x (the lines are horizontal)
    par = transfer_point(lines_through(p, np.array([5.0, 5.0, 5.0])))
    assert par.point is None and par.reason == "parallel lines"
    assert transfer_point(lines_through(p, np.array([5.0]))).reason == "too few lines"


def test_bad_weights_raise():
    with pytest.raises(ValueError):
        transfer_point(lines_through(np.zeros(2), np.array([0.0, 90.0])), weights=np.array([1.0, -1.0]))


def test_real_cameras_occluded_point(shared_data):
    """Lines from the herz-jesus cameras meet at the true projection, even far outside the view."""
    d = json.loads((shared_data / "herz-jesus-p25" / "cameras.json").read_text())
    cams = {k: Camera.from_json(v) for k, v in d["cameras"].items()}
    view = cams["0012.jpg"].cropped(922, 308, 614, 408)  # right part of 0012
    # a facade point seen by 0011: the pixel (200, 500) at depth 12 along its ray
    c = cams["0011.jpg"]
    X = c.center + c.rays(np.array([[200.0, 500.0]]))[0] * 12.0
    p_true, z = view.project(X[None])
    assert z[0] > 0 and p_true[0, 0] < 0  # in front of the camera, outside (left of) the crop
    lines = []
    for k in ("0008.jpg", "0010.jpg", "0013.jpg", "0021.jpg", "0024.jpg"):
        pj, _ = cams[k].project(X[None])
        lines.append(epipolar_lines(fundamental_from_cameras(cams[k], view), pj)[0])
    t = transfer_point(np.array(lines), center=np.array([307.0, 204.0]))
    assert t.n_inliers == 5
    assert np.linalg.norm(t.point - p_true[0]) < 1.0


# --- the oriented epipolar constraint: a target behind the view, on ground truth -----------------


_K = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])


def _oriented_world(seed: int = 0):
    """tests/_camera_util.oriented_world with this file's K (shared with test_planner)."""
    return oriented_world(_K, seed)


@pytest.mark.parametrize("X, behind", [((1.0, 0.5, 9.0), False), ((2.0, 0.3, -8.0), True), ((-5.0, 1.0, -3.0), True)])
def test_oriented_constraint_tells_behind_from_front(X, behind):
    from peer.geometry.ept import orientation, point_side

    view, photos, links = _oriented_world()
    X = np.array(X)
    px_view, z_view = view.project(X[None])
    assert (z_view[0] < 0) == behind
    for pid, tv in links.items():
        sign, agree = orientation(tv.F, tv.pts_a, tv.pts_b)
        assert sign != 0 and agree == 1.0  # exact correspondences: all agree
        xa, za = photos[pid].project(X[None])
        assert za[0] > 0  # every photo sees the target in front of it
        side = point_side(tv.F, sign, xa[0], px_view[0])  # the projective pixel: the mirror one when behind
        assert (side < -0.9) if behind else (side > 0.9)


@pytest.mark.parametrize("X, behind", [((1.0, 0.5, 9.0), False), ((2.0, 0.3, -8.0), True)])
def test_supported_transfer_carries_behind(X, behind):
    from peer.config import GuidanceConfig
    from peer.guidance.support import transfer_supported

    view, photos, links = _oriented_world()
    X = np.array(X)
    pts = {pid: (photos[pid].project(X[None])[0][0], 1.0) for pid in photos}
    sp = transfer_supported(links, pts, (1280, 720), GuidanceConfig())
    truth = view.project(X[None])[0][0]
    assert sp.point is not None and np.linalg.norm(sp.point - truth) < 1.0  # the projective intersection
    assert sp.behind == behind and abs(sp.side_vote) > 0.9
