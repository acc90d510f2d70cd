"""sofa_store.matching against ground truth: a synthetic two-camera scene with known cameras
(robust F recovers the epipolar geometry and rejects the outliers) and descriptors with known
correspondences (every matcher finds the true matches and only them)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sofa_store.matching import (
    DEFAULT,
    MatchConfig,
    Matcher,
    TwoView,
    estimate_fundamental,
    fit_two_view,
    match_descriptors,
    two_view,
)

W, H = 640, 480
K = np.array([[800.0, 0, W / 2], [0, 800.0, H / 2], [0, 0, 1]])

# the three callers' fit settings: guidance (the defaults), the store's word cleaning and bridges,
# match_quality's inlier figure
FITS = {
    "guidance": DEFAULT,
    "store": MatchConfig(threshold_px=3.0, max_iters=2000, min_inliers=0, seed=None),
    "match_quality": MatchConfig(threshold_px=1.0, max_iters=1000, min_inliers=0, seed=None),
}


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def _project(R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of world points X (N, 3) in the camera x = K (R X + t)."""
    x = (K @ (X @ R.T + t).T).T
    return x[:, :2] / x[:, 2:]


def _scene(seed: int = 0, n: int = 300, outliers: int = 100, noise_px: float = 0.5):
    """Camera a = [I | 0], camera b turned 12 deg and moved 1.5 m sideways; points 6-12 m deep.

    Returns pixels in a and b (N, 2) with noise, the true F_ab (x_b^T F x_a = 0), the truth mask
    (N,) of the correspondences that are not outliers, and a noise-free check set (pa, pb)."""
    rng = np.random.default_rng(seed)
    R, t = _rot_y(12.0), -_rot_y(12.0) @ np.array([1.5, 0.2, 0.0])
    X = np.c_[rng.uniform(-3, 3, n + 50), rng.uniform(-2, 2, n + 50), rng.uniform(6, 12, n + 50)]
    pa, pb = _project(np.eye(3), np.zeros(3), X), _project(R, t, X)
    check = pa[n:], pb[n:]
    pa = pa[:n] + rng.normal(0, noise_px, (n, 2))
    pb = pb[:n] + rng.normal(0, noise_px, (n, 2))
    pb[:outliers] = rng.uniform([0, 0], [W, H], (outliers, 2))  # wrong partners anywhere in b
    F_true = np.linalg.inv(K).T @ _skew(t) @ R @ np.linalg.inv(K)
    truth = np.r_[np.zeros(outliers, bool), np.ones(n - outliers, bool)]
    return pa, pb, F_true / np.linalg.norm(F_true), truth, check


