"""Rotations chained over overlapping photos (peer.guidance.chain) against synthetic ground truth.

A crowd stands near the origin (baselines of a metre) and photographs points 8-40 m
away; photos a, b, c, d look 35 deg apart, so only neighbours overlap. Bob's view overlaps a only;
the target is seen by d only, 105 deg to Bob's right.
"""

from __future__ import annotations

import numpy as np

from peer.geometry.camera import Camera
from peer.geometry.fundamental import fit_two_view
from peer.guidance.chain import RotationChains, relative_rotation

W, H = 1280, 720
K = np.array([[1000.0, 0, W / 2], [0, 1000.0, H / 2], [0, 0, 1]])


def _yaw_cam(yaw_deg: float, centre) -> Camera:
    """Camera at ``centre`` looking horizontally at azimuth yaw (deg, > 0 to the right), y down."""
    a = np.radians(yaw_deg)
    z = np.array([np.sin(a), 0.0, np.cos(a)])  # forward
    x = np.array([np.cos(a), 0.0, -np.sin(a)])  # right
    y = np.cross(z, x)  # down
    R = np.vstack([x, y, z])
    return Camera(K, R, -R @ np.asarray(centre, float), W, H)


def _world(seed: int = 0):
    rng = np.random.default_rng(seed)
    az = rng.uniform(-np.pi, np.pi, 6000)
    r = rng.uniform(8.0, 40.0, len(az))  # depth varies: F is well conditioned
    X = np.c_[r * np.sin(az), rng.uniform(-4, 4, len(az)), r * np.cos(az)]
    cams = {
        "view": _yaw_cam(-10.0, [0.0, 0.0, 0.0]),
        "a": _yaw_cam(0.0, [0.8, 0.0, -0.5]),
        "b": _yaw_cam(35.0, [-0.6, 0.1, 0.4]),
        "c": _yaw_cam(70.0, [0.3, 0.0, 0.9]),
        "d": _yaw_cam(105.0, [-0.9, 0.0, -0.2]),
    }
    return X, cams, rng


def _seen(cam: Camera, X: np.ndarray) -> np.ndarray:
    px, z = cam.project(X)
    return (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)


def _pair(X, ca: Camera, cb: Camera, rng, noise_px: float = 0.3):
    both = np.flatnonzero(_seen(ca, X) & _seen(cb, X))
    if len(both) < 30:
        return None
    pa = ca.project(X[both])[0] + rng.normal(0, noise_px, (len(both), 2))
    pb = cb.project(X[both])[0] + rng.normal(0, noise_px, (len(both), 2))
    idx = np.arange(len(both))
    return fit_two_view(pa, pb, idx, idx, threshold_px=1.5, min_inliers=25, seed=0)


def test_relative_rotation_matches_truth():
    X, cams, rng = _world()
    ca, cb = cams["a"], cams["b"]
    tv = _pair(X, ca, cb, rng)
    R = relative_rotation(tv, K, K)
    R_true = cb.R @ ca.R.T  # x_b = R_true x_a + t
    err = np.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1)))
    assert err < 0.5


def _chains(X, cams, rng, broken: set[tuple[str, str]] = frozenset()):
    ids = ["a", "b", "c", "d", "x"]
    shared = np.zeros((5, 5), int)
    for i, j, n in [(0, 1, 40), (1, 2, 40), (2, 3, 40), (0, 4, 90), (4, 3, 90)]:
        shared[i, j] = shared[j, i] = n
    calls: list[tuple[str, str]] = []

    def pair(a, b):
        calls.append((a, b))
        if (a, b) in broken or (b, a) in broken or "x" in (a, b):
            return None  # x: a photo tied to a and d by false word matches only (no geometry)
        return _pair(X, cams[a], cams[b], rng)

    return RotationChains(ids, shared, pair, lambda p: K, min_shared=10, max_verify=10, min_inliers=20), calls


def test_chain_gives_the_way_to_turn_beyond_the_overlap():
    X, cams, rng = _world()
    P = np.array([30 * np.sin(np.radians(100)), 0.5, 30 * np.cos(np.radians(100))])  # seen by d only
    assert _seen(cams["d"], P[None])[0] and not _seen(cams["a"], P[None])[0]
    p_d = cams["d"].project(P[None])[0][0]
    links = {"a": _pair(X, cams["a"], cams["view"], rng)}
    ch, calls = _chains(X, cams, rng)
    cd = ch.direction(links, K, {"d": (p_d, 1.0)})
    assert cd is not None
    # the false shortcut a - x - d is cheaper by shared words; its hops fail and the true chain is used
    assert cd.path == ["a", "b", "c", "d"]
    v = cams["view"].R @ (P - cams["view"].center)
    true_yaw = np.degrees(np.arctan2(v[0], v[2]))  # ~110 deg to the right
    assert true_yaw > 100 and abs(cd.yaw_deg - true_yaw) < 5.0  # baselines of ~1 m at 30 m
    n_calls = len(calls)
    assert ch.direction(links, K, {"d": (p_d, 1.0)}).path == cd.path
    assert len(calls) == n_calls  # verified hops are cached for the session


def test_no_chain_when_a_needed_hop_fails():
    X, cams, rng = _world()
    P = np.array([30 * np.sin(np.radians(100)), 0.5, 30 * np.cos(np.radians(100))])
    p_d = cams["d"].project(P[None])[0][0]
    links = {"a": _pair(X, cams["a"], cams["view"], rng)}
    ch, _ = _chains(X, cams, rng, broken={("b", "c")})
    assert ch.direction(links, K, {"d": (p_d, 1.0)}) is None
    ch, _ = _chains(X, cams, rng)
    assert ch.direction(links, K, {}) is None  # no photo holds the target
