"""Rank aggregation (robust least squares, the paper's Markov chain), Kendall distance, intervals."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from simulations.bench.bench_aggregate import make_inputs
from sofa_store import aggregate_lsq as lsq
from sofa_store.aggregate_markov import markov_order, vote_matrix
from sofa_store.intervals import axis_interval, interval, overlap_share
from sofa_store.kendall import discordant_share, mean_photo_distance


def test_discordant_share_known_cases():
    a = np.arange(10.0)
    assert discordant_share(a, a) == pytest.approx(0.0, abs=1e-12)
    assert discordant_share(a, -a) == pytest.approx(1.0)
    assert discordant_share(np.array([0.0, 1, 2]), np.array([1.0, 0, 2])) == pytest.approx(1 / 3)
    assert np.isnan(discordant_share(np.array([1.0]), np.array([2.0])))
    photo = np.array([0, 0, 0, 1, 1, 1])
    pos = np.array([1.0, 2, 3, 1, 2, 3])
    glob = np.array([1.0, 2, 3, 3, 2, 1])
    assert mean_photo_distance(photo, pos, glob) == pytest.approx(0.5)


def test_intervals_deciles_and_overlap():
    r = np.linspace(0, 1, 101)
    lo, hi = axis_interval(r)
    # first decile: 11 ranks 0..0.10 -> median 0.05; last decile 0.90..1 -> 0.95
    assert lo == pytest.approx(0.05) and hi == pytest.approx(0.95)
    assert np.isnan(axis_interval(np.array([np.nan]))[0])
    iv = interval(np.array([0.1, 0.2, 0.3]), np.array([0.5, 0.6, 0.7]))
    assert iv == pytest.approx((0.1, 0.3, 0.5, 0.7))
    a = (0.0, 0.5, 0.0, 1.0)
    assert overlap_share(a, a) == pytest.approx(1.0)
    assert overlap_share(a, (0.25, 1.0, 0.0, 1.0)) == pytest.approx(0.5)
    assert overlap_share(a, (0.6, 1.0, 0.0, 1.0)) == 0.0
    assert overlap_share(a, (0.0, 0.5, 0.5, 2.0)) == pytest.approx(0.5)


def test_lsq_recovers_true_order_despite_outliers():
    word, photo, u, P, truth = make_inputs(2000, outliers=0.05, seed=1)
    seen = np.bincount(word, minlength=2000) >= 2
    sol = lsq.solve(word, photo, u, 2000, P)
    assert discordant_share(sol.r[seen], truth[seen]) < 0.005
    assert (sol.s > 0).all()
    # robust weights: the outliers got down-weighted
    e = np.abs(sol.residuals(word, photo, u))
    assert np.median(sol.weight[e > 5 * sol.sigma]) < 0.5
    # without robust weights the order is worse
    plain = lsq.solve(word, photo, u, 2000, P, huber=1e6)
    assert discordant_share(plain.r[seen], truth[seen]) >= discordant_share(sol.r[seen], truth[seen])


def test_lsq_warm_start_for_one_more_photo():
    word, photo, u, P, truth = make_inputs(1500, seed=2)
    last = P - 1
    rest = photo != last
    # compact word indices: words only seen by the last photo are new
    known = np.unique(word[rest])
    remap = np.full(1500, -1)
    remap[known] = np.arange(len(known))
    new_words = np.setdiff1d(np.unique(word[~rest]), known)
    remap[new_words] = len(known) + np.arange(len(new_words))
    W = len(known) + len(new_words)
    sol = lsq.solve(remap[word[rest]], photo[rest], u[rest], len(known), P - 1)
    mine = np.isin(word, word[~rest])
    inc = lsq.add_photo(sol, remap[word[mine]], photo[mine], u[mine], last, W)
    full = lsq.solve(remap[word], photo, u, W, P)
    t = np.empty(W)
    t[remap[np.r_[known, new_words]]] = truth[np.r_[known, new_words]]
    assert len(inc.r) == W and len(inc.s) == P
    assert discordant_share(inc.r, t) < 0.01
    assert abs(discordant_share(inc.r, t) - discordant_share(full.r, t)) < 0.01


def test_lsq_with_no_observation_keeps_identity_photos_and_warns_nothing():
    # rank cleaning can reject every observation of a store: the solve then sees M = 0 and must give
    # the neutral photo fits (scale 1, offset 0) without scipy's FutureWarning on an int64 diagonal
    empty = np.zeros(0, np.int64)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for rounds in (0, 2):
            sol = lsq.solve(empty, empty, np.zeros(0), 0, 3, rounds=rounds)
            assert sol.r.shape == (0,)
            assert sol.s.tolist() == [1.0, 1.0, 1.0] and sol.b.tolist() == [0.0, 0.0, 0.0]
            assert sol.b.dtype == np.float64


def test_vote_matrix_keeps_the_heavier_direction():
    # photo 0: a(0) left of b(1) by 3; photo 1: b left of a by 1; photo 2: a left of b by 2
    word = np.array([0, 1, 0, 1, 0, 1])
    photo = np.array([0, 0, 1, 1, 2, 2])
    pos = np.array([0.0, 3.0, 5.0, 4.0, 1.0, 3.0])
    W = vote_matrix(word, photo, pos, 2).toarray()
    assert W[0, 1] == pytest.approx(5.0) and W[1, 0] == 0.0


def test_markov_reference_orders_a_small_scene():
    word, photo, u, P, truth = make_inputs(200, per_photo=60, coverage=6, outliers=0.0, seed=3)
    res = markov_order(word, photo, u, 200, time_limit_s=120)
    assert res.finished and res.removed == 200
    assert sorted(res.order.tolist()) == list(range(200))
    score = np.empty(200)
    score[res.order] = np.arange(200)
    seen = np.bincount(word, minlength=200) >= 2
    assert discordant_share(score[seen], truth[seen]) < 0.05


def test_markov_time_limit_still_gives_a_permutation():
    word, photo, u, P, _ = make_inputs(300, seed=4)
    res = markov_order(word, photo, u, 300, time_limit_s=0.0)
    assert not res.finished and res.removed == 0
    assert sorted(res.order.tolist()) == list(range(300))
