"""Word observations: which feature of which photo sees which visual word, and word cleaning.

A leaf of the vocabulary tree becomes a *word* (one scene point) when features of at least two
photos fall into it; each photo contributes at most one feature per word, the one nearest the
leaf centroid. Raw words at the paper's t_k = 0.9 are only ~2/3 right on real photos
(DESIGN.md), so observations are cleaned geometrically: for photo pairs sharing many words, a
fundamental matrix is fitted robustly (USAC MAGSAC, ``sofa_store.matching``) to their word
correspondences and each observation collects inlier/outlier votes; an observation with more
outlier than inlier votes is rejected. A pair sharing only a few words is too small a sample for
F, and such pairs are as often look-alike textures as the same scene: ``supported_mask`` keeps a
word only among photos joined by pairs sharing enough words. Pure arrays in, arrays out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from sofa_store.config import StoreConfig
from sofa_store.matching import estimate_fundamental
from sofa_store.threads import ordered_map

_DEFAULT = StoreConfig()


def representatives(leaf: np.ndarray, dist: np.ndarray, max_dist2: float = np.inf) -> np.ndarray:
    """One feature per photo per leaf.

    leaf: (N,) int64 leaf id of each feature of ONE photo; dist: (N,) squared distance to the
    leaf centroid (uint8 descriptor units). Returns (N,) int64: the leaf id for the feature
    nearest its leaf's centroid (ties: lowest feature index), -1 for the others and for
    features farther than sqrt(max_dist2) from the centroid (a leaf of a tree with ~1 feature
    per leaf also holds unrelated descriptors: the radius keeps only near-duplicates).
    """
    leaf = np.where(np.asarray(dist) <= max_dist2, np.asarray(leaf, np.int64), -1)
    out = np.full(len(leaf), -1, np.int64)
    if len(leaf) == 0:
        return out
    order = np.lexsort((np.arange(len(leaf)), np.asarray(dist), leaf))
    first = np.ones(len(order), bool)
    first[1:] = leaf[order[1:]] != leaf[order[:-1]]
    keep = order[first]
    keep = keep[leaf[keep] >= 0]
    out[keep] = leaf[keep]
    return out


@dataclass(frozen=True)
class Observations:
    """Flat table of word observations (one row per (photo, word)), sorted by (photo, feature)."""

    photo: np.ndarray  # (M,) int64 photo index (position in the sorted photo list)
    feature: np.ndarray  # (M,) int64 feature index inside the photo
    word: np.ndarray  # (M,) int64 leaf id
    xy: np.ndarray  # (M, 2) float64 pixel position
    size: np.ndarray  # (M, 2) float64 photo width, height (for normalising positions)

    def __len__(self) -> int:
        return len(self.photo)

    def subset(self, mask: np.ndarray) -> Observations:
        return Observations(self.photo[mask], self.feature[mask], self.word[mask], self.xy[mask], self.size[mask])


def multi_view_mask(obs_photo: np.ndarray, obs_word: np.ndarray, ok: np.ndarray, min_photos: int = 2) -> np.ndarray:
    """(M,) bool: observation is ok and its word has >= min_photos ok observations (one per photo)."""
    m = np.zeros(len(obs_word), bool)
    if not ok.any():
        return m
    w, inv, cnt = np.unique(obs_word[ok], return_inverse=True, return_counts=True)
    good = cnt[inv] >= min_photos
    m[np.flatnonzero(ok)[good]] = True
    return m


def shared_counts(obs_photo: np.ndarray, obs_word: np.ndarray, n_photos: int) -> sp.csr_matrix:
    """(P, P) sparse counts of words shared by each photo pair (diagonal = words per photo)."""
    if len(obs_word) == 0:
        return sp.csr_matrix((n_photos, n_photos), dtype=np.int64)
    _, wi = np.unique(obs_word, return_inverse=True)
    A = sp.csr_matrix((np.ones(len(wi), np.int64), (obs_photo, wi)), shape=(n_photos, int(wi.max()) + 1))
    return (A @ A.T).tocsr()


def choose_pairs(
    S: sp.csr_matrix, min_shared: int, max_partners: int, only: np.ndarray | None = None
) -> list[tuple[int, int]]:
    """Photo pairs (a < b) to verify: for each photo (or each in ``only``), its partners sharing at
    least min_shared words, the max_partners sharing most (ties by index). Sorted, unique."""
    pairs: set[tuple[int, int]] = set()
    rows = range(S.shape[0]) if only is None else [int(i) for i in only]
    for a in rows:
        start, end = S.indptr[a], S.indptr[a + 1]
        cols = S.indices[start:end]
        vals = S.data[start:end]
        sel = (cols != a) & (vals >= min_shared)
        cols, vals = cols[sel], vals[sel]
        if len(cols) == 0:
            continue
        order = np.lexsort((cols, -vals))[:max_partners]
        for b in cols[order]:
            pairs.add((min(a, int(b)), max(a, int(b))))
    return sorted(pairs)


def geometric_votes(
    obs_photo: np.ndarray,
    obs_word: np.ndarray,
    obs_xy: np.ndarray,
    n_photos: int,
    *,
    min_shared: int = _DEFAULT.geo_min_shared,
    max_partners: int = _DEFAULT.geo_max_partners,
    threshold: float = _DEFAULT.geo_threshold_px,
    max_iters: int = _DEFAULT.geo_max_iters,
    confidence: float = _DEFAULT.geo_confidence,
    min_inlier_share: float = _DEFAULT.geo_min_inlier_share,
    only: np.ndarray | None = None,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Inlier and outlier votes (M,) int64 of each observation, and the number of pairs fitted.

    Observations are the rows of multi-view words (one per photo per word), obs_xy (M, 2) their
    pixel positions; a pair's word correspondences are checked by a robust F (threshold in pixels).
    With ``only`` (photo indices) just the pairs of those photos are checked (incremental ingest).
    The pairs are fitted on ``threads`` threads (OpenCV's USAC seeds its own generator per call:
    the same fits in any thread) and their votes added in pair order: the same result.
    """
    M = len(obs_word)
    inl = np.zeros(M, np.int64)
    outl = np.zeros(M, np.int64)
    S = shared_counts(obs_photo, obs_word, n_photos)
    pairs = choose_pairs(S, min_shared, max_partners, only)
    # per photo: its observation rows sorted by word, for fast intersection
    order = np.lexsort((obs_word, obs_photo))
    bounds = np.searchsorted(obs_photo[order], np.arange(n_photos + 1))
    per_photo = [order[bounds[p] : bounds[p + 1]] for p in range(n_photos)]
    def fit(pair: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        ra, rb = per_photo[pair[0]], per_photo[pair[1]]
        _, ia, ib = np.intersect1d(obs_word[ra], obs_word[rb], assume_unique=True, return_indices=True)
        if len(ia) < max(8, min_shared):
            return None
        ra, rb = ra[ia], rb[ib]
        # any inlier count is a fit here (min_inliers=0): the share below decides; the store never
        # seeds OpenCV's RNG (seed=None)
        est = estimate_fundamental(obs_xy[ra], obs_xy[rb], threshold_px=threshold, confidence=confidence,
                                   max_iters=max_iters, min_inliers=0, seed=None)
        if est is None or est[1].mean() < min_inlier_share:
            return None
        return ra, rb, est[1]

    fitted = 0
    for r in ordered_map(fit, list(pairs), threads):
        if r is None:
            continue
        ra, rb, mask = r
        fitted += 1
        np.add.at(inl, ra[mask], 1)
        np.add.at(inl, rb[mask], 1)
        np.add.at(outl, ra[~mask], 1)
        np.add.at(outl, rb[~mask], 1)
    return inl, outl, fitted


PAIR_BLOCK = 1_000_000  # supported_mask: ordered observer pairs handled at once (bounded memory)


def supported_mask(obs_photo: np.ndarray, obs_word: np.ndarray, n_photos: int, min_shared: int) -> np.ndarray:
    """(M,) bool: the observations kept once words no longer link photo pairs sharing fewer than
    ``min_shared`` words.

    A word ties all its photos together in the rank aggregation. Its observers are grouped by the
    strong pairs among them (pairs sharing >= min_shared words, directly or through other
    observers of the word); the largest group keeps the word (ties: the group holding the lowest
    photo index), the other observations are dropped. Repeated until stable (dropping can shrink
    other pairs below the bar). Depends only on the table's content, not on its row order.
    Words are handled in blocks of at most PAIR_BLOCK observer pairs (a word's groups depend on
    that word alone): all pairs at once took ~1 GB at 2,000 photos of one venue."""
    M = len(obs_word)
    keep = np.ones(M, bool)
    if min_shared <= 1 or M == 0:
        return keep
    while True:
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            return keep
        strong = _strong_pairs(shared_counts(obs_photo[idx], obs_word[idx], n_photos).tocsr(), min_shared)
        order = idx[np.lexsort((obs_photo[idx], obs_word[idx]))]  # by word, then photo
        ws = obs_word[order]
        n = len(order)
        starts = np.flatnonzero(np.r_[True, ws[1:] != ws[:-1]])
        sizes = np.diff(np.r_[starts, n])
        cum = np.cumsum(sizes.astype(np.int64) ** 2)
        ok = np.zeros(n, bool)
        w0 = 0
        while w0 < len(starts):
            done = int(cum[w0 - 1]) if w0 else 0
            w1 = max(w0 + 1, int(np.searchsorted(cum, done + PAIR_BLOCK, "right")))
            r0, r1 = int(starts[w0]), (int(starts[w1]) if w1 < len(starts) else n)
            ok[r0:r1] = _largest_groups(obs_photo[order[r0:r1]], starts[w0:w1] - r0, sizes[w0:w1], strong)
            w0 = w1
        if ok.all():
            return keep
        keep[order[~ok]] = False


def _strong_pairs(S: sp.csr_matrix, min_shared: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A look-up (photo a (K,), photo b (K,)) -> (K,) bool: the pair shares >= min_shared words
    (a dense (P, P) bool table up to 8,192 photos, 64 MB; the sparse counts beyond)."""
    P = S.shape[0]
    if P <= 8192:
        D = np.zeros((P, P), bool)
        coo = S.tocoo()
        D[coo.row, coo.col] = coo.data >= min_shared
        return lambda a, b: D[a, b]
    return lambda a, b: np.asarray(S[a, b]).ravel() >= min_shared


def _largest_groups(
    ph: np.ndarray, starts: np.ndarray, sizes: np.ndarray, strong: Callable[[np.ndarray, np.ndarray], np.ndarray]
) -> np.ndarray:
    """For consecutive words (observer photos ``ph`` (n,), grouped by word: ``starts``/``sizes``
    (G,), each word's observers sorted by photo), (n,) bool: the observer is in its word's largest
    group over strong pairs (ties: the lowest photo) and that group has >= 2 observers."""
    n = len(ph)
    group = np.repeat(np.arange(len(starts)), sizes)
    pos = np.arange(n) - starts[group]  # position inside the word's group (= photo order)
    # every ordered pair of observers of the same word, and whether the pair is strong
    n_pairs = sizes * sizes
    g = np.repeat(np.arange(len(starts)), n_pairs)
    k = np.arange(int(n_pairs.sum())) - np.repeat(np.cumsum(n_pairs) - n_pairs, n_pairs)
    i = starts[g] + k // sizes[g]
    j = starts[g] + k % sizes[g]
    del g, k
    off = i != j
    i, j = i[off], j[off]
    st = strong(ph[i], ph[j])
    i, j = i[st], j[st]
    # connected groups of observers over strong pairs: propagate the lowest position
    lab = pos.copy()
    while True:
        new = lab.copy()
        np.minimum.at(new, i, lab[j])
        if np.array_equal(new, lab):
            break
        lab = new
    # per word the largest group keeps it (ties: the lowest label, i.e. the lowest photo)
    big = int(sizes.max()) + 1
    key = group * big + lab
    uk, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    ug = uk // big
    pick = np.lexsort((uk, -cnt, ug))
    first = np.r_[True, ug[pick][1:] != ug[pick][:-1]]
    best = np.zeros(len(uk), bool)
    best[pick[first]] = True
    return best[inv] & (cnt[inv] >= 2)
