"""The paper's rank aggregation (§3.3.2), faithfully, as the reference.

Graph: one node per word; for every photo and every pair of its words i, j with x_i < x_j the
edge (i, j) gains x_j - x_i (the vote that i comes before j). Of the two directions of a pair
only the heavier is kept. The Markov chain M is the row-normalised weight matrix (a node with
no outgoing edge keeps its mass: a self loop). From the uniform distribution, power iterations
run until the distribution is steady; the state with the highest probability is the element
ranked LAST; it is removed (its row and column) and the process repeats. One power solve per
word makes it O(W * iterations * edges): it is stopped at ``time_limit_s`` and the words not
yet removed are then ordered by the last stationary vector (reported as not finished).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class MarkovResult:
    order: np.ndarray  # (W,) word indices, first = leftmost (smallest coordinate)
    finished: bool  # False when the time limit stopped the chain early
    removed: int  # number of states removed by power iterations before stopping
    seconds: float  # time spent


def vote_matrix(word: np.ndarray, photo: np.ndarray, pos: np.ndarray, n_words: int) -> sp.csr_matrix:
    """(W, W) sparse w(e_ij) = sum over photos of (x_j - x_i) for pairs with x_i < x_j, with only the
    heavier of (i, j) and (j, i) kept."""
    word = np.asarray(word, np.int64)
    photo = np.asarray(photo, np.int64)
    pos = np.asarray(pos, np.float64)
    rows, cols, vals = [], [], []
    order = np.argsort(photo, kind="stable")
    cuts = np.flatnonzero(np.diff(photo[order])) + 1
    for idx in np.split(order, cuts):
        if len(idx) < 2:
            continue
        w = word[idx]
        x = pos[idx]
        d = x[None, :] - x[:, None]  # d[a, b] = x_b - x_a
        a, b = np.nonzero(d > 0)
        rows.append(w[a])
        cols.append(w[b])
        vals.append(d[a, b])
    if not rows:
        return sp.csr_matrix((n_words, n_words))
    W = sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_words, n_words)
    ).tocsr()
    W.sum_duplicates()
    # keep the heavier direction of each pair
    WT = W.T.tocsr()
    keep = W - W.minimum(WT)  # w_ij - min(w_ij, w_ji): > 0 only where w_ij > w_ji
    keep = (W.multiply(keep > 0)).tocsr()
    keep.eliminate_zeros()
    return keep


def markov_order(
    word: np.ndarray,
    photo: np.ndarray,
    pos: np.ndarray,
    n_words: int,
    *,
    time_limit_s: float = 60.0,
    power_iters: int = 100,
    tol: float = 1e-9,
) -> MarkovResult:
    """Global order of n_words words from per-photo positions (see module docstring)."""
    t0 = time.perf_counter()
    W = vote_matrix(word, photo, pos, n_words)
    WT = W.T.tocsr()  # pi M = ((pi / rowsum) @ W): use W^T @ v
    alive = np.ones(n_words, bool)
    rowsum = np.asarray(W.sum(axis=1)).ravel()
    eps = 1e-9 * (float(W.data.max()) if W.nnz else 1.0)  # float leftovers of removed weight
    last_first: list[int] = []
    pi = np.full(n_words, 1.0 / max(n_words, 1))
    finished = True
    for _ in range(n_words):
        if time.perf_counter() - t0 > time_limit_s:
            finished = False
            break
        n_alive = int(alive.sum())
        pi = np.where(alive, 1.0 / n_alive, 0.0)
        sink = alive & (rowsum <= eps)
        inv = np.where(alive & ~sink, 1.0 / np.maximum(rowsum, 1e-300), 0.0)
        for _ in range(power_iters):
            nxt = (WT @ (pi * inv)) * alive + pi * sink
            s = nxt.sum()
            if s > 0:
                nxt /= s
            delta = np.abs(nxt - pi).sum()
            pi = nxt
            if delta < tol:
                break
        top = int(np.argmax(np.where(alive, pi, -1.0)))
        last_first.append(top)
        alive[top] = False
        # remove the state: its column no longer receives mass; rows lose that weight
        a, b = WT.indptr[top], WT.indptr[top + 1]
        rowsum[WT.indices[a:b]] -= WT.data[a:b]
        WT.data[a:b] = 0.0
    removed = len(last_first)
    rest = np.flatnonzero(alive)
    # unfinished: remaining words ordered by the last distribution (highest = rightmost)
    rest = rest[np.argsort(pi[rest], kind="stable")]
    order = np.concatenate([rest, np.array(last_first[::-1], np.int64)]).astype(np.int64)
    return MarkovResult(order=order, finished=finished, removed=removed, seconds=time.perf_counter() - t0)
