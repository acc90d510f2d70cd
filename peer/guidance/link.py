"""Linking a view to stored photos (paper 3.1): a robust F from each candidate photo to the view.

The costly half of a guidance step (descriptor matching and MAGSAC per photo); the supporting set
and the transfer that use these links live in peer.guidance.support. Pure arrays: photos come in
as Features, nothing here reads the store.

Speed: a view feature is compared only with photo features in the same first-level node of the
store's vocabulary tree (searched in its ``coarse_view_nodes`` nearest nodes, so matches across a
node border are kept). With the tree's ~34 top nodes and 6 nodes per view feature: ~5x less CPU
than exact brute force per photo at 1280x720 (19 vs ~100 ms), and F as accurate at the target
(herz-jesus guide cases against ground truth: median line error 1.2 px both; 3 nodes: 12.7 ms,
95% of the exact matches, 1.3-1.7 px). Photos come as ``IndexedFeatures`` (the planner wraps
them once per session): float descriptors and node layout of every photo computed once, reused
by every step.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from peer.config import GuidanceConfig
from peer.geometry.fundamental import (
    GroupedDescriptors,
    TwoView,
    estimate_fundamental,
    fit_two_view,
    match_grouped,
    two_view,
)
from sofa_store.features import Features

_DEFAULT = GuidanceConfig()


@dataclass(frozen=True, eq=False)
class CoarseNodes:
    """The first level of a vocabulary tree, used as a coarse quantiser to restrict matching."""

    centroids: np.ndarray  # (G, 128) float32 node centres, on the uint8 descriptor scale
    half_norms: np.ndarray  # (G,) float32 |c|^2 / 2; inf for absent nodes (never chosen)

    @classmethod
    def from_tree(cls, tree) -> CoarseNodes | None:
        """From a sofa_store VocabTree (its level-0 centroids and validity); None without a tree."""
        if tree is None or not getattr(tree, "centroids", None):
            return None
        c = np.ascontiguousarray(tree.centroids[0], np.float32)
        hn = 0.5 * np.einsum("ij,ij->i", c, c)
        valid = np.asarray(tree.valid[0], bool)
        if valid.sum() < 2:
            return None
        hn[~valid] = np.inf
        return cls(c, hn.astype(np.float32))

    def assign(self, descriptors: np.ndarray, k: int) -> np.ndarray:
        """(N, k) int64: the k nearest nodes of each uint8 descriptor (N, 128), nearest first."""
        X = np.asarray(descriptors, np.float32)
        k = max(1, min(int(k), int(np.isfinite(self.half_norms).sum())))
        d = self.half_norms[None, :] - X @ self.centroids.T  # |x - c|^2 / 2 - |x|^2 / 2
        if k == 1:
            return d.argmin(axis=1)[:, None].astype(np.int64)
        part = np.argpartition(d, k - 1, axis=1)[:, :k]
        order = np.take_along_axis(d, part, axis=1).argsort(axis=1)
        return np.take_along_axis(part, order, axis=1).astype(np.int64)


_last_tree: tuple | None = None  # (tree, CoarseNodes) of the last tree seen (one store per process, mostly)


def coarse_nodes(tree) -> CoarseNodes | None:
    """CoarseNodes of a vocabulary tree, cached for the last tree (a rebuild gives a new one)."""
    global _last_tree
    if tree is None:
        return None
    last = _last_tree  # one read: another thread may replace it
    if last is not None and last[0] is tree:
        return last[1]
    nodes = CoarseNodes.from_tree(tree)
    _last_tree = (tree, nodes)
    return nodes


class IndexedFeatures(Features):
    """Features with matching caches: float descriptors (read-only) and coarse nodes, computed once.

    Same data and behaviour as the Features it wraps (it is one); build with ``index_features``.
    """

    coarse: CoarseNodes | None = None

    def descriptors_float(self) -> np.ndarray:
        d = self.__dict__.get("_float")
        if d is None:
            d = super().descriptors_float()
            d.setflags(write=False)  # shared by every caller
            object.__setattr__(self, "_float", d)
        return d

    def nodes(self, k: int) -> np.ndarray | None:
        """(N, k) int64 nearest coarse nodes of each feature (None without a quantiser), cached."""
        if self.coarse is None:
            return None
        cache = self.__dict__.setdefault("_nodes", {})
        g = cache.get(k)
        if g is None:
            g = cache[k] = self.coarse.assign(self.descriptors, k)
        return g

    def layout(self, k: int, keep: bool = True) -> GroupedDescriptors | None:
        """Float descriptors laid out by their k nearest coarse nodes (``match_grouped``), cached
        unless ``keep`` is False (a k-node layout holds k copies of the descriptors: ~12 MB per
        photo for k = 6, too much to keep for every store photo a session matches photo to photo)."""
        if self.coarse is None:
            return None
        cache = self.__dict__.setdefault("_layouts", {})
        g = cache.get(k)
        if g is None:
            g = GroupedDescriptors.build(self.descriptors_float(), self.nodes(k), len(self.coarse.centroids))
            if keep:
                cache[k] = g
        return g


def index_features(f: Features, coarse: CoarseNodes | None) -> IndexedFeatures:
    """Wrap Features (no copy of the arrays) with matching caches and a coarse quantiser."""
    if isinstance(f, IndexedFeatures) and f.coarse is coarse:
        return f
    g = IndexedFeatures(f.keypoints, f.descriptors, f.scales, f.angles, f.width, f.height)
    object.__setattr__(g, "coarse", coarse)
    return g


_last_view: tuple | None = None  # (view, IndexedFeatures): the view of the current step, indexed once


def indexed_view(view: Features, coarse: CoarseNodes | None) -> IndexedFeatures:
    """The view with matching caches; the last one is kept, so the calls of one step share them."""
    global _last_view
    last = _last_view  # one read: another thread's step may replace it
    if last is not None and last[0] is view and last[1].coarse is coarse:
        return last[1]
    v = index_features(view, coarse)
    _last_view = (view, v)
    return v


def match_groups(a: Features, b: Features, config: GuidanceConfig = _DEFAULT
                 ) -> tuple[GroupedDescriptors, GroupedDescriptors] | None:
    """Coarse layouts for matching a (photo) against b (view): a by its node, b by its
    ``config.coarse_view_nodes`` nearest nodes; None (exact matching) when ``config.coarse_match``
    is off or a has no quantiser."""
    coarse = getattr(a, "coarse", None)
    if not config.coarse_match or coarse is None:
        return None
    return a.layout(1), indexed_view(b, coarse).layout(config.coarse_view_nodes)


def match_pair(a: Features, b: Features, config: GuidanceConfig = _DEFAULT,
               seed_pairs: tuple[np.ndarray, np.ndarray] | None = None) -> TwoView | None:
    """Robust F from a to b by descriptor matching (plus ``seed_pairs``), within coarse groups
    when ``match_groups`` gives them, else exact brute force."""
    groups = match_groups(a, b, config)
    if groups is None:
        return two_view(a.keypoints, a.descriptors_float(), b.keypoints, b.descriptors_float(),
                        seed_pairs=seed_pairs, ratio=config.ratio, threshold_px=config.f_threshold_px,
                        min_inliers=config.min_f_inliers, seed=config.seed)
    ia, ib = match_grouped(groups[0], groups[1], ratio=config.ratio)
    return fit_two_view(a.keypoints, b.keypoints, ia, ib, seed_pairs=seed_pairs, threshold_px=config.f_threshold_px,
                        min_inliers=config.min_f_inliers, seed=config.seed)


def link_view(
    view: Features,
    photos: Mapping[str, Features],
    ids: Sequence[str],
    config: GuidanceConfig = _DEFAULT,
    word_pairs: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    cache: dict[str, TwoView | None] | None = None,
    memo: dict[str, TwoView | None] | None = None,
) -> dict[str, TwoView]:
    """Robust F from each photo in ``ids`` to the view (a = photo, b = view); only reliable ones.

    ``word_pairs``: photo id -> (photo feature idx, view feature idx) of shared words, merged into
    the descriptor matches. ``cache`` (photo id -> TwoView or None) avoids re-estimating within a
    step. ``memo``: the same for the same view across steps taken again (it does not count as
    tried in ``cache``). A photo is kept when F has at least ``config.min_f_inliers`` inliers.
    """
    out: dict[str, TwoView] = {}
    for pid in ids:
        if cache is not None and pid in cache:
            tv = cache[pid]
        elif memo is not None and pid in memo:
            tv = memo[pid]
            if cache is not None:
                cache[pid] = tv
        else:
            f = photos[pid]
            seeds = None if word_pairs is None else word_pairs.get(pid)
            tv = None
            if config.words_first and seeds is not None and len(seeds[0]) >= config.min_f_inliers:
                # shared words alone (no descriptor matching): fast; kept only when clearly reliable
                tv = _from_pairs(f.keypoints, view.keypoints, seeds, config)
            if tv is None:
                tv = match_pair(f, view, config, seeds)
            if cache is not None:
                cache[pid] = tv
            if memo is not None:
                memo[pid] = tv
        if tv is not None and tv.n_inliers >= config.min_f_inliers:
            out[pid] = tv
    return out


def _from_pairs(kp_a: np.ndarray, kp_b: np.ndarray, pairs: tuple[np.ndarray, np.ndarray],
                config: GuidanceConfig) -> TwoView | None:
    """F from given correspondences only; None unless it keeps ``words_first_inliers`` inliers."""
    ia, ib = (np.asarray(x, np.int64) for x in pairs)
    pa = np.asarray(kp_a, np.float64)[ia]
    pb = np.asarray(kp_b, np.float64)[ib]
    est = estimate_fundamental(pa, pb, threshold_px=config.f_threshold_px,
                               min_inliers=config.words_first_inliers, seed=config.seed)
    if est is None:
        return None
    F, inl = est
    return TwoView(F=F, idx_a=ia[inl], idx_b=ib[inl], pts_a=pa[inl], pts_b=pb[inl], n_putative=int(len(ia)))
