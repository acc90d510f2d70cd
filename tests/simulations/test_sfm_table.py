"""The SfM baseline of Table 2 against the world's ground truth: a tiny pycolmap reconstruction recovers
the cameras' relative rotations, and SfM guidance points Bob's camera at the true P_T; the subset
choice covers Bob's rotation path."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from simulations.sfm_table import SfmTableConfig, path_cameras, subset_order, view_order


@pytest.fixture(scope="module")
def world():
    from simulations.world import make_world

    return make_world("urban1", seed=0)


def _half(img: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image at half size (INTER_AREA) and its intrinsics (pixel centres: x' = x / 2 - 1/4)."""
    S = np.array([[0.5, 0, -0.25], [0, 0.5, -0.25], [0, 0, 1.0]])
    return cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA), S @ K


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


@pytest.mark.slow
def test_tiny_reconstruction_matches_the_world_and_guides_to_the_true_target(world, tmp_path):
    pytest.importorskip("pycolmap", reason="pycolmap (the optional `sfm` extra) is not installed")
    from dataclasses import replace

    from peer.geometry.camera import Camera
    from simulations.sfm_table import (
        _pose,
        direction_in_initial,
        judge_direction,
        reconstruct,
        relative_rotation_errors,
        target_from_model,
    )

    cams = world.crowd_cameras(40)
    share = np.array([world.overlap(cams[0], c, grid=(16, 9)) for c in cams])
    share[0] = np.inf
    pick = [int(j) for j in np.argsort(-share)[:6]]  # photo 0 and the five that see most of its view
    images, Ks, truth = {}, {}, {}
    for j in pick:
        img, cam = world.photo(j)
        small, K = _half(img, cam.K)
        name = f"{j:04d}.png"
        cv2.imwrite(str(tmp_path / name), small)
        images[name], Ks[name] = str(tmp_path / name), K
        truth[name] = Camera(K, cam.R, cam.t, small.shape[1], small.shape[0])
    cfg = replace(SfmTableConfig(), max_features=2000)
    models, times = reconstruct(tmp_path / "sfm", images, Ks, cfg)
    assert models, "no reconstruction"
    rec = models[0]
    assert rec.num_reg_images() >= 5
    errs = relative_rotation_errors(models, truth)
    assert len(errs) >= 10
    assert max(errs) < 1.0  # degrees; measured 0.05 at full size

    # SfM guidance: P_T behind the centre of one photo (I_d), seen from photo 0 (Bob's I^0).
    names = [n for n in truth if (im := rec.find_image_with_name(n)) is not None and im.has_pose]
    n0 = f"{pick[0]:04d}.png"
    assert n0 in names
    nd = next(n for n in names if n != n0)
    cd = truth[nd]
    centre = np.array([(cd.width - 1) / 2.0, (cd.height - 1) / 2.0])
    X = world.point_at(cams[int(nd[:4])], centre * 2 + 0.5)  # the same scene point at full resolution
    P, info = target_from_model(rec, nd, centre, cfg, image_dir=tmp_path, exclude=(n0,))
    assert P is not None, info
    assert info["depth_from"] == "sweep", info
    P_med, _ = target_from_model(rec, nd, centre, cfg)  # without the photos: the sparse points' median
    assert _angle(direction_in_initial(rec, n0, P_med), np.asarray(truth[n0].R) @ (X - truth[n0].center)) < 3.0
    d = direction_in_initial(rec, n0, P)
    c0 = truth[n0]
    d_true = np.asarray(c0.R) @ (X - c0.center)
    assert _angle(d, d_true) < 1.5
    ok, err = judge_direction(c0, d, X)
    assert ok and err < 1.5
    # A wrong depth must show: P_T at half the depth is a different direction from photo 0.
    R, t = _pose(rec.find_image_with_name(nd))
    P_half = R.T @ ((R @ P + t) * 0.5 - t)
    assert _angle(direction_in_initial(rec, n0, P_half), d_true) > 2.0
    # Nested use: nothing new to extract or match the second time.
    _, again = reconstruct(tmp_path / "sfm", images, Ks, cfg)
    assert again["extract_cpu_s"] < 0.5 and again["match_cpu_s"] < 0.5


def test_path_views_and_subset_cover_bobs_rotation(world):
    from simulations.evaluate import target_centred
    from simulations.pairs import face_point

    cams = world.crowd_cameras(30)
    bob = world.bob_cameras(1, seed=3)[0]
    dest = 7
    X = world.point_at(cams[dest], (640, 360))
    views = path_cameras(bob, X, 3)
    assert np.allclose(views[0].R, bob.R) and np.allclose(views[0].center, bob.center)
    assert target_centred(views[-1], X) and not np.allclose(views[-1].R, bob.R)
    assert np.allclose(views[-1].R, face_point(bob, X).R, atol=1e-9)
    assert view_order(5) == [0, 4, 2, 1, 3] and sorted(view_order(6)) == list(range(6))

    pair = SimpleNamespace(destination=dest, initial=bob, target_array=X)
    cfg = SfmTableConfig(path_views=3)
    order = subset_order(world, [pair], 30, cfg)
    assert sorted(order) == list(range(30)) and order[0] == dest
    # The next photo is the one that sees most of Bob's first view (ground truth overlap).
    share = [world.overlap(views[0], c, grid=(16, 9)) for c in cams]
    share[dest] = -1
    assert order[1] == int(np.argmax(share)) and share[order[1]] >= cfg.min_view_overlap
