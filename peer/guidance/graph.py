"""The photo-overlap graph: how many overlapping-photo hops separate a scene point from the target.

Two store photos are adjacent when they share at least ``min_shared`` SOFA words (on park1, 5
shared words: 97% of such pairs truly overlap). Hops are counted from the photos that hold the
target (breadth first); a word's hop is the smallest hop of the photos that see it. Where the
crowd surrounds the scene the global x order of SOFA is a circle cut open somewhere, so the rank of
B_T left or right of B_c may point the long way round (or away); the graph has no seam. The planner
uses it to keep only intermediate words closer to the target than the view's centre. Pure arrays.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping

import numpy as np
import scipy.sparse as sp


def shared_words(words: Mapping[str, np.ndarray]) -> tuple[list[str], np.ndarray]:
    """(photo ids, shared-word counts (P, P) int, zero diagonal) from photo id -> word ids (-1 = none)."""
    ids = sorted(words)
    uniq = [np.unique(np.asarray(words[p], np.int64)[np.asarray(words[p]) >= 0]) for p in ids]
    allw = np.unique(np.concatenate(uniq)) if uniq and any(len(u) for u in uniq) else np.zeros(0, np.int64)
    rows = np.concatenate([np.full(len(u), i) for i, u in enumerate(uniq)]) if uniq else np.zeros(0, int)
    cols = np.concatenate([np.searchsorted(allw, u) for u in uniq]) if uniq else np.zeros(0, int)
    M = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(ids), len(allw)))
    A = np.asarray((M @ M.T).todense(), np.int64)
    np.fill_diagonal(A, 0)
    return ids, A


def spread_order(ids: list[str], shared: np.ndarray, seeds: Mapping[str, float], limit: int) -> list[str]:
    """Up to ``limit`` photo ids, grown from ``seeds`` (photo id -> score, e.g. words shared with
    I_d) like a maximum spanning tree: next is the photo sharing the most words with any photo
    already taken (ties: the higher seed score, then the id). The target is carried photo to photo
    along such edges, so the photos a chain of overlaps reaches come before photos that share
    nothing with anything taken (those an order by words shared with I_d alone leaves last, in id
    order: on park1 it cut off every photo near Bob's seat). ``shared``: (P, P) counts of ``ids``."""
    index = {p: i for i, p in enumerate(ids)}
    n = len(ids)
    seed = np.zeros(n)
    for p, v in seeds.items():
        if p in index:
            seed[index[p]] = float(v)
    best = seed.copy()  # how strongly each photo is tied to what has been taken (the seeds at first)
    taken = np.zeros(n, bool)
    out: list[str] = []
    rank = np.argsort(np.argsort(np.array(ids, dtype=object), kind="stable"), kind="stable")  # id order
    while len(out) < min(limit, n):
        # highest tie first; then the seed score; then the smallest id (deterministic)
        key = np.lexsort((rank, -seed, -best))
        key = key[~taken[key]]
        if not len(key):
            break
        i = int(key[0])
        taken[i] = True
        out.append(ids[i])
        best = np.maximum(best, shared[i].astype(float))
    return out


def photo_hops(ids: list[str], shared: np.ndarray, sources: Iterable[str], min_shared: int) -> dict[str, int]:
    """Breadth-first hops from the source photos over edges sharing >= min_shared words; unreachable
    photos are left out."""
    index = {p: i for i, p in enumerate(ids)}
    adj = shared >= min_shared
    hops = {index[s]: 0 for s in sources if s in index}
    q = deque(hops)
    while q:
        i = q.popleft()
        for j in np.flatnonzero(adj[i]):
            if int(j) not in hops:
                hops[int(j)] = hops[i] + 1
                q.append(int(j))
    return {ids[i]: h for i, h in hops.items()}


def word_hops(words: Mapping[str, np.ndarray], hops: Mapping[str, int]) -> tuple[np.ndarray, np.ndarray]:
    """(sorted word ids (W,), hop of each (W,)): the smallest hop of the photos that see the word."""
    ws, hs = [], []
    for p, h in hops.items():
        w = np.unique(np.asarray(words[p], np.int64))
        w = w[w >= 0]
        ws.append(w)
        hs.append(np.full(len(w), h, np.int64))
    if not ws:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    w, h = np.concatenate(ws), np.concatenate(hs)
    order = np.lexsort((h, w))
    w, h = w[order], h[order]
    first = np.r_[True, w[1:] != w[:-1]]
    return w[first], h[first]


def lookup(table: tuple[np.ndarray, np.ndarray], word_ids: np.ndarray) -> np.ndarray:
    """Hop (float, inf when unknown) of each word id (N,) in a word_hops table."""
    w, h = table
    q = np.asarray(word_ids, np.int64)
    out = np.full(len(q), np.inf)
    if len(w) == 0:
        return out
    i = np.clip(np.searchsorted(w, q), 0, len(w) - 1)
    hit = w[i] == q
    out[hit] = h[i[hit]]
    return out


def widest_paths(ids: list[str], shared: np.ndarray, sources: Iterable[str], targets: Iterable[str],
                 min_shared: int = 1) -> dict[str, list[str]]:
    """Target photo id -> the photos from the nearest source to it (source left out, target last)
    along the path whose weakest edge shares the most words (a maximin path: the target is carried
    along it in short, well-matched hops). Targets no path of edges sharing >= min_shared words
    reaches, and sources themselves, are left out. ``shared``: (P, P) counts of ``ids``."""
    index = {p: i for i, p in enumerate(ids)}
    n = len(ids)
    width = np.full(n, -1.0)
    parent = np.full(n, -1)
    src = [index[s] for s in sources if s in index]
    width[src] = np.inf
    done = np.zeros(n, bool)
    want = {index[t] for t in targets if t in index} - set(src)
    w = shared.astype(float)
    w[w < min_shared] = -1.0
    while want - set(np.flatnonzero(done)):
        cand = np.where(done, -2.0, width)
        i = int(np.argmax(cand))  # ties: the smallest index (deterministic)
        if cand[i] < 0:
            break
        done[i] = True
        better = (~done) & (np.minimum(width[i], w[i]) > width)
        width[better] = np.minimum(width[i], w[i][better])
        parent[better] = i
    out: dict[str, list[str]] = {}
    for t in sorted(want):
        if not done[t]:
            continue
        path, i = [], t
        while parent[i] >= 0:
            path.append(ids[i])
            i = int(parent[i])
        out[ids[t]] = path[::-1]
    return out