def _line_distance(F: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Distance (N,) in pixels of pb (N, 2) to the epipolar lines F [pa, 1] of pa (N, 2)."""
    lines = np.c_[pa, np.ones(len(pa))] @ F.T
    return np.abs(np.sum(lines * np.c_[pb, np.ones(len(pb))], axis=1)) / np.hypot(lines[:, 0], lines[:, 1])


def test_the_scene_is_right():
    """The ground truth itself: noise-free points lie on the true epipolar lines."""
    _, _, F_true, _, (ca, cb) = _scene()
    assert _line_distance(F_true, ca, cb).max() < 1e-9


@pytest.mark.parametrize("caller", sorted(FITS))
def test_robust_f_recovers_the_epipolar_geometry_and_rejects_outliers(caller):
    cfg = FITS[caller]
    pa, pb, F_true, truth, (ca, cb) = _scene()
    est = estimate_fundamental(pa, pb, threshold_px=cfg.threshold_px, confidence=cfg.confidence,
                               max_iters=cfg.max_iters, min_inliers=cfg.min_inliers, seed=cfg.seed)
    assert est is not None
    F, inl = est
    assert F.shape == (3, 3) and np.isclose(np.linalg.norm(F), 1.0)
    assert inl.shape == (len(pa),) and inl.dtype == bool
    assert (inl & truth).sum() >= 0.9 * truth.sum()  # recall of the true correspondences
    # a random wrong partner lands within the threshold of its line with probability ~2 thr / 500 px
    assert (inl & ~truth).sum() <= 2 + int(0.03 * cfg.threshold_px * (~truth).sum())
    # noise-free points of the scene lie on the estimated epipolar lines (within ~1 px) ...
    d = _line_distance(F, ca, cb)
    assert np.median(d) < 0.5 and np.percentile(d, 95) < 1.0
    # ... and the inliers (0.5 px noise) on the true ones
    assert np.median(_line_distance(F_true, pa[inl], pb[inl])) < 1.0


def test_robust_f_refuses_too_few_points_or_inliers():
    pa, pb, _, _, _ = _scene(n=40, outliers=0)
    assert estimate_fundamental(pa[:7], pb[:7], min_inliers=0) is None  # 8 points at least
    assert estimate_fundamental(pa[:14], pb[:14]) is None  # fewer than min_inliers (15) putative
    assert estimate_fundamental(pa, pb, min_inliers=41) is None
    assert estimate_fundamental(pa, pb) is not None


def _descriptors(seed: int, n: int, extra_b: int, noise: float):
    """Unit-norm float32 descriptors: b holds noisy copies of a (in a shuffled order) and unrelated
    rows. Returns da (n, 128), db (n + extra_b, 128) and perm with db[k] a copy of da[perm[k]]."""
    rng = np.random.default_rng(seed)
    da = rng.standard_normal((n, 128)) ** 2  # non-negative like SIFT
    perm = rng.permutation(n)
    db = np.vstack([da[perm] + noise * rng.standard_normal((n, 128)), rng.standard_normal((extra_b, 128)) ** 2])
    unit = [(x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32) for x in (da, db)]
    return unit[0], unit[1], perm


@pytest.mark.parametrize(
    "kw",
    [
        dict(matcher=Matcher.EXACT_L2, mutual=True),
        dict(matcher=Matcher.EXACT_L2, mutual=False),
        dict(matcher=Matcher.UNIT_DOT, mutual=True, ratio_both_ways=True),
        dict(matcher=Matcher.UNIT_DOT, mutual=True),
        dict(matcher=Matcher.UNIT_DOT, mutual=False),
        dict(matcher=Matcher.OPENCV_BF, mutual=False),
    ],
    ids=lambda kw: "-".join(f"{k}={getattr(v, 'name', v)}" for k, v in kw.items()),
)
def test_every_matcher_finds_the_true_matches_and_only_them(kw):
    da, db, perm = _descriptors(0, 400, 200, 0.05)
    ia, ib = match_descriptors(da, db, ratio=0.8, **kw)
    assert ia.dtype == np.int64 and ib.dtype == np.int64
    assert np.all(np.diff(ia) > 0)  # sorted by a, one match per a row
    assert len(ia) >= 380
    assert np.array_equal(ia, perm[ib])  # every match is a true one


def test_ratio_test_drops_ambiguous_matches_and_cross_checks_drop_many_to_one():
    da, db, perm = _descriptors(1, 200, 0, 0.02)
    dup = np.vstack([db, db[:10]])  # 10 rows of b twice: their a rows have no clear nearest
    for matcher in Matcher:
        ia, _ = match_descriptors(da, dup, mutual=False, matcher=matcher)
        assert len(ia) == 190 and not np.isin(perm[:10], ia).any()
    # many a rows near one b row: one-way matching keeps them all, the cross checks only one
    rng = np.random.default_rng(2)
    centre = da[:1] + 0.0
    crowd = centre + 0.004 * rng.standard_normal((5, 128)).astype(np.float32)
    crowd /= np.linalg.norm(crowd, axis=1, keepdims=True)
    a = np.vstack([crowd, da[1:50]])
    b = np.vstack([centre, da[1:50] + 0.0])
    one_way, _ = match_descriptors(a, b, ratio=1.0, mutual=False, matcher=Matcher.UNIT_DOT)
    assert np.isin(np.arange(5), one_way).all()
    for kw in (dict(matcher=Matcher.EXACT_L2), dict(matcher=Matcher.UNIT_DOT, ratio_both_ways=True)):
        ia, ib = match_descriptors(a, b, ratio=1.0, mutual=True, **kw)
        assert (ib == 0).sum() == 1 and len(np.unique(ib)) == len(ib)


def test_unsupported_combinations_raise():
    da, db, _ = _descriptors(3, 20, 0, 0.05)
    with pytest.raises(ValueError, match="ratio_both_ways"):
        match_descriptors(da, db, mutual=True, ratio_both_ways=True, matcher=Matcher.EXACT_L2)
    with pytest.raises(ValueError, match="ratio_both_ways"):
        match_descriptors(da, db, mutual=False, ratio_both_ways=True, matcher=Matcher.UNIT_DOT)
    with pytest.raises(ValueError, match="mutual"):
        match_descriptors(da, db, mutual=True, matcher=Matcher.OPENCV_BF)
    for matcher in Matcher:  # no second neighbour: no ratio test, no match
        ia, ib = match_descriptors(da[:1], db, mutual=False, matcher=matcher)
        assert len(ia) == 0 and ia.dtype == np.int64


def test_two_view_matches_and_fits_on_the_scene():
    """Descriptor matching + robust F end to end: the inliers are the true correspondences."""
    pa, pb, F_true, _, _ = _scene(seed=4, n=300, outliers=0)
    da, db, perm = _descriptors(4, 300, 100, 0.05)
    kp_b = np.vstack([pb[perm], np.random.default_rng(5).uniform([0, 0], [W, H], (100, 2))])
    # shuffle a third of a's pixels among themselves: right descriptors, wrong places (outliers)
    kp_a = pa.copy()
    bad = np.arange(0, 300, 3)
    kp_a[bad] = pa[np.roll(bad, 1)]
    tv = two_view(kp_a, da, kp_b, db)
    assert isinstance(tv, TwoView) and tv.n_putative >= 290
    ok = ~np.isin(tv.idx_a, bad)
    assert ok.mean() > 0.97 and tv.n_inliers >= 0.9 * 200
    assert np.array_equal(perm[tv.idx_b], tv.idx_a)
    assert np.median(_line_distance(F_true, tv.pts_a, tv.pts_b)) < 1.0
    # the same fit from the matches themselves, with word correspondences merged in (no duplicates)
    ia, ib = match_descriptors(da, db)
    again = fit_two_view(kp_a, kp_b, ia, ib, seed_pairs=(ia[:20], ib[:20]))
    assert again is not None and again.n_putative == len(ia)
    assert np.array_equal(again.idx_a, tv.idx_a) and np.array_equal(again.F, tv.F)


def test_match_config_is_frozen_and_holds_the_defaults():
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT.ratio = 0.7  # type: ignore[misc]
    assert DEFAULT == MatchConfig()
    assert (DEFAULT.matcher, DEFAULT.ratio, DEFAULT.mutual, DEFAULT.ratio_both_ways) == (
        Matcher.EXACT_L2, 0.8, True, False)
    assert (DEFAULT.threshold_px, DEFAULT.confidence, DEFAULT.max_iters, DEFAULT.min_inliers, DEFAULT.seed) == (
        1.5, 0.999, 5000, 15, 0)


def _two_best_by_sorting(sim: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    s = np.sort(sim, axis=axis)
    return (s[:, -1], s[:, -2]) if axis == 1 else (s[-1], s[-2])


@pytest.mark.parametrize("mutual,both", [(False, False), (True, False), (True, True)])
def test_unit_dot_matches_are_the_ratio_test_on_the_two_best_products(mutual, both):
    """The unit-dot matcher (argmax, then the max with the best masked out) against a plain
    definition: a's nearest b by the largest product, kept when its unit distance is below
    ratio x the second nearest's (by a full sort), mutual and both-ways as documented. Ties
    (rounded descriptors) included: a tie fails the ratio test."""
    rng = np.random.default_rng(4)
    for t in range(60):
        na, nb = (int(x) for x in rng.integers(2, 120, 2))
        base = rng.normal(size=(nb, 16))
        da = base[rng.integers(0, nb, na)] + rng.normal(0, rng.uniform(0.05, 1.0), (na, 16))
        if t % 3 == 0:
            da, base = np.round(da), np.round(base)  # exact ties among products
        da = (da / np.maximum(np.linalg.norm(da, axis=1, keepdims=True), 1e-9)).astype(np.float32)
        db = (base / np.maximum(np.linalg.norm(base, axis=1, keepdims=True), 1e-9)).astype(np.float32)
        ia, ib = match_descriptors(da, db, ratio=0.8, mutual=mutual, ratio_both_ways=both, matcher=Matcher.UNIT_DOT)
        sim = da @ db.T

        def dist(s):
            return np.sqrt(np.maximum(0.0, 2.0 - 2.0 * s))

        a1, a2 = _two_best_by_sorting(sim, 1)
        b1, b2 = _two_best_by_sorting(sim, 0)
        ab, ba = sim.argmax(axis=1), sim.argmax(axis=0)
        want = []
        for i in range(na):
            j = int(ab[i])
            if mutual and ba[j] != i:
                continue
            if not dist(a1[i]) < 0.8 * dist(a2[i]):
                continue
            if both and not dist(b1[j]) < 0.8 * dist(b2[j]):
                continue
            want.append((i, j))
        assert list(zip(ia.tolist(), ib.tolist(), strict=True)) == want
