"""Read-only queries over one StoreState (sofa_store.state): what guidance, the peer and the CLI ask.

A ``StoreView`` answers from the state it was made with, whatever the store does afterwards: the
state is never changed (ingest and rebuild publish new states), so a view may be read from any
thread without the store's lock. Its memo (rank table, intervals, Kendall figures, each a pure
function of the state and the config) is filled lazily under the view's own small lock, which
no store operation ever takes.
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sofa_store.config import StoreConfig
from sofa_store.features import Features
from sofa_store.intervals import Interval, interval, overlap_share
from sofa_store.kendall import mean_photo_distance
from sofa_store.ranking import rank_table
from sofa_store.state import StoreState
from sofa_store.table import mv_rows, word_rows
from sofa_store.vocabulary import VocabTree
from sofa_store.words import representatives


class StoreView:
    """The queries of one store state (see module docstring). Word ids are those of the view's
    ``generation``."""

    def __init__(self, state: StoreState, config: StoreConfig) -> None:
        self.state = state
        self.config = config
        self._memo: dict[str, Any] = {}
        self._memo_lock = threading.Lock()

    def _memoised(self, key: str, make: Callable[[], Any]) -> Any:
        v = self._memo.get(key)
        if v is None:
            v = make()  # outside the lock: two first readers may both compute the same value
            with self._memo_lock:
                v = self._memo.setdefault(key, v)
        return v

    # ----------------------------------------------------------------- the state itself ----
    @property
    def tree(self) -> VocabTree | None:
        return self.state.tree

    @property
    def generation(self) -> int:
        return self.state.generation

    @property
    def version(self) -> int:
        return self.state.version

    @property
    def markov_finished(self) -> bool:
        return self.state.markov_finished

    @property
    def last_build_s(self) -> float:
        return self.state.last_build_s

    # --------------------------------------------------------------------------- photos ----
    def photo_ids(self) -> list[str]:
        return sorted(self.state.photos.features)

    def __len__(self) -> int:
        return len(self.state.photos.features)

    def __contains__(self, photo_id: str) -> bool:
        return photo_id in self.state.photos.features

    def _need(self, photo_id: str) -> None:
        if photo_id not in self.state.photos.features:
            raise KeyError(f"no photo {photo_id!r} in the store")

    def features(self, photo_id: str) -> Features:
        self._need(photo_id)
        return self.state.photos.features[photo_id]

    def photo_K(self, photo_id: str) -> np.ndarray | None:
        self._need(photo_id)
        return self.state.photos.K[photo_id]

    def photo_meta(self, photo_id: str) -> dict | None:
        self._need(photo_id)
        return self.state.photos.meta[photo_id]

    # ---------------------------------------------------------------------------- words ----
    def _mv_rows_of(self, photo_id: str) -> np.ndarray:
        self._need(photo_id)
        return mv_rows(self.state.table, photo_id)

    def words_of(self, photo_id: str) -> np.ndarray:
        """(N,) int64 word id of each feature of the photo, -1 = none / single-view / rejected."""
        self._need(photo_id)
        t = self.state.table
        out = np.full(len(self.state.photos.features[photo_id]), -1, np.int64)
        rows = self._mv_rows_of(photo_id)
        out[t.feat[rows]] = t.word[rows]
        return out

    def quantize(self, features: Features, *, min_photos: int | None = None) -> np.ndarray:
        """(N,) int64 word ids of a NEW view (not stored): the word of each feature when the
        feature is the view's nearest to that word and the word is seen in at least
        ``min_photos`` stored photos (default: config.min_photos_per_word, i.e. ranked words), else -1."""
        if not isinstance(features, Features):
            raise ValueError(f"features must be sofa_store.Features, got {type(features).__name__}")
        n = len(features)
        tree = self.state.tree
        if tree is None or n == 0:
            return np.full(n, -1, np.int64)
        mp = self.config.min_photos_per_word if min_photos is None else int(min_photos)
        leaf, dist = tree.quantize(features.descriptors)
        rep = representatives(leaf, dist, self.config.word_radius_d2())
        lo, hi = word_rows(self.state.table, rep)
        if mp <= 1:
            good = (rep >= 0) & (hi > lo)
        else:
            good = (rep >= 0) & ((hi - lo) >= mp)
            if mp == self.config.min_photos_per_word:
                good &= np.isfinite(self.rank_of(rep)[0])
        return np.where(good, rep, -1)

    def photos_with_word(self, word_id: int) -> list[tuple[str, int, np.ndarray]]:
        """(photo id, feature index, xy (2,) pixels) of every stored observation of a multi-view
        word, sorted by photo id."""
        t = self.state.table
        w = int(word_id)
        lo = np.searchsorted(t.sw_words, w, "left")
        hi = np.searchsorted(t.sw_words, w, "right")
        rows = t.sw_rows[lo:hi]
        rows = rows[t.mv[rows]]
        out = [(t.ids[int(t.photo[r])], int(t.feat[r]), t.xy[r].copy()) for r in rows]
        out.sort(key=lambda o: o[0])
        return out

    def words_near(self, photo_id: str, xy: np.ndarray | Sequence[float], k: int = 10) -> np.ndarray:
        """Word ids of the k worded (multi-view) features of the photo nearest pixel xy, nearest first."""
        t = self.state.table
        rows = self._mv_rows_of(photo_id)
        if len(rows) == 0:
            return np.zeros(0, np.int64)
        d = np.linalg.norm(t.xy[rows] - np.asarray(xy, np.float64).reshape(1, 2), axis=1)
        order = np.lexsort((t.word[rows], d))[: max(0, int(k))]
        return t.word[rows[order]].copy()

    def correspondences(self, photo_a: str, photo_b: str) -> tuple[np.ndarray, np.ndarray]:
        """Feature indices (M,), (M,) of photos a and b that share a multi-view word (sorted by word)."""
        t = self.state.table
        ra, rb = self._mv_rows_of(photo_a), self._mv_rows_of(photo_b)
        _, ia, ib = np.intersect1d(t.word[ra], t.word[rb], assume_unique=True, return_indices=True)
        return t.feat[ra[ia]].copy(), t.feat[rb[ib]].copy()

    def observations(self) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every multi-view observation: (photo ids by index, photo index (M,), feature (M,),
        word (M,), xy (M, 2))."""
        t = self.state.table
        rows = np.flatnonzero(t.mv)
        return list(t.ids), t.photo[rows].copy(), t.feat[rows].copy(), t.word[rows].copy(), t.xy[rows].copy()

    # ---------------------------------------------------------------------------- ranks ----
    def _rank_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._memoised("ranks", lambda: rank_table(self.state.ranks))

    def ranks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(word_ids (W,) int64 sorted, rank_x (W,), rank_y (W,)) in [0, 1], 0 = leftmost / topmost;
        only multi-view words."""
        w, x, y = self._rank_table()
        return w.copy(), x.copy(), y.copy()

    def rank_of(self, word_ids: np.ndarray | Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Normalised ranks (rx, ry) of the given words, NaN for unranked ones (and -1)."""
        q = np.asarray(word_ids, np.int64).ravel()
        w, x, y = self._rank_table()
        rx = np.full(len(q), np.nan)
        ry = np.full(len(q), np.nan)
        if len(w) == 0 or len(q) == 0:
            return rx, ry
        i = np.clip(np.searchsorted(w, q), 0, len(w) - 1)
        hit = w[i] == q
        rx[hit], ry[hit] = x[i[hit]], y[i[hit]]
        return rx, ry

    def interval_of_words(self, word_ids: np.ndarray | Sequence[int]) -> Interval:
        """SOFA interval (x0, x1, y0, y1) of a set of words (e.g. a new view's), NaN if none ranked."""
        rx, ry = self.rank_of(word_ids)
        return interval(rx, ry, self.config.interval_decile)

    def _make_intervals(self) -> dict[str, Interval]:
        t = self.state.table
        out: dict[str, Interval] = {}
        rows = np.flatnonzero(t.mv)
        rx, ry = self.rank_of(t.word[rows])
        ph = t.photo[rows]
        order = np.argsort(ph, kind="stable")
        cuts = np.flatnonzero(np.diff(ph[order])) + 1
        for idx in np.split(order, cuts) if len(order) else []:
            out[t.ids[int(ph[idx[0]])]] = interval(rx[idx], ry[idx], self.config.interval_decile)
        return out

    def _intervals(self) -> dict[str, Interval]:
        return self._memoised("intervals", self._make_intervals)

    def interval(self, photo_id: str) -> Interval:
        """SOFA interval of a stored photo (NaN when it has no ranked word)."""
        self._need(photo_id)
        nan = float("nan")
        return self._intervals().get(photo_id, (nan, nan, nan, nan))

    def overlapping(self, interval: Interval, min_overlap: float = 0.0) -> list[tuple[str, float]]:
        """Stored photos whose interval overlaps ``interval``: (photo id, share of ``interval``'s
        area it covers), best first (ties by id); only shares > min_overlap (and > 0)."""
        out = []
        for pid, iv in self._intervals().items():
            s = overlap_share(tuple(interval), iv)  # type: ignore[arg-type]
            if s > 0 and s > min_overlap:
                out.append((pid, s))
        out.sort(key=lambda o: (-o[1], o[0]))
        return out

    def _make_kendall(self) -> tuple[float, float]:
        t = self.state.table
        rows = np.flatnonzero(t.mv)
        rx, ry = self.rank_of(t.word[rows])
        ph = t.photo[rows]
        return mean_photo_distance(ph, t.xy[rows, 0], rx), mean_photo_distance(ph, t.xy[rows, 1], ry)

    def kendall(self) -> tuple[float, float]:
        """Mean Kendall distance between each photo's own x (y) order of its words and the global order."""
        return self._memoised("kendall", self._make_kendall)

    # ------------------------------------------------------------------------ summaries ----
    def bridge_word_base(self) -> int:
        """The lowest word id a bridge (a direct match added at the rebuild) can have: every leaf id
        of the current tree (a base-K number of depth digits) lies below it."""
        tree = self.state.tree
        return int(tree.K**tree.depth) if tree is not None else 0

    def unsettled(self) -> int:
        """Photos stored since the last rebuild (0: the store equals a from-scratch build of its
        photos, the same on every replica holding the same photos)."""
        st = self.state
        n = len(st.photos.features)
        return n - st.built_photos if st.tree is not None else n

    def fingerprint(self) -> str:
        """Short hash of the photo set, the words and the ranks: equal on two stores holding the
        same photos after a rebuild (whatever order the photos came in)."""
        w, x, y = self._rank_table()
        h = hashlib.sha256()
        h.update("\n".join(sorted(self.state.photos.features)).encode())
        h.update(np.asarray(w, np.int64).tobytes())
        h.update(np.round(np.asarray(x, float), 9).tobytes())
        h.update(np.round(np.asarray(y, float), 9).tobytes())
        return h.hexdigest()[:16]

    def stats(self) -> dict:
        st, c = self.state, self.config
        rows = np.flatnonzero(st.table.mv)
        kx, ky = self.kendall()
        n_rej = int(sum(int((~ok).sum()) for ok in st.ok.values()))
        return {
            "photos": len(st.photos.features),
            "features": int(sum(len(f) for f in st.photos.features.values())),
            "words": int(len(np.unique(st.table.word))),
            "multi_view_words": int(len(st.ranks.wids)) if st.ranks.sol[0] is not None else 0,
            "observations": int(len(rows)),
            "rejected_observations": n_rej,
            "kendall_x": kx,
            "kendall_y": ky,
            "generation": st.generation,
            "tree_leaves": st.tree.n_leaves if st.tree is not None else 0,
            "branching": st.tree.K if st.tree is not None else 0,
            "aggregator": c.aggregator,
            "t_k": c.t_k,
            "last_build_s": st.last_build_s,
        }
