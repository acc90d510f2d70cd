"""Baselines: the transferred point is judged on ground truth like ours; homography chains are exact
on a plane and wrong off it (paper 5); the SfM baseline skips cleanly without pycolmap."""

from __future__ import annotations

import numpy as np
import pytest

from peer.geometry.camera import Camera
from simulations.ground_truth import judge_transfer, ray_of_homogeneous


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


def _features_of(cam: Camera, X: np.ndarray, desc: np.ndarray, rng: np.random.Generator):
    """Synthetic Features: the scene points X (N, 3) that cam sees, with their descriptors (+ noise)."""
    from sofa_store import Features

    px, z = cam.project(X)
    ok = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < cam.width) & (px[:, 1] >= 0) & (px[:, 1] < cam.height)
    kp = (px[ok] + rng.normal(0, 0.3, (ok.sum(), 2))).astype(np.float32)
    d = np.clip(desc[ok].astype(int) + rng.integers(-1, 2, (ok.sum(), 128)), 0, 255).astype(np.uint8)
    n = int(ok.sum())
    return Features(kp, d, np.full(n, 3.0, np.float32), np.zeros(n, np.float32), cam.width, cam.height), ok


def _row_of_cameras(n: int, step: float) -> list[Camera]:
    return [_cam(yaw_deg=0.0, centre=(k * step, 0.0, 0.0)) for k in range(n)]


def _scene(planar: bool, rng: np.random.Generator) -> np.ndarray:
    n = 3000
    x = rng.uniform(-8, 40, n)
    y = rng.uniform(-4, 4, n)
    z = np.full(n, 15.0) if planar else rng.uniform(6.0, 40.0, n)
    return np.c_[x, y, z]


def _transfer_error(planar: bool) -> tuple[float, int]:
    from simulations.baselines import HomographyTransfer
    from sofa_store import Store, StoreConfig

    rng = np.random.default_rng(5)
    X = _scene(planar, rng)
    # Distinct descriptors per scene point: RootSIFT-like non-negative vectors.
    desc = rng.integers(0, 60, (len(X), 128)).astype(np.uint8)
    cams = _row_of_cameras(7, 5.0)  # 5 m apart, 7 views; I^0 (0) and I_d (6) do not overlap
    store = Store(":memory:", config=StoreConfig(geo_check=False))
    try:
        for k in range(1, 7):
            f, _ = _features_of(cams[k], X, desc, rng)
            store.add_photo(f"p{k}", f, K=cams[k].K)
        store.rebuild()
        f0, _ = _features_of(cams[0], X, desc, rng)
        w0 = np.asarray(store.quantize(f0), np.int64)
        ht = HomographyTransfer(store)
        target = np.array([cams[6].width / 2, cams[6].height / 2])
        Xt = cams[6].center + cams[6].rays(target[None])[0] * (15.0 / cams[6].rays(target[None])[0][2])
        truth = cams[0].project(Xt[None])[0][0]
        p, hops, note = ht.transfer(np.asarray(f0.keypoints, float), w0, "p6", target)
        if p is None:
            return float("inf"), hops
        return float(np.linalg.norm(p[:2] / p[2] - truth)), hops
    finally:
        store.close()


@pytest.mark.slow
def test_homography_chain_is_exact_on_a_plane_and_wrong_in_3d():
    err_plane, hops = _transfer_error(planar=True)
    assert hops >= 2  # chained through store photos: I^0 and I_d share nothing
    # The target lies ~1000 px outside I^0 and the chain is fitted on narrow overlaps: a few percent
    # of that distance is the extrapolation of pixel noise (measured: 21 px, 2.4 degrees at f = 500).
    assert err_plane < 40.0
    err_3d, _ = _transfer_error(planar=False)
    assert err_3d > 10 * err_plane  # measured: 580 px; no homography relates 3D views with translation


def test_sfm_baseline_skips_cleanly_without_pycolmap(tmp_path, monkeypatch):
    import sys

    from simulations.baselines import have_pycolmap, sfm_baseline
    from simulations.evaluate import EvalConfig

    monkeypatch.setitem(sys.modules, "pycolmap", None)  # `import pycolmap` now raises ImportError
    assert not have_pycolmap()
    rows = sfm_baseline("park1", tmp_path, EvalConfig(), [20])
    assert rows == [{"skipped": "pycolmap not installed"}]
    assert not (tmp_path / "sfm").exists()  # nothing was started


@pytest.mark.slow
def test_sfm_transfer_points_bob_at_the_true_target(tmp_path):
    """SfM guidance end to end on four half-size photos of a synthetic world with known cameras."""
    pytest.importorskip("pycolmap", reason="pycolmap (the optional `sfm` extra) is not installed")
    import cv2

    from simulations.baselines import sfm_transfer
    from simulations.world import make_world

    world = make_world("urban1", seed=0)
    cams = world.crowd_cameras(40)
    share = np.array([world.overlap(cams[0], c, grid=(16, 9)) for c in cams])
    share[0] = np.inf
    pick = [int(j) for j in np.argsort(-share)[:4]]
    S = np.array([[0.5, 0, -0.25], [0, 0.5, -0.25], [0, 0, 1.0]])  # half size: x' = x / 2 - 1/4
    images, Ks = {}, {}
    for j in pick:
        img, cam = world.photo(j)
        name = "initial.png" if j == pick[0] else f"{j:04d}.png"
        images[name] = cv2.resize(img, (640, 360), interpolation=cv2.INTER_AREA)
        Ks[name] = S @ cam.K
    dest = pick[1]
    X = world.point_at(cams[dest], (640, 360))  # P_T behind I_d's centre (full-size pixel)
    target_half = (np.array([640.0, 360.0]) - 0.5) / 2
    p, info = sfm_transfer(images, "initial.png", f"{dest:04d}.png", tmp_path, target_half, intrinsics=Ks)
    assert p is not None, info
    c0 = cams[pick[0]]
    bob = Camera(S @ c0.K, c0.R, c0.t, 640, 360)
    ok, err = judge_transfer(bob, p, X)
    assert ok and err < 1.5, (err, info)
    assert info["registered"] == 4
