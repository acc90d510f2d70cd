"""Robust F between views against ground-truth cameras (synthetic points and real herz-jesus photos)."""

from __future__ import annotations

import json

import numpy as np
import pytest

import peer.geometry.fundamental as fundamental
import sofa_store.matching as matching
from peer.geometry.camera import Camera, fundamental_from_cameras
from peer.geometry.fundamental import (
    epipolar_distance,
    epipolar_lines,
    estimate_fundamental,
    match_descriptors,
    match_descriptors_grouped,
    two_view,
)


def _cams(shared_data):
    d = json.loads((shared_data / "herz-jesus-p25" / "cameras.json").read_text())
    return {k: Camera.from_json(v) for k, v in d["cameras"].items()}


def _synthetic(seed: int = 0, n: int = 200, outliers: int = 80):
    rng = np.random.default_rng(seed)
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    a = Camera(K, np.eye(3), np.zeros(3), 640, 480)
    ang = np.radians(12.0)
    R = np.array([[np.cos(ang), 0, -np.sin(ang)], [0, 1, 0], [np.sin(ang), 0, np.cos(ang)]])
    b = Camera(K, R, -R @ np.array([1.5, 0.2, 0.0]), 640, 480)
    X = np.c_[rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(6, 12, n)]
    pa, _ = a.project(X)
    pb, _ = b.project(X)
    pa = pa + rng.normal(0, 0.5, pa.shape)
    pb = pb + rng.normal(0, 0.5, pb.shape)
    pb[:outliers] = rng.uniform([0, 0], [640, 480], (outliers, 2))
    return a, b, pa, pb, outliers


def test_magsac_finds_the_inliers_and_the_true_geometry():
    a, b, pa, pb, n_out = _synthetic()
    F, inl = estimate_fundamental(pa, pb, threshold_px=1.5)
    truth = np.r_[np.zeros(n_out, bool), np.ones(len(pa) - n_out, bool)]
    assert (inl & truth).sum() / truth.sum() > 0.9  # recall
    assert (inl & ~truth).sum() <= 3  # a random outlier may land on its line
    # estimated lines agree with the true ones on the clean points
    F_true = fundamental_from_cameras(a, b)
    clean_a, _ = a.project(np.c_[np.zeros(5), np.linspace(-1, 1, 5), np.full(5, 8.0)])
    clean_b, _ = b.project(np.c_[np.zeros(5), np.linspace(-1, 1, 5), np.full(5, 8.0)])
    assert np.median(epipolar_distance(F, clean_a, clean_b)) < 1.5
    assert np.median(epipolar_distance(F_true, clean_a, clean_b)) < 1e-6


def test_too_few_points_gives_none():
    a, b, pa, pb, _ = _synthetic(n=20, outliers=0)
    assert estimate_fundamental(pa[:7], pb[:7]) is None
    assert estimate_fundamental(pa, pb, min_inliers=50) is None


def test_lines_are_in_distance_form():
    F = np.random.default_rng(1).normal(size=(3, 3))
    L = epipolar_lines(F, np.array([[10.0, 20.0], [300.0, -40.0]]))
    assert np.allclose(np.linalg.norm(L[:, :2], axis=1), 1.0)


def test_ratio_test_matching_is_mutual():
    rng = np.random.default_rng(2)
    da = rng.normal(size=(50, 128)).astype(np.float32)
    da /= np.linalg.norm(da, axis=1, keepdims=True)
    perm = rng.permutation(50)
    db = da[perm] + rng.normal(0, 0.01, da.shape).astype(np.float32)
    ia, ib = match_descriptors(da, db)
    assert len(ia) == 50 and np.array_equal(perm[ib], ia)
    dup = np.vstack([db, db[:5]])  # duplicates make the ratio test reject those
    ia2, _ = match_descriptors(da, dup)
    assert len(ia2) == 45


