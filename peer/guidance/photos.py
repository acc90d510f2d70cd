"""The store as one guidance session reads it: photo features, words and photo-photo F, cached.

Only the store's public query methods are called (``photo_ids``, ``features``, ``words_of``,
``quantize``, ``correspondences``, ``photo_K``) plus its vocabulary ``tree`` (the coarse nodes
that restrict matching), so a read-only snapshot of the store serves as well as the store. The
caches live as long as the session: features with their matching caches, words per photo, the
worded features of every photo in one table, the photo-overlap graph and photo-photo F's.
"""

from __future__ import annotations

import logging

import numpy as np

from peer.config import GuidanceConfig
from peer.geometry.fundamental import TwoView, fit_two_view, match_grouped, two_view
from peer.guidance.graph import shared_words
from peer.guidance.link import IndexedFeatures, coarse_nodes, index_features
from sofa_store.features import Features

log = logging.getLogger(__name__)


class SessionPhotos:
    """Cached reads of ``store`` for one session (see module doc); ``config`` gives the matching
    parameters of ``photo_pair``."""

    def __init__(self, store, config: GuidanceConfig) -> None:
        self.store = store
        self.config = config
        self._features: dict[str, IndexedFeatures] = {}
        self._words: dict[str, np.ndarray] = {}
        # (photo ids, word of every worded feature, owner photo index) for overlap_order
        self._overlap_index: tuple[list[str], np.ndarray, np.ndarray] | None = None
        # photo id -> (sorted unique words, first feature of each) for word_pairs
        self._pair_index: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        # (view words, sorted unique words, first feature of each) of the last view word_pairs saw
        self._pair_view: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._shared_graph: tuple[list[str], np.ndarray] | None = None
        self._photo_pairs: dict[tuple[str, str], TwoView | None] = {}

    def photo_ids(self) -> list[str]:
        return self.store.photo_ids()

    def coarse(self):
        """CoarseNodes of the store's vocabulary tree (None before the first dictionary)."""
        return coarse_nodes(getattr(self.store, "tree", None))

    def features(self, pid: str) -> IndexedFeatures:
        """A store photo's Features with matching caches (float descriptors, coarse nodes)."""
        f = self._features.get(pid)
        if f is None:
            f = self._features[pid] = index_features(self.store.features(pid), self.coarse())
        return f

    def words_of(self, pid: str) -> np.ndarray:
        """(N,) int64 word of each feature of a store photo, -1 none (all -1 when the store has none)."""
        w = self._words.get(pid)
        if w is None:
            try:
                w = self.store.words_of(pid)
            except (KeyError, ValueError) as exc:  # a store-like without words for it: no words
                log.debug("no words for photo %s: %r", pid, exc)
                w = np.full(len(self.features(pid)), -1, np.int64)
            self._words[pid] = w
        return w

    def quantize(self, view: Features) -> np.ndarray:
        """(N,) int64 words of a new view's features (-1: none)."""
        try:
            return np.asarray(self.store.quantize(view), np.int64)
        except (KeyError, ValueError) as exc:  # no dictionary: guidance falls back to descriptor matching
            log.debug("view not quantized: %r", exc)
            return np.full(len(view), -1, np.int64)

    def photo_K(self, pid: str) -> np.ndarray | None:
        """(3, 3) intrinsics of a store photo, None when unknown."""
        try:
            k = self.store.photo_K(pid)
        except KeyError as exc:
            log.debug("no K for photo %s: %r", pid, exc)
            return None
        return None if k is None else np.asarray(k, float)

    def overlap_order(self, view_words: np.ndarray) -> list[tuple[str, int]]:
        """Stored photos by the number of words they share with the view, best first."""
        vw = np.unique(view_words[view_words >= 0])
        ids = self.store.photo_ids()
        # the worded features of every photo in one array, built once per session (and when photos
        # come in): one table lookup per step instead of one set operation per photo
        idx = self._overlap_index
        if idx is None or idx[0] != ids:
            words = [self.words_of(pid) for pid in ids]
            allw = np.concatenate(words) if words else np.zeros(0, np.int64)
            owner = np.repeat(np.arange(len(ids)), [len(w) for w in words])
            keep = allw >= 0
            idx = self._overlap_index = (ids, allw[keep], owner[keep])
        _, allw, owner = idx
        counts = np.zeros(len(ids), np.int64)
        if len(vw) and len(allw):
            table = np.zeros(int(max(allw.max(), vw.max())) + 1, bool)
            table[vw] = True
            counts = np.bincount(owner[table[allw]], minlength=len(ids))
        out = [(pid, int(c)) for pid, c in zip(ids, counts.tolist(), strict=True)]
        out.sort(key=lambda t: (-t[1], t[0]))
        return out

    def word_pairs(self, pid: str, view_words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(photo feature (M,), view feature (M,)) of each shared word, the first feature of a word
        on each side, by shared word id (as np.intersect1d). The sorted words of each photo and of
        the last view are kept, so each call is one binary search."""
        ent = self._pair_index.get(pid)
        if ent is None:
            pw = self.words_of(pid)
            valid_p = np.flatnonzero(pw >= 0)
            up, first = np.unique(pw[valid_p], return_index=True)
            ent = self._pair_index[pid] = (up, valid_p[first])
        last = self._pair_view
        if last is None or last[0] is not view_words:
            valid_v = np.flatnonzero(view_words >= 0)
            uv, first = np.unique(view_words[valid_v], return_index=True)
            last = self._pair_view = (view_words, uv, valid_v[first])
        up, ip = ent
        _, uv, iv = last
        if not len(up) or not len(uv):
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        pos = np.minimum(np.searchsorted(up, uv), len(up) - 1)
        hit = up[pos] == uv
        return ip[pos[hit]].astype(np.int64), iv[hit].astype(np.int64)

    def shared_graph(self) -> tuple[list[str], np.ndarray]:
        """(store photo ids, shared SOFA word counts (P, P)), built once (again when photos come in)."""
        g = self._shared_graph
        if g is None or g[0] != self.store.photo_ids():
            g = self._shared_graph = shared_words({p: self.words_of(p) for p in self.store.photo_ids()})
        return g

    def photo_pair(self, a: str, b: str, min_inliers: int) -> TwoView | None:
        """The robust F between store photos a and b (descriptor matches within shared coarse
        nodes, plus their shared words as seeds), cached; None below ``min_inliers``. One cache
        for the rotation chains and the target's epipolar checks."""
        cfg = self.config
        cache = self._photo_pairs
        if (a, b) not in cache:
            fa, fb = self.features(a), self.features(b)
            try:
                seeds = self.store.correspondences(a, b)
            except (KeyError, ValueError) as exc:  # no words for them: descriptor matches alone
                log.debug("no shared words %s-%s: %r", a, b, exc)
                seeds = None
            least = min(cfg.min_f_inliers, cfg.target_min_f_inliers)
            if fa.coarse is not None and cfg.coarse_match:
                ia, ib = match_grouped(fa.layout(1), fb.layout(cfg.coarse_view_nodes, keep=False), ratio=cfg.ratio)
                cache[(a, b)] = fit_two_view(fa.keypoints, fb.keypoints, ia, ib, seed_pairs=seeds,
                                             threshold_px=cfg.f_threshold_px, min_inliers=least, seed=cfg.seed)
            else:
                cache[(a, b)] = two_view(fa.keypoints, fa.descriptors_float(), fb.keypoints, fb.descriptors_float(),
                                         seed_pairs=seeds, ratio=cfg.ratio, threshold_px=cfg.f_threshold_px,
                                         min_inliers=least, seed=cfg.seed)
        tv = cache[(a, b)]
        return tv if tv is not None and tv.n_inliers >= min_inliers else None
