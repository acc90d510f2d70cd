"""Ranks of the multi-view words: the full aggregation (with rank cleaning), the warm-started
update for one new photo, and the normalised rank table readers look words up in.

``full_ranks`` and ``update_ranks_incremental`` work on a ``Draft`` (sofa_store.state): they
replace its rank fields (and, when cleaning, its table and the ok arrays of the photos they
reject from, Draft.reject) with new values, never writing into an array of the state it came from.
"""

from __future__ import annotations

import numpy as np

from sofa_store import aggregate_lsq as lsq
from sofa_store.aggregate_markov import markov_order
from sofa_store.config import StoreConfig
from sofa_store.state import Draft, ObservationTable, RankState
from sofa_store.table import build_table, word_ranges


def axis_u(t: ObservationTable, rows: np.ndarray, axis: int) -> np.ndarray:
    """(K,) position of the rows along ``axis`` (0 = x, 1 = y) as a share of the photo's size."""
    return t.xy[rows, axis] / t.size[rows, axis]


def compact(wids: np.ndarray, words: np.ndarray) -> np.ndarray:
    """(K,) compact solution index of each of ``words`` (all must be in ``wids`` (W,))."""
    order = np.argsort(wids, kind="stable")
    return order[np.searchsorted(wids[order], words)]


def rank_table(ranks: RankState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(word ids (W,) int64 sorted, rank x (W,), rank y (W,)): each word's place in the global
    order along the axis, normalised to [0, 1] (0 = leftmost / topmost), ties broken by word id."""
    W = len(ranks.wids)
    if W == 0 or ranks.sol[0] is None:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0)
    rk = []
    for a in (0, 1):
        sol = ranks.sol[a]
        assert sol is not None  # both axes are fitted together: sol[1] is set when sol[0] is
        r = sol.r[:W]
        pos = np.empty(W)
        pos[np.lexsort((ranks.wids, r))] = np.arange(W, dtype=np.float64)
        rk.append(pos / max(1, W - 1))
    order = np.argsort(ranks.wids)
    return ranks.wids[order].copy(), rk[0][order], rk[1][order]


def update_ranks_incremental(d: Draft, pid: str, c: StoreConfig) -> None:
    """Place the photo ``pid`` (already appended to d.table) in the ranks: its (s, b) and the
    coordinates of its words are refitted from all their observations (lsq.add_photo)."""
    t = d.table
    p = t.pidx[pid]
    s0, s1 = t.rows[pid]
    mine = np.arange(s0, s1)[t.mv[s0:s1]]
    if len(mine) == 0:
        # nothing ranked in this photo: keep a placeholder photo entry
        for a in (0, 1):
            sol = d.sol[a]
            if sol is not None and len(sol.s) <= p:
                d.sol[a] = lsq.LsqSolution(sol.r, np.append(sol.s, 1.0), np.append(sol.b, 0.0), sol.weight, sol.sigma)
        return
    words = t.word[mine]
    fresh = [int(w) for w in words if int(w) not in d.widx]
    if fresh:
        d.widx.update({w: len(d.wids) + i for i, w in enumerate(fresh)})
        d.wids = np.concatenate([d.wids, np.array(fresh, np.int64)])
    lo, hi = word_ranges(t, words)
    rows = np.concatenate([t.sw_rows[a:b] for a, b in zip(lo, hi, strict=True)])
    rows = rows[t.mv[rows]]
    cidx = compact(d.wids, t.word[rows])
    for a in (0, 1):
        sol = d.sol[a]
        if sol is None:
            sol = lsq.LsqSolution(np.zeros(0), np.ones(p), np.zeros(p), np.ones(0), 0.05)
        if len(sol.s) < p:
            sol = lsq.LsqSolution(
                sol.r,
                np.append(sol.s, np.ones(p - len(sol.s))),
                np.append(sol.b, np.zeros(p - len(sol.b))),
                sol.weight,
                sol.sigma,
            )
        d.sol[a] = lsq.add_photo(
            sol,
            cidx,
            t.photo[rows],
            axis_u(t, rows, a),
            p,
            len(d.wids),
            rounds=c.incr_rounds,
            huber=c.lsq_huber,
        )


def _set_words(d: Draft, t: ObservationTable) -> tuple[np.ndarray, np.ndarray]:
    """The ranked words of ``t`` into d.wids / d.widx; returns (multi-view rows (M,), their compact word (M,))."""
    rows = np.flatnonzero(t.mv)
    d.wids, cidx = np.unique(t.word[rows], return_inverse=True)
    d.widx = {int(w): i for i, w in enumerate(d.wids)}
    return rows, cidx


def full_ranks(d: Draft, c: StoreConfig, *, clean: bool) -> None:
    """Aggregate the ranks of all multi-view words of d.table from scratch (with rank cleaning
    unless ``clean`` is False: a burst's interim solve, cleaned at the next rebuild)."""
    t = d.table
    rows, cidx = _set_words(d, t)
    P = len(t.ids)
    W = len(d.wids)
    if W == 0:
        d.sol = [None, None]
        return
    sols: list[lsq.LsqSolution] = []
    for a in (0, 1):
        sols.append(
            lsq.solve(
                cidx,
                t.photo[rows],
                axis_u(t, rows, a),
                W,
                P,
                rounds=c.lsq_rounds,
                huber=c.lsq_huber,
                iter_lim=c.lsq_iter_lim,
            )
        )
    if c.rank_clean and clean:
        bad = np.zeros(len(rows), bool)
        for a in (0, 1):
            e = sols[a].residuals(cidx, t.photo[rows], axis_u(t, rows, a))
            bad |= np.abs(e) > max(c.rank_clean_sigma * sols[a].sigma, c.rank_clean_min)
        if bad.any():
            d.reject(t, rows[bad])
            d.table = t = build_table(t.ids, d.photos.features, d.leaf, d.ok, c.min_photos_per_word)
            old_r = [s.r for s in sols]
            old_wids = d.wids
            rows, cidx = _set_words(d, t)
            W = len(d.wids)
            pos = np.searchsorted(old_wids, d.wids)
            sols = []
            for a in (0, 1):
                # warm start from the first fit: the words kept keep their coordinates
                init = lsq.solve(cidx, t.photo[rows], axis_u(t, rows, a), W, P, rounds=0, iter_lim=c.lsq_iter_lim)
                init.r = old_r[a][pos]
                sols.append(
                    lsq.solve(
                        cidx,
                        t.photo[rows],
                        axis_u(t, rows, a),
                        W,
                        P,
                        rounds=max(2, c.lsq_rounds // 2),
                        huber=c.lsq_huber,
                        iter_lim=c.lsq_iter_lim,
                        init=init,
                    )
                )
    if c.aggregator == "markov":
        d.markov_finished = True
        for a in (0, 1):
            res = markov_order(
                cidx,
                t.photo[rows],
                t.xy[rows, a],
                W,
                time_limit_s=c.markov_time_limit_s,
                power_iters=c.markov_power_iters,
                tol=c.markov_tol,
            )
            d.markov_finished &= res.finished
            r = np.empty(W)
            r[res.order] = np.arange(W, dtype=np.float64)
            r = (r - r.mean()) / (r.std() or 1.0)
            s, b = lsq._fit_photos(
                cidx,
                t.photo[rows],
                axis_u(t, rows, a),
                r,
                np.ones(len(rows)),
                P,
                np.ones(P),
                np.zeros(P),
            )
            sols[a] = lsq.LsqSolution(r, s, b, np.ones(len(rows)), sols[a].sigma)
    d.sol = list(sols)
