"""The SOFA store: photos, their features, visual words and the global x/y orders of the words.

Joins the pure parts (vocabulary tree, word observations and cleaning, rank aggregation,
intervals) with the SQLite file (sofa_store.db). See ``Store`` for the public API.

Identity of a word: the id of its vocabulary-tree leaf. Word ids change when the dictionary is
rebuilt (``Store.generation`` counts rebuilds); do not keep them across a rebuild.

Rebuild policy (when the tree no longer fits): a tree trained on the first photos keeps
working for later ones as long as their features still land in leaves that other photos
share. ``add_photo`` rebuilds from scratch (``rebuild()``) when either (a) the store has grown
to ``rebuild_growth`` times the photos the tree was trained on (and at least
``rebuild_min_new`` photos came since), or (b) the share of features that found a multi-view
word, averaged over the last ``rebuild_fit_window`` incremental photos, dropped below
``rebuild_fit_drop`` times the share measured over the photos at build time. Rule (a) keeps the
total work of repeated rebuilds within a constant factor of one build; rule (b) catches a crowd
that turns to a part of the scene the tree never saw.

Rebuild pipeline: dictionary -> one word per photo per leaf -> geometric check of the photo pairs
sharing many words -> first rank fit with rank cleaning -> weak-link cut (a word links photos only
through pairs sharing >= config.link_min_shared words, words.supported_mask) -> bridges for the
photos that fell off the largest linked group (direct matches + F, sofa_store.bridge) -> second
rank fit. Incremental ingests (add_photo between rebuilds) keep the geometric check and the
warm-started ranks only; the cut and the bridges wait for the next rebuild.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import wraps
from typing import Any, TypeVar

import numpy as np

from sofa_store import aggregate_lsq as lsq
from sofa_store.aggregate_markov import markov_order
from sofa_store.bridge import components, find_bridges
from sofa_store.config import StoreConfig
from sofa_store.db import StoreDB
from sofa_store.features import Features
from sofa_store.intervals import Interval, interval, overlap_share
from sofa_store.kendall import mean_photo_distance
from sofa_store.vocabulary import VocabTree, build_tree
from sofa_store.words import geometric_votes, multi_view_mask, representatives, supported_mask

log = logging.getLogger(__name__)


def _digest(f: Features, K: np.ndarray | None) -> str:
    h = hashlib.sha256()
    for a in (f.keypoints, f.descriptors, f.scales, f.angles):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(f"{f.width}x{f.height}".encode())
    if K is not None:
        h.update(np.ascontiguousarray(K, np.float64).tobytes())
    return h.hexdigest()


def _validate(photo_id: str, features: Features, K: np.ndarray | None) -> tuple[Features, np.ndarray | None]:
    if not isinstance(photo_id, str) or not photo_id:
        raise ValueError(f"photo id must be a non-empty string, got {photo_id!r}")
    if not isinstance(features, Features):
        raise ValueError(f"features must be sofa_store.Features, got {type(features).__name__}")
    n = len(features.keypoints)
    if n == 0:
        raise ValueError(f"photo {photo_id!r} has no features")
    # re-check shapes (a Features could have been mutated or built around the constructor)
    if features.keypoints.shape != (n, 2) or features.descriptors.shape != (n, 128):
        raise ValueError(
            f"photo {photo_id!r}: mismatched arrays keypoints {features.keypoints.shape}, "
            f"descriptors {features.descriptors.shape}"
        )
    if features.scales.shape != (n,) or features.angles.shape != (n,):
        raise ValueError(
            f"photo {photo_id!r}: mismatched scales/angles {features.scales.shape}/{features.angles.shape}"
        )
    if features.descriptors.dtype != np.uint8:
        raise ValueError(f"photo {photo_id!r}: descriptors must be uint8, got {features.descriptors.dtype}")
    if not np.isfinite(features.keypoints).all():
        raise ValueError(f"photo {photo_id!r}: keypoints contain NaN or inf")
    f = Features(
        np.ascontiguousarray(features.keypoints, np.float32),
        np.ascontiguousarray(features.descriptors),
        np.ascontiguousarray(features.scales, np.float32),
        np.ascontiguousarray(features.angles, np.float32),
        int(features.width),
        int(features.height),
    )
    if K is not None:
        K = np.asarray(K, np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise ValueError(f"photo {photo_id!r}: K must be a finite (3, 3) matrix, got shape {K.shape}")
    return f, K


_F = TypeVar("_F", bound=Callable[..., Any])


def _locked(fn: _F) -> _F:
    """Serialise a public method: a peer calls the store from network callback threads."""

    @wraps(fn)
    def wrapper(self, *args, **kwargs):
        with self._lock:
            return fn(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]


def _npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


PhotoIn = tuple  # (photo_id, Features, K or None, meta or None), see Store.add_photos


class RebuildCancelled(Exception):
    """prepare_rebuild stopped because its ``cancel`` said so (e.g. the peer is closing)."""


class _CaptureDB:
    """Stands in for the SQLite file while a rebuild is prepared off the store: keeps what the
    rebuild would write, for install_rebuild to write in one transaction."""

    path = "(prepared rebuild)"

    def __init__(self) -> None:
        self.words: dict = {}
        self.state: dict = {}

    def replace_derived(self, words: dict, state: dict) -> None:
        self.words, self.state = words, state


@dataclass
class PreparedRebuild:
    """A from-scratch rebuild computed off the store (Store.prepare_rebuild)."""

    base_generation: int  # generation of the store it was prepared from
    ids: frozenset  # the photos it covers
    shadow: Store  # holds the rebuilt dictionary, words and ranks

    @property
    def seconds(self) -> float:
        return float(self.shadow.last_build_s)


class Store:
    """All photos of a session and their SOFA (see module docstring)."""

    def __init__(self, path: str | os.PathLike = ":memory:", config: StoreConfig | None = None) -> None:
        config = config or StoreConfig()
        self._lock = threading.RLock()
        if config.aggregator not in ("lsq", "markov"):
            raise ValueError(f"unknown aggregator {config.aggregator!r} (lsq or markov)")
        self.config = config
        self.db = StoreDB(path)
        self._features: dict[str, Features] = {}
        self._K: dict[str, np.ndarray | None] = {}
        self._meta: dict[str, dict | None] = {}
        self._digests: dict[str, str] = {}
        self.last_build_s = float("nan")
        self._load()

    # ------------------------------------------------------------------ state and loading ----
    def _reset_derived(self) -> None:
        self.tree: VocabTree | None = None
        self.generation = 0
        self._ids: list[str] = []  # photo index order of the observation table
        self._pidx: dict[str, int] = {}
        self._leaf: dict[str, np.ndarray] = {}  # per photo (N,) representative leaf or -1
        self._dist: dict[str, np.ndarray] = {}
        self._ok: dict[str, np.ndarray] = {}  # per photo (N,) False = rejected by cleaning
        self._rows: dict[str, tuple[int, int]] = {}  # per photo row range of the observation table
        self._o_photo = np.zeros(0, np.int64)
        self._o_feat = np.zeros(0, np.int64)
        self._o_word = np.zeros(0, np.int64)
        self._o_xy = np.zeros((0, 2), np.float64)
        self._o_size = np.zeros((0, 2), np.float64)
        self._o_mv = np.zeros(0, bool)
        self._sw_words = np.zeros(0, np.int64)  # observation rows sorted by word
        self._sw_rows = np.zeros(0, np.int64)
        self._widx: dict[int, int] = {}  # word id -> compact index of the solution
        self._wids = np.zeros(0, np.int64)
        self._sol: list[lsq.LsqSolution | None] = [None, None]
        self._built_photos = 0
        self._built_fit = float("nan")
        self._recent_fit: list[float] = []
        self._version = 0
        self._cache: dict[str, object] = {}
        self._unsaved = 0  # incremental ingests since the SOFA state was last written
        self.markov_finished = True

    def _load(self) -> None:
        self._reset_derived()
        for row in self.db.photos():
            f = Features(
                row["keypoints"],
                row["descriptors"],
                row["scales"],
                row["angles"],
                row["width"],
                row["height"],
            )
            self._features[row["id"]] = f
            self._K[row["id"]] = row["K"]
            self._meta[row["id"]] = row["meta"]
            self._digests[row["id"]] = row["digest"]
        tree_b = self.db.get_state("tree")
        sofa_b = self.db.get_state("sofa")
        if tree_b is None or sofa_b is None:
            if len(self._features) >= self.config.min_photos_to_build:
                self.rebuild()
            return
        self.tree = VocabTree.from_bytes(tree_b)
        z = np.load(io.BytesIO(sofa_b), allow_pickle=False)
        self.generation = int(z["generation"])
        words = self.db.words()
        ids = [str(s) for s in z["ids"]]
        if any(pid not in words or words[pid][0] != self.generation for pid in ids):
            log.warning("store %s: word rows out of date, rebuilding", self.db.path)
            self.rebuild()
            return
        for pid in ids:
            _, leaf, dist, ok = words[pid]
            self._leaf[pid], self._dist[pid], self._ok[pid] = leaf, dist, ok
        self._built_photos = int(z["built_photos"])
        self._built_fit = float(z["built_fit"])
        self._recent_fit = [float(v) for v in z["recent_fit"]]
        self._install_table(ids)
        self._wids = z["wids"].astype(np.int64)
        self._widx = {int(w): i for i, w in enumerate(self._wids)}
        self._sol = [
            lsq.LsqSolution(z[f"r{a}"], z[f"s{a}"], z[f"b{a}"], np.ones(0), float(z[f"sig{a}"])) for a in (0, 1)
        ]
        # photos stored after the last SOFA state (a crash between ingest and rebuild): carry on
        # photos ingested after the last saved SOFA state (it is saved every
        # config.sofa_persist_every ingests and on close): replay them in ingest order
        known = set(ids)
        for pid in [p for p in self._features if p not in known]:
            row = words.get(pid)
            if row is not None and row[0] == self.generation:
                self._apply(pid, row[1], row[2], row[3])
                self._unsaved += 1
            else:
                self._ingest_derived(pid, persist=True)

    def _install_table(self, ids: list[str]) -> None:
        """(Re)build the in-memory observation table from per-photo word rows in ``ids`` order."""
        self._ids = list(ids)
        self._pidx = {p: i for i, p in enumerate(self._ids)}
        parts = []
        start = 0
        self._rows = {}
        for i, pid in enumerate(self._ids):
            f = self._features[pid]
            sel = np.flatnonzero((self._leaf[pid] >= 0) & self._ok[pid])
            parts.append((i, sel, self._leaf[pid][sel], f.keypoints[sel].astype(np.float64), (f.width, f.height)))
            self._rows[pid] = (start, start + len(sel))
            start += len(sel)
        if parts:
            self._o_photo = np.concatenate([np.full(len(p[1]), p[0], np.int64) for p in parts])
            self._o_feat = np.concatenate([p[1] for p in parts]).astype(np.int64)
            self._o_word = np.concatenate([p[2] for p in parts]).astype(np.int64)
            self._o_xy = np.concatenate([p[3] for p in parts]).reshape(-1, 2)
            self._o_size = np.concatenate([np.tile(np.array(p[4], np.float64), (len(p[1]), 1)) for p in parts])
        self._o_mv = multi_view_mask(
            self._o_photo, self._o_word, np.ones(len(self._o_word), bool), self.config.min_photos_per_word
        )
        self._sw_rows = np.argsort(self._o_word, kind="stable")
        self._sw_words = self._o_word[self._sw_rows]
        self._touch()

    def _touch(self) -> None:
        self._version += 1
        self._cache = {}

    # ------------------------------------------------------------------------ ingest -------
    @_locked
    def add_photo(
        self, photo_id: str, features: Features, *, K: np.ndarray | None = None, meta: dict | None = None
    ) -> bool:
        """Store one photo (one transaction). Returns False when the same photo (same id, same
        content) is already stored; raises ValueError for the same id with other content and for
        bad input (nothing is stored then)."""
        return self.add_photos([(photo_id, features, K, meta)])[0]

    @_locked
    def add_photos(self, photos: Sequence[PhotoIn], *, rebuild: bool | None = None) -> list[bool]:
        """Store several photos in ONE transaction (a burst arriving from the network).

        photos: (photo id, Features, K (3, 3) or None, meta dict or None) each. Returns one bool per
        item (False = already stored with the same content, or repeated within the batch). All or
        nothing: a bad item (bad arrays, same id with other content, non-JSON meta) raises
        ValueError and nothing of the batch is stored.

        Every stored photo is quantised into the current dictionary and placed in the ranks before
        this returns (once a dictionary exists; the first one is built here as soon as
        config.min_photos_to_build photos are in). Batches of at most config.batch_incremental_max
        photos take the per-photo path (geometric check, warm-started ranks); larger ones one
        quantisation of all their features and one rank solve (cleaning waits for the next
        rebuild). rebuild: run the rebuild policy here (None: config.auto_rebuild); a caller that
        schedules rebuilds itself (a peer, after a burst) passes False and asks ``rebuild_due()``.
        """
        result: list[bool] = []
        fresh: dict[str, tuple[Features, np.ndarray | None, dict | None, str]] = {}
        for item in photos:
            if not isinstance(item, tuple | list) or len(item) not in (2, 3, 4):
                raise ValueError("each photo must be (photo_id, features[, K[, meta]])")
            photo_id, features, K, meta = (tuple(item) + (None, None))[:4]
            f, K = _validate(photo_id, features, K)
            dg = _digest(f, K)
            known = self._digests.get(photo_id) or (fresh[photo_id][3] if photo_id in fresh else None)
            if known is not None:
                if known == dg:
                    result.append(False)
                    continue
                raise ValueError(f"photo {photo_id!r} is already stored with different content")
            if meta is not None:
                if not isinstance(meta, dict):
                    raise ValueError(f"meta must be a dict, got {type(meta).__name__}")
                try:
                    json.dumps(meta)
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"photo {photo_id!r}: meta must be JSON-serialisable: {exc}") from exc
            fresh[photo_id] = (f, K, meta, dg)
            result.append(True)
        if not fresh:
            return result
        seq0 = self.db.next_seq()
        rows = [
            {
                "id": pid,
                "seq": seq0 + i,
                "width": f.width,
                "height": f.height,
                "keypoints": f.keypoints,
                "descriptors": f.descriptors,
                "scales": f.scales,
                "angles": f.angles,
                "K": K,
                "meta": meta,
                "digest": dg,
            }
            for i, (pid, (f, K, meta, dg)) in enumerate(fresh.items())
        ]
        new = list(fresh)
        for pid, (f, K, meta, _) in fresh.items():
            self._features[pid] = f
            self._K[pid] = K
            self._meta[pid] = meta
        try:
            if self.tree is None:
                self.db.ingest_many(rows, {}, {})
                self._digests.update({pid: v[3] for pid, v in fresh.items()})
                if len(self._features) >= self.config.min_photos_to_build:
                    self.rebuild()
                return result
            snapshot = self._snapshot()
            try:
                words_rows, state = self._derive_batch(new)
                self.db.ingest_many(rows, words_rows, state)
            except BaseException:
                self._restore(snapshot)
                raise
        except BaseException:
            for pid in new:
                self._features.pop(pid, None)
                self._K.pop(pid, None)
                self._meta.pop(pid, None)
            raise
        self._digests.update({pid: v[3] for pid, v in fresh.items()})
        if (self.config.auto_rebuild if rebuild is None else rebuild) and self._needs_rebuild():
            self.rebuild()
        return result

    def _derive_batch(self, new: list[str]) -> tuple[dict, dict]:
        """Words and ranks of newly stored photos (in memory); returns (word rows, state) to persist."""
        c = self.config
        assert self.tree is not None
        if len(new) <= max(1, c.batch_incremental_max):
            words_rows: dict = {}
            state: dict[str, bytes | None] = {}
            for pid in new:
                w, st = self._ingest_derived(pid, persist=False)
                words_rows.update(w)
                state.update(st)
            return words_rows, state
        # a burst: one quantisation of all its features, one rank solve of the whole table
        leaf, dist = self.tree.quantize(np.concatenate([self._features[p].descriptors for p in new]))
        words_rows = {}
        start = 0
        for pid in new:
            n = len(self._features[pid])
            rep = representatives(leaf[start : start + n], dist[start : start + n], self._max_d2())
            d32 = dist[start : start + n].astype(np.float32)
            ok = np.ones(n, bool)
            self._leaf[pid], self._dist[pid], self._ok[pid] = rep, d32, ok
            words_rows[pid] = (self.generation, rep, d32, ok)
            start += n
        self._install_table(self._ids + new)
        self._full_ranks(clean=False)
        for pid in new:
            s0, s1 = self._rows[pid]
            self._recent_fit.append(float(self._o_mv[s0:s1].sum()) / max(1, len(self._features[pid])))
        self._recent_fit = self._recent_fit[-max(1, c.rebuild_fit_window) :]
        self._touch()
        self._unsaved = 0
        return words_rows, {"sofa": self._sofa_bytes()}

    def _snapshot(self) -> dict:
        keys = (
            "_ids",
            "_pidx",
            "_rows",
            "_o_photo",
            "_o_feat",
            "_o_word",
            "_o_xy",
            "_o_size",
            "_o_mv",
            "_sw_words",
            "_sw_rows",
            "_widx",
            "_wids",
            "_sol",
            "_recent_fit",
        )
        snap = {k: getattr(self, k) for k in keys}
        snap["_ids"] = list(self._ids)
        snap["_pidx"] = dict(self._pidx)
        snap["_rows"] = dict(self._rows)
        snap["_widx"] = dict(self._widx)
        snap["_sol"] = list(self._sol)
        snap["_recent_fit"] = list(self._recent_fit)
        return snap

    def _restore(self, snap: dict) -> None:
        for k, v in snap.items():
            setattr(self, k, v)
        for d in (self._leaf, self._dist, self._ok):
            for pid in list(d):
                if pid not in self._pidx:
                    d.pop(pid)
        self._touch()

    def _max_d2(self) -> float:
        """word_radius as a squared distance in uint8 descriptor units (unit norm ~ 510)."""
        r = self.config.word_radius
        return float("inf") if not np.isfinite(r) or r <= 0 else float((r * 510.0) ** 2)

    def _needs_rebuild(self) -> bool:
        c = self.config
        n = len(self._features)
        new = n - self._built_photos
        if new >= c.rebuild_min_new and n >= c.rebuild_growth * self._built_photos:
            return True
        if len(self._recent_fit) >= c.rebuild_fit_window and np.isfinite(self._built_fit):
            recent = float(np.mean(self._recent_fit[-c.rebuild_fit_window :]))
            if recent < c.rebuild_fit_drop * self._built_fit:
                return True
        return False

    def _ingest_derived(self, pid: str, persist: bool) -> tuple[dict, dict]:
        """Quantise a stored photo into the existing dictionary, clean its words, update the
        ranks incrementally (warm start). Returns (word rows, state) to persist."""
        c = self.config
        assert self.tree is not None
        f = self._features[pid]
        leaf, dist = self.tree.quantize(f.descriptors)
        rep = representatives(leaf, dist, self._max_d2())
        ok = np.ones(len(rep), bool)
        p = len(self._ids)
        sel = np.flatnonzero(rep >= 0)
        w_new = rep[sel]
        # other photos' rows of the same words
        lo = np.searchsorted(self._sw_words, w_new, "left")
        hi = np.searchsorted(self._sw_words, w_new, "right")
        seen = hi > lo
        # geometric check of the new photo's rows against its partners
        if c.geo_check and seen.sum() >= c.geo_min_shared:
            other = np.concatenate([self._sw_rows[a:b] for a, b in zip(lo[seen], hi[seen], strict=True)])
            g_photo = np.concatenate([self._o_photo[other], np.full(int(seen.sum()), p)])
            g_word = np.concatenate([self._o_word[other], w_new[seen]])
            g_xy = np.concatenate([self._o_xy[other], f.keypoints[sel[seen]].astype(np.float64)])
            inl, outl, _ = geometric_votes(
                g_photo,
                g_word,
                g_xy,
                p + 1,
                min_shared=c.geo_min_shared,
                max_partners=c.geo_incr_partners,
                threshold=c.geo_threshold_px,
                max_iters=c.geo_max_iters,
                confidence=c.geo_confidence,
                min_inlier_share=c.geo_min_inlier_share,
                only=np.array([p]),
            )
            mine = slice(len(other), None)
            bad = outl[mine] > inl[mine]
            ok[sel[seen][bad]] = False
        words_row = {pid: (self.generation, rep, dist.astype(np.float32), ok)}
        self._apply(pid, rep, dist.astype(np.float32), ok)
        self._unsaved += 1
        state: dict[str, bytes | None] = {}
        if self._unsaved >= max(1, c.sofa_persist_every):
            state["sofa"] = self._sofa_bytes()
        if persist:
            self.db.update(words_row, state)
        if "sofa" in state:
            self._unsaved = 0
        return words_row, state

    def _apply(self, pid: str, rep: np.ndarray, dist: np.ndarray, ok: np.ndarray) -> None:
        """Append a photo's word observations and update the ranks incrementally (warm start)."""
        c = self.config
        f = self._features[pid]
        sel = np.flatnonzero((rep >= 0) & ok)
        self._leaf[pid], self._dist[pid], self._ok[pid] = rep, dist, ok
        self._append_rows(pid, sel, rep[sel], f)
        self._update_ranks_incremental(pid)
        s0, s1 = self._rows[pid]
        self._recent_fit.append(float(self._o_mv[s0:s1].sum()) / max(1, len(f)))
        self._recent_fit = self._recent_fit[-max(1, c.rebuild_fit_window) :]
        self._touch()

    def _append_rows(self, pid: str, sel: np.ndarray, w_new: np.ndarray, f: Features) -> None:
        p = len(self._ids)
        self._ids.append(pid)
        self._pidx[pid] = p
        start = len(self._o_word)
        self._rows[pid] = (start, start + len(sel))
        self._o_photo = np.concatenate([self._o_photo, np.full(len(sel), p, np.int64)])
        self._o_feat = np.concatenate([self._o_feat, sel.astype(np.int64)])
        self._o_word = np.concatenate([self._o_word, w_new.astype(np.int64)])
        self._o_xy = np.concatenate([self._o_xy, f.keypoints[sel].astype(np.float64)])
        self._o_size = np.concatenate([self._o_size, np.tile([float(f.width), float(f.height)], (len(sel), 1))])
        new_rows = np.arange(start, start + len(sel))
        # np.insert keeps the given order for equal positions: insert in word order, or two new
        # words falling into one gap would leave the index unsorted (wrong rows, KeyError later)
        by_word = np.argsort(w_new, kind="stable")
        pos = np.searchsorted(self._sw_words, w_new[by_word], "right")
        self._sw_words = np.insert(self._sw_words, pos, w_new[by_word])
        self._sw_rows = np.insert(self._sw_rows, pos, new_rows[by_word])
        # multi-view status of the new rows and of the rows they join
        lo = np.searchsorted(self._sw_words, w_new, "left")
        hi = np.searchsorted(self._sw_words, w_new, "right")
        mv_new = (hi - lo) >= self.config.min_photos_per_word
        self._o_mv = np.concatenate([self._o_mv, mv_new])
        if mv_new.any():
            joined = np.concatenate([self._sw_rows[a:b] for a, b in zip(lo[mv_new], hi[mv_new], strict=True)])
            self._o_mv[joined] = True

    # ------------------------------------------------------------------------ ranks --------
    def _axis_u(self, rows: np.ndarray, axis: int) -> np.ndarray:
        return self._o_xy[rows, axis] / self._o_size[rows, axis]

    def _update_ranks_incremental(self, pid: str) -> None:
        c = self.config
        p = self._pidx[pid]
        s0, s1 = self._rows[pid]
        mine = np.arange(s0, s1)[self._o_mv[s0:s1]]
        if len(mine) == 0:
            # nothing ranked in this photo: keep a placeholder photo entry
            for a in (0, 1):
                sol = self._sol[a]
                if sol is not None and len(sol.s) <= p:
                    self._sol[a] = lsq.LsqSolution(
                        sol.r, np.append(sol.s, 1.0), np.append(sol.b, 0.0), sol.weight, sol.sigma
                    )
            return
        words = self._o_word[mine]
        fresh = [int(w) for w in words if int(w) not in self._widx]
        if fresh:
            self._widx.update({w: len(self._wids) + i for i, w in enumerate(fresh)})
            self._wids = np.concatenate([self._wids, np.array(fresh, np.int64)])
        lo = np.searchsorted(self._sw_words, words, "left")
        hi = np.searchsorted(self._sw_words, words, "right")
        rows = np.concatenate([self._sw_rows[a:b] for a, b in zip(lo, hi, strict=True)])
        rows = rows[self._o_mv[rows]]
        cidx = self._compact(self._o_word[rows])
        for a in (0, 1):
            sol = self._sol[a]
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
            self._sol[a] = lsq.add_photo(
                sol,
                cidx,
                self._o_photo[rows],
                self._axis_u(rows, a),
                p,
                len(self._wids),
                rounds=c.incr_rounds,
                huber=c.lsq_huber,
            )

    def _compact(self, words: np.ndarray) -> np.ndarray:
        """Compact solution index of each (ranked) word id, vectorised through a sorted copy."""
        t = self._cache.get("compact")
        if t is None or len(t[0]) != len(self._wids):
            order = np.argsort(self._wids, kind="stable")
            t = (self._wids[order], order)
            self._cache["compact"] = t
        i = np.searchsorted(t[0], words)
        return t[1][i]

    def _full_ranks(self, clean: bool = True) -> None:
        """Aggregate the ranks of all multi-view words from scratch (with rank cleaning unless
        ``clean`` is False: a burst's interim solve, cleaned at the next rebuild)."""
        c = self.config
        rows = np.flatnonzero(self._o_mv)
        self._wids, cidx = np.unique(self._o_word[rows], return_inverse=True)
        self._widx = {int(w): i for i, w in enumerate(self._wids)}
        P = len(self._ids)
        W = len(self._wids)
        if W == 0:
            self._sol = [None, None]
            return
        sols: list[lsq.LsqSolution] = []
        for a in (0, 1):
            sols.append(
                lsq.solve(
                    cidx,
                    self._o_photo[rows],
                    self._axis_u(rows, a),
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
                e = sols[a].residuals(cidx, self._o_photo[rows], self._axis_u(rows, a))
                bad |= np.abs(e) > max(c.rank_clean_sigma * sols[a].sigma, c.rank_clean_min)
            if bad.any():
                for r in rows[bad]:
                    self._ok[self._ids[int(self._o_photo[r])]][int(self._o_feat[r])] = False
                self._install_table(self._ids)
                old_r = [s.r for s in sols]
                old_wids = self._wids
                rows = np.flatnonzero(self._o_mv)
                self._wids, cidx = np.unique(self._o_word[rows], return_inverse=True)
                self._widx = {int(w): i for i, w in enumerate(self._wids)}
                W = len(self._wids)
                pos = np.searchsorted(old_wids, self._wids)
                sols = []
                for a in (0, 1):
                    init = lsq.solve(
                        cidx,
                        self._o_photo[rows],
                        self._axis_u(rows, a),
                        W,
                        P,
                        rounds=0,
                        iter_lim=c.lsq_iter_lim,
                    )
                    init.r = old_r[a][pos]
                    sols.append(
                        lsq.solve(
                            cidx,
                            self._o_photo[rows],
                            self._axis_u(rows, a),
                            W,
                            P,
                            rounds=max(2, c.lsq_rounds // 2),
                            huber=c.lsq_huber,
                            iter_lim=c.lsq_iter_lim,
                            init=init,
                        )
                    )
        if c.aggregator == "markov":
            self.markov_finished = True
            for a in (0, 1):
                res = markov_order(
                    cidx,
                    self._o_photo[rows],
                    self._o_xy[rows, a],
                    W,
                    time_limit_s=c.markov_time_limit_s,
                    power_iters=c.markov_power_iters,
                    tol=c.markov_tol,
                )
                self.markov_finished &= res.finished
                r = np.empty(W)
                r[res.order] = np.arange(W, dtype=np.float64)
                r = (r - r.mean()) / (r.std() or 1.0)
                s, b = lsq._fit_photos(
                    cidx,
                    self._o_photo[rows],
                    self._axis_u(rows, a),
                    r,
                    np.ones(len(rows)),
                    P,
                    np.ones(P),
                    np.zeros(P),
                )
                sols[a] = lsq.LsqSolution(r, s, b, np.ones(len(rows)), sols[a].sigma)
        self._sol = sols

    def _sofa_bytes(self) -> bytes:
        arrays = {
            "generation": np.int64(self.generation),
            "ids": np.array(self._ids, dtype=str),
            "wids": self._wids,
            "built_photos": np.int64(self._built_photos),
            "built_fit": np.float64(self._built_fit),
            "recent_fit": np.array(self._recent_fit, np.float64),
        }
        for a in (0, 1):
            sol = self._sol[a] or lsq.LsqSolution(
                np.zeros(0), np.ones(len(self._ids)), np.zeros(len(self._ids)), np.ones(0), 1.0
            )
            arrays.update({f"r{a}": sol.r, f"s{a}": sol.s, f"b{a}": sol.b, f"sig{a}": np.float64(sol.sigma)})
        return _npz(**arrays)

    # ----------------------------------------------------------------------- rebuild -------
    @_locked
    def rebuild(self) -> None:
        """Rebuild dictionary, words and the full rank aggregation from scratch. Deterministic:
        photos are taken in sorted id order, all seeds come from the config."""
        self.install_rebuild(self.prepare_rebuild())

    def prepare_rebuild(self, cancel: Callable[[], bool] | None = None) -> PreparedRebuild:
        """Compute a from-scratch rebuild of the photos stored now, WITHOUT holding the store:
        meanwhile the store keeps answering (and ingesting) with its current dictionary. Safe to
        call from another thread; hand the result to ``install_rebuild`` (any thread). ``cancel``
        is asked between the stages; when it says True, RebuildCancelled is raised."""
        with self._lock:
            sh = Store.__new__(Store)
            sh._lock = threading.RLock()
            sh.config = self.config
            sh.db = _CaptureDB()  # type: ignore[assignment]
            sh._features, sh._K = dict(self._features), dict(self._K)
            sh._meta, sh._digests = dict(self._meta), dict(self._digests)
            sh.last_build_s = float("nan")
            sh._reset_derived()
            sh.generation = base = self.generation
        sh._cancel = cancel
        sh._rebuild_here()
        return PreparedRebuild(base, frozenset(sh._features), sh)

    @_locked
    def install_rebuild(self, rb: PreparedRebuild) -> bool:
        """Install a prepared rebuild: one transaction writes its dictionary, words and ranks; photos
        stored since it was prepared are then quantised into the new dictionary (same transaction).
        Returns False (nothing changes) when the store was rebuilt in between."""
        if rb.base_generation != self.generation or not rb.ids.issubset(self._features):
            return False
        old = {k: getattr(self, k) for k in _DERIVED}
        try:
            for k in _DERIVED:
                setattr(self, k, getattr(rb.shadow, k))
            self._version = old["_version"] + 1  # versions only grow (readers key caches on them)
            cap: _CaptureDB = rb.shadow.db  # type: ignore[assignment]
            words, state = dict(cap.words), dict(cap.state)
            late = [p for p in self._features if p not in rb.ids]  # ingest order
            if late and self.tree is not None:
                w, st = self._derive_batch(late)
                words.update(w)
                state.update(st)
            self.db.replace_derived(words, state)
        except BaseException:
            for k, v in old.items():
                setattr(self, k, v)
            raise
        self.last_build_s = rb.shadow.last_build_s
        return True

    @_locked
    def rebuild_due(self) -> bool:
        """The rebuild policy (module docstring) asks for a rebuild now."""
        if self.tree is None:
            return len(self._features) >= self.config.min_photos_to_build
        return self._needs_rebuild()

    @_locked
    def unsettled(self) -> int:
        """Photos stored since the last rebuild (0: the store equals a from-scratch build of its
        photos, the same on every replica holding the same photos)."""
        return len(self._features) - self._built_photos if self.tree is not None else len(self._features)

    @_locked
    def fingerprint(self) -> str:
        """Short hash of the photo set, the words and the ranks: equal on two stores holding the
        same photos after a rebuild (whatever order the photos came in)."""
        w, x, y = self._rank_table()
        h = hashlib.sha256()
        h.update("\n".join(sorted(self._features)).encode())
        h.update(np.asarray(w, np.int64).tobytes())
        h.update(np.round(np.asarray(x, float), 9).tobytes())
        h.update(np.round(np.asarray(y, float), 9).tobytes())
        return h.hexdigest()[:16]

    def _check_cancel(self) -> None:
        cancel = getattr(self, "_cancel", None)
        if cancel is not None and cancel():
            raise RebuildCancelled("rebuild cancelled")

    def _rebuild_here(self) -> None:
        t0 = time.perf_counter()
        c = self.config
        ids = sorted(self._features)
        gen = self.generation + 1
        self._reset_derived()
        self.generation = gen
        n_feat = sum(len(self._features[p]) for p in ids)
        if len(ids) < 2 or n_feat < 2:
            self.db.replace_derived({}, {"tree": None, "sofa": None})
            self.generation = gen
            self.last_build_s = time.perf_counter() - t0
            return
        self._check_cancel()
        desc = np.concatenate([self._features[p].descriptors for p in ids])
        tree, leaf, dist = build_tree(
            desc,
            t_k=c.t_k,
            depth=c.depth,
            iters=c.kmeans_iters,
            train_max=c.kmeans_train_max,
            seed=c.seed,
            leaf_iters=c.kmeans_leaf_iters,
            train_per_center=c.kmeans_train_per_center,
        )
        self.tree = tree
        start = 0
        for pid in ids:
            n = len(self._features[pid])
            rep = representatives(leaf[start : start + n], dist[start : start + n], self._max_d2())
            self._leaf[pid] = rep
            self._dist[pid] = dist[start : start + n].astype(np.float32)
            self._ok[pid] = np.ones(n, bool)
            start += n
        del desc
        self._install_table(ids)
        self._check_cancel()
        if c.geo_check:
            rows = np.flatnonzero(self._o_mv)
            inl, outl, _ = geometric_votes(
                self._o_photo[rows],
                self._o_word[rows],
                self._o_xy[rows],
                len(ids),
                min_shared=c.geo_min_shared,
                max_partners=c.geo_max_partners,
                threshold=c.geo_threshold_px,
                max_iters=c.geo_max_iters,
                confidence=c.geo_confidence,
                min_inlier_share=c.geo_min_inlier_share,
            )
            bad = rows[outl > inl]
            for r in bad:
                self._ok[ids[int(self._o_photo[r])]][int(self._o_feat[r])] = False
            if len(bad):
                self._install_table(ids)
        self._check_cancel()
        self._full_ranks()
        # after the first fit (and its rank cleaning, which drops most look-alike matches between
        # photos the fit places far apart) cut the links no pair supports, join what falls off the
        # largest linked group through direct matches, and fit again
        self._check_cancel()
        changed = self._cut_weak_links(ids)
        if c.bridge:
            self._check_cancel()
            changed |= self._add_bridges(ids)
        if changed:
            self._check_cancel()
            self._full_ranks()
        self._built_photos = len(ids)
        fits = [
            float(self._o_mv[self._rows[p][0] : self._rows[p][1]].sum()) / max(1, len(self._features[p])) for p in ids
        ]
        self._built_fit = float(np.mean(fits))
        self._recent_fit = []
        self._touch()
        words_rows = {p: (self.generation, self._leaf[p], self._dist[p], self._ok[p]) for p in ids}
        self.db.replace_derived(words_rows, {"tree": tree.to_bytes(), "sofa": self._sofa_bytes()})
        self.last_build_s = time.perf_counter() - t0

    def bridge_word_base(self) -> int:
        """The lowest word id a bridge (a direct match added at the rebuild) can have: every leaf id
        of the current tree (a base-K number of depth digits) lies below it."""
        return int(self.tree.K**self.tree.depth) if self.tree is not None else 0

    def _cut_weak_links(self, ids: list[str]) -> bool:
        """Reject the observations that link their photo only through pairs sharing fewer than
        config.link_min_shared words (words.supported_mask). Returns whether any was rejected."""
        T = self.config.link_min_shared
        if T <= 1:
            return False
        rows = np.flatnonzero(self._o_mv)
        keep = supported_mask(self._o_photo[rows], self._o_word[rows], len(ids), T)
        bad = rows[~keep]
        for r in bad:
            self._ok[ids[int(self._o_photo[r])]][int(self._o_feat[r])] = False
        if len(bad):
            self._install_table(ids)
        return len(bad) > 0

    def _add_bridges(self, ids: list[str]) -> bool:
        """Join photos outside the largest linked group to it through verified direct matches
        (sofa_store.bridge). A match extends the word one side already has to the other side,
        or becomes a new word (ids from bridge_word_base() up, never a leaf of the tree, and small:
        readers index dense tables by word id). Returns whether any word changed."""
        c = self.config
        rows = np.flatnonzero(self._o_mv)
        label = components(self._o_photo[rows], self._o_word[rows], len(ids), max(1, c.link_min_shared))
        if not (label != 0).any():
            return False
        feats = [self._features[p] for p in ids]
        bridges = find_bridges(
            feats,
            label,
            coarse=c.bridge_coarse,
            partners=c.bridge_partners,
            match_features=c.bridge_features,
            ratio=c.bridge_ratio,
            min_inliers=c.bridge_min_inliers,
            min_inlier_share=c.bridge_min_inlier_share,
            threshold=c.geo_threshold_px,
            max_iters=c.geo_max_iters,
            confidence=c.geo_confidence,
            max_photos=c.bridge_max_photos,
        )
        if not bridges:
            return False
        mv_words = set(self._o_word[rows].tolist())
        have = {p: set(self._leaf[p][self._ok[p] & (self._leaf[p] >= 0)].tolist()) for p in ids}
        next_id = self.bridge_word_base()
        changed = False
        for a, b, ia, ib in bridges:
            pa, pb = ids[a], ids[b]
            for fa, fb in zip(ia.tolist(), ib.tolist(), strict=True):
                la, lb = int(self._leaf[pa][fa]), int(self._leaf[pb][fb])
                wa = la if (self._ok[pa][fa] and la in mv_words) else -1
                wb = lb if (self._ok[pb][fb] and lb in mv_words) else -1
                if wa >= 0 and wb >= 0:
                    continue  # both already worded (the same word, or a conflict the matches cannot settle)
                if wa >= 0:
                    pairs = [(pb, fb, wa)]
                elif wb >= 0:
                    pairs = [(pa, fa, wb)]
                else:
                    pairs = [(pa, fa, next_id), (pb, fb, next_id)]
                    next_id += 1
                if any(w in have[p] for p, _, w in pairs):
                    continue  # one feature per photo per word
                for p, f, w in pairs:
                    have[p].discard(int(self._leaf[p][f]))
                    self._leaf[p][f] = w
                    self._ok[p][f] = True
                    have[p].add(w)
                mv_words.add(pairs[0][2])
                changed = True
        if changed:
            self._install_table(ids)
        return changed

    # ----------------------------------------------------------------------- queries -------
    @_locked
    def photo_ids(self) -> list[str]:
        return sorted(self._features)

    def __len__(self) -> int:
        return len(self._features)

    def __contains__(self, photo_id: str) -> bool:
        return photo_id in self._features

    def _need(self, photo_id: str) -> None:
        if photo_id not in self._features:
            raise KeyError(f"no photo {photo_id!r} in the store")

    @_locked
    def features(self, photo_id: str) -> Features:
        self._need(photo_id)
        return self._features[photo_id]

    @_locked
    def photo_K(self, photo_id: str) -> np.ndarray | None:
        self._need(photo_id)
        return self._K[photo_id]

    @_locked
    def photo_meta(self, photo_id: str) -> dict | None:
        self._need(photo_id)
        return self._meta[photo_id]

    def _mv_rows_of(self, photo_id: str) -> np.ndarray:
        self._need(photo_id)
        if photo_id not in self._rows:
            return np.zeros(0, np.int64)
        s0, s1 = self._rows[photo_id]
        return np.arange(s0, s1)[self._o_mv[s0:s1]]

    @_locked
    def words_of(self, photo_id: str) -> np.ndarray:
        """(N,) int64 word id of each feature of the photo, -1 = none / single-view / rejected."""
        self._need(photo_id)
        out = np.full(len(self._features[photo_id]), -1, np.int64)
        rows = self._mv_rows_of(photo_id)
        out[self._o_feat[rows]] = self._o_word[rows]
        return out

    @_locked
    def quantize(self, features: Features, *, min_photos: int | None = None) -> np.ndarray:
        """(N,) int64 word ids of a NEW view (not stored): the word of each feature when the
        feature is the view's nearest to that word and the word is seen in at least
        ``min_photos`` stored photos (default: config.min_photos_per_word, i.e. ranked words), else -1."""
        if not isinstance(features, Features):
            raise ValueError(f"features must be sofa_store.Features, got {type(features).__name__}")
        n = len(features)
        if self.tree is None or n == 0:
            return np.full(n, -1, np.int64)
        mp = self.config.min_photos_per_word if min_photos is None else int(min_photos)
        leaf, dist = self.tree.quantize(features.descriptors)
        rep = representatives(leaf, dist, self._max_d2())
        lo = np.searchsorted(self._sw_words, rep, "left")
        hi = np.searchsorted(self._sw_words, rep, "right")
        if mp <= 1:
            good = (rep >= 0) & (hi > lo)
        else:
            good = (rep >= 0) & ((hi - lo) >= mp)
            if mp == self.config.min_photos_per_word:
                good &= np.isfinite(self.rank_of(rep)[0])
        return np.where(good, rep, -1)

    def _rank_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = self._cache.get("ranks")
        if t is None:
            W = len(self._wids)
            if W == 0 or self._sol[0] is None:
                t = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
            else:
                rk = []
                for a in (0, 1):
                    r = self._sol[a].r[:W]
                    pos = np.empty(W)
                    pos[np.lexsort((self._wids, r))] = np.arange(W, dtype=np.float64)
                    rk.append(pos / max(1, W - 1))
                order = np.argsort(self._wids)
                t = (self._wids[order].copy(), rk[0][order], rk[1][order])
            self._cache["ranks"] = t
        return t  # type: ignore[return-value]

    @_locked
    def ranks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(word_ids (W,) int64 sorted, rank_x (W,), rank_y (W,)) in [0, 1], 0 = leftmost / topmost;
        only multi-view words."""
        w, x, y = self._rank_table()
        return w.copy(), x.copy(), y.copy()

    @_locked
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

    @_locked
    def interval_of_words(self, word_ids: np.ndarray | Sequence[int]) -> Interval:
        """SOFA interval (x0, x1, y0, y1) of a set of words (e.g. a new view's), NaN if none ranked."""
        rx, ry = self.rank_of(word_ids)
        return interval(rx, ry, self.config.interval_decile)

    def _intervals(self) -> dict[str, Interval]:
        t = self._cache.get("intervals")
        if t is None:
            t = {}
            rows = np.flatnonzero(self._o_mv)
            rx, ry = self.rank_of(self._o_word[rows])
            ph = self._o_photo[rows]
            order = np.argsort(ph, kind="stable")
            cuts = np.flatnonzero(np.diff(ph[order])) + 1
            for idx in np.split(order, cuts) if len(order) else []:
                pid = self._ids[int(ph[idx[0]])]
                t[pid] = interval(rx[idx], ry[idx], self.config.interval_decile)
            self._cache["intervals"] = t
        return t  # type: ignore[return-value]

    @_locked
    def interval(self, photo_id: str) -> Interval:
        """SOFA interval of a stored photo (NaN when it has no ranked word)."""
        self._need(photo_id)
        nan = float("nan")
        return self._intervals().get(photo_id, (nan, nan, nan, nan))

    @_locked
    def overlapping(self, interval: Interval, min_overlap: float = 0.0) -> list[tuple[str, float]]:
        """Stored photos whose interval overlaps ``interval``: (photo id, share of ``interval``'s
        area it covers), best first (ties by id); only shares > min_overlap (and > 0)."""
        out = []
        for pid, iv in self._intervals().items():
            s = overlap_share(tuple(interval), iv)  # type: ignore[arg-type]
            if s > 0 and s > min_overlap:
                out.append((pid, s))
        out.sort(key=lambda t: (-t[1], t[0]))
        return out

    @_locked
    def photos_with_word(self, word_id: int) -> list[tuple[str, int, np.ndarray]]:
        """(photo id, feature index, xy (2,) pixels) of every stored observation of a multi-view
        word, sorted by photo id."""
        w = int(word_id)
        lo = np.searchsorted(self._sw_words, w, "left")
        hi = np.searchsorted(self._sw_words, w, "right")
        rows = self._sw_rows[lo:hi]
        rows = rows[self._o_mv[rows]]
        out = [(self._ids[int(self._o_photo[r])], int(self._o_feat[r]), self._o_xy[r].copy()) for r in rows]
        out.sort(key=lambda t: t[0])
        return out

    @_locked
    def words_near(self, photo_id: str, xy: np.ndarray | Sequence[float], k: int = 10) -> np.ndarray:
        """Word ids of the k worded (multi-view) features of the photo nearest pixel xy, nearest first."""
        rows = self._mv_rows_of(photo_id)
        if len(rows) == 0:
            return np.zeros(0, np.int64)
        d = np.linalg.norm(self._o_xy[rows] - np.asarray(xy, np.float64).reshape(1, 2), axis=1)
        order = np.lexsort((self._o_word[rows], d))[: max(0, int(k))]
        return self._o_word[rows[order]].copy()

    @_locked
    def correspondences(self, photo_a: str, photo_b: str) -> tuple[np.ndarray, np.ndarray]:
        """Feature indices (M,), (M,) of photos a and b that share a multi-view word (sorted by word)."""
        ra, rb = self._mv_rows_of(photo_a), self._mv_rows_of(photo_b)
        _, ia, ib = np.intersect1d(self._o_word[ra], self._o_word[rb], assume_unique=True, return_indices=True)
        return self._o_feat[ra[ia]].copy(), self._o_feat[rb[ib]].copy()

    @_locked
    def observations(self) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every multi-view observation: (photo ids by index, photo index (M,), feature (M,),
        word (M,), xy (M, 2))."""
        rows = np.flatnonzero(self._o_mv)
        return (
            list(self._ids),
            self._o_photo[rows].copy(),
            self._o_feat[rows].copy(),
            self._o_word[rows].copy(),
            self._o_xy[rows].copy(),
        )

    @_locked
    def kendall(self) -> tuple[float, float]:
        """Mean Kendall distance between each photo's own x (y) order of its words and the global order."""
        t = self._cache.get("kendall")
        if t is None:
            rows = np.flatnonzero(self._o_mv)
            rx, ry = self.rank_of(self._o_word[rows])
            ph = self._o_photo[rows]
            t = (
                mean_photo_distance(ph, self._o_xy[rows, 0], rx),
                mean_photo_distance(ph, self._o_xy[rows, 1], ry),
            )
            self._cache["kendall"] = t
        return t  # type: ignore[return-value]

    @_locked
    def stats(self) -> dict:
        rows = np.flatnonzero(self._o_mv)
        kx, ky = self.kendall()
        n_rej = int(sum(int((~ok).sum()) for ok in self._ok.values()))
        return {
            "photos": len(self._features),
            "features": int(sum(len(f) for f in self._features.values())),
            "words": int(len(np.unique(self._o_word))),
            "multi_view_words": int(len(self._wids)) if self._sol[0] is not None else 0,
            "observations": int(len(rows)),
            "rejected_observations": n_rej,
            "kendall_x": kx,
            "kendall_y": ky,
            "generation": self.generation,
            "tree_leaves": self.tree.n_leaves if self.tree is not None else 0,
            "branching": self.tree.K if self.tree is not None else 0,
            "aggregator": self.config.aggregator,
            "t_k": self.config.t_k,
            "last_build_s": self.last_build_s,
        }

    @_locked
    def integrity_check(self) -> str:
        return self.db.integrity_check()

    @_locked
    def flush(self) -> None:
        """Write the SOFA state now (it is otherwise written every config.sofa_persist_every
        ingests; the photos and their words are always written at once)."""
        if self._unsaved and self.tree is not None:
            self.db.update({}, {"sofa": self._sofa_bytes()})
            self._unsaved = 0

    @_locked
    def close(self) -> None:
        try:
            self.flush()
        finally:
            self.db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _derived_names() -> tuple[str, ...]:
    """Attributes that make up the derived state (dictionary, words, ranks): what a rebuild replaces."""
    probe = Store.__new__(Store)
    probe.config = StoreConfig()
    probe._reset_derived()
    return tuple(k for k in probe.__dict__ if k != "config")


_DERIVED = _derived_names()