def _unit(x):
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def test_grouped_matching_with_one_group_is_exact_matching():
    rng = np.random.default_rng(3)
    da = _unit(rng.normal(size=(300, 128)))
    perm = rng.permutation(300)
    db = _unit(np.vstack([da[perm[:200]] + rng.normal(0, 0.05, (200, 128)), rng.normal(size=(150, 128))]))
    db[-5:] = db[:5] + 1e-3  # near duplicates: the ratio test rejects their matches
    ia, ib = match_descriptors(da, db)
    ga, gb = match_descriptors_grouped(da, np.zeros(300, int), db, np.zeros((350, 1), int))
    assert len(ia) > 150 and np.array_equal(ia, ga) and np.array_equal(ib, gb)


def test_grouped_matching_finds_matches_across_group_borders_and_no_wrong_ones():
    """Groups = nearest of 8 centres; a noisy copy near a border may fall in another group than
    its original: searching each b row in its 3 nearest groups recovers those matches."""
    rng = np.random.default_rng(4)
    centres = _unit(rng.normal(size=(8, 128)))
    w = rng.uniform(0, 1, (600, 1))  # each descriptor between two centres: many lie near a border
    da = _unit(w * centres[rng.integers(0, 8, 600)] + (1 - w) * centres[rng.integers(0, 8, 600)]
               + rng.normal(0, 0.09, (600, 128)))
    perm = rng.permutation(600)
    db = _unit(da[perm] + rng.normal(0, 0.04, (600, 128)))
    sim_a, sim_b = da @ centres.T, db @ centres.T
    ga = sim_a.argmax(axis=1)
    near_b = np.argsort(-sim_b, axis=1)
    exact = match_descriptors(da, db)
    one = match_descriptors_grouped(da, ga, db, near_b[:, :1])
    three = match_descriptors_grouped(da, ga, db, near_b[:, :3])
    for ia, ib in (exact, one, three):
        assert np.array_equal(perm[ib], ia)  # every match is the true one
    crossing = int((ga[perm] != near_b[:, 0]).sum())  # copies in another group than their original
    assert crossing >= 10
    assert len(one[0]) <= len(exact[0]) - crossing // 2  # one group per b row loses most of them
    assert len(three[0]) >= 0.98 * len(exact[0])


def test_grouped_matching_rejects_bad_groups():
    d = _unit(np.random.default_rng(5).normal(size=(10, 128)))
    with pytest.raises(ValueError, match="groups_a"):
        match_descriptors_grouped(d, np.zeros(9, int), d, np.zeros((10, 1), int))


@pytest.mark.realdata
def test_real_pair_against_ground_truth(shared_data):
    """F between a crop of 0004 and photo 0005 agrees with the calibrated cameras."""
    from peer.features import extract_features, read_image

    cams = _cams(shared_data)
    img = shared_data / "herz-jesus-p25" / "images"
    full = read_image(img / "0004.jpg")
    crop = full[308:716, 922:1536]
    view = cams["0004.jpg"].cropped(922, 308, 614, 408)
    fv = extract_features(crop)
    fp = extract_features(read_image(img / "0005.jpg"))
    tv = two_view(fp.keypoints, fp.descriptors_float(), fv.keypoints, fv.descriptors_float())
    assert tv is not None and tv.n_inliers > 100
    F_true = fundamental_from_cameras(cams["0005.jpg"], view)
    # the inliers are true correspondences
    assert np.median(epipolar_distance(F_true, tv.pts_a, tv.pts_b)) < 1.0
    # and, within the overlap, the estimated lines of the inliers lie where the true lines lie
    Le = epipolar_lines(tv.F, tv.pts_a)
    Lt = epipolar_lines(F_true, tv.pts_a)
    x = tv.pts_b[:, 0]
    ye = -(Le[:, 0] * x + Le[:, 2]) / Le[:, 1]  # near-horizontal lines: y at the match's x
    yt = -(Lt[:, 0] * x + Lt[:, 2]) / Lt[:, 1]
    assert np.median(np.abs(ye - yt)) < 1.5


def test_matching_and_f_are_the_store_modules():
    """One implementation: guidance's names are sofa_store.matching's, not copies."""
    for name in ("GroupedDescriptors", "TwoView", "estimate_fundamental", "fit_two_view", "match_descriptors",
                 "match_descriptors_grouped", "match_grouped", "two_view"):
        assert getattr(fundamental, name) is getattr(matching, name)
