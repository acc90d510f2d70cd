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

Parts (``Store`` is the facade over them):
  state.py    the state as immutable values (photos, dictionary, words, observation table, ranks)
              and the Draft that ingest and rebuild work on before it is published
  view.py     StoreView: the read-only queries over one state (what Store.snapshot() hands out)
  table.py    the observation table: built from word rows, extended by one photo
  ranking.py  the rank aggregation: full (with rank cleaning), warm-started per photo, rank table
  ingest.py   checking and quantising new photos between rebuilds; the rebuild policy
  rebuild.py  the from-scratch rebuild pipeline (PreparedRebuild, RebuildCancelled)
  persist.py  the SOFA state blob and word rows as bytes, reading a store back from StoreDB
  db.py       the SQLite file (all SQL)
"""

from __future__ import annotations

import dataclasses
import logging
import os
import sqlite3
import threading
import zipfile
from collections.abc import Callable, Mapping, Sequence
from functools import wraps
from typing import Any, TypeVar

import numpy as np

from sofa_store import ingest, ondemand, persist
from sofa_store import rebuild as rebuilding  # the module; Store.rebuild is the method
from sofa_store.config import StoreConfig
from sofa_store.db import DescriptorReader, StoreDB
from sofa_store.features import Features
from sofa_store.ingest import PhotoIn
from sofa_store.intervals import Interval
from sofa_store.ondemand import DescriptorCache
from sofa_store.rebuild import PreparedRebuild, RebuildCancelled
from sofa_store.state import Draft, StoreState, empty_state
from sofa_store.view import StoreView
from sofa_store.vocabulary import VocabTree

__all__ = ["PhotoIn", "PreparedRebuild", "RebuildCancelled", "Store", "StoreView"]

log = logging.getLogger(__name__)

_F = TypeVar("_F", bound=Callable[..., Any])


def _locked(fn: _F) -> _F:
    """Serialise a writing method: a peer calls the store from network callback threads."""

    @wraps(fn)
    def wrapper(self: Store, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            return fn(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]


class Store:
    """All photos of a session and their SOFA (see module docstring).

    The facade: owns the SQLite file (StoreDB), the current state (a StoreView of an immutable
    StoreState, sofa_store.state) and one lock. The lock guards the SQLite connection and every
    read-modify-publish of the state (ingest, rebuild install, reopen, flush): one writer at a
    time, and the state written to the file is the one published. Reads need no lock: each
    query asks the view current at its call, and ``snapshot()`` hands that view out (it stays
    valid and unchanged while the store ingests or installs a rebuild).
    """

    def __init__(self, path: str | os.PathLike = ":memory:", config: StoreConfig | None = None) -> None:
        config = config or StoreConfig()
        self._lock = threading.RLock()
        if config.aggregator not in ("lsq", "markov"):
            raise ValueError(f"unknown aggregator {config.aggregator!r} (lsq or markov)")
        self._config = config
        self.db = StoreDB(path)
        # features on demand (sofa_store.ondemand): a file store keeps descriptors in the file
        self._desc: DescriptorCache | None = None
        if self.db.path != ":memory:" and config.features_on_demand:
            self._desc = DescriptorCache(DescriptorReader(self.db.path), int(config.descriptor_cache_mb * 2**20))
        self._unsaved = 0  # incremental ingests since the SOFA state was last written
        self._view = StoreView(empty_state(), config)
        try:
            with self._lock:
                self._load()
        except (ValueError, KeyError, EOFError, OSError, zipfile.BadZipFile, sqlite3.DatabaseError) as exc:
            self.db.close()  # and its file lock
            if self._desc is not None:
                self._desc.close()
            raise ValueError(
                f"the store {path} is damaged ({type(exc).__name__}: {exc}); move it aside to start "
                "afresh (a peer then catches up from the network)"
            ) from exc

    # ------------------------------------------------------------------------ state -------
    @property
    def config(self) -> StoreConfig:
        return self._config

    @config.setter
    def config(self, config: StoreConfig) -> None:
        """A new config applies to the next ingest and rebuild (and to the queries from now on)."""
        with self._lock:
            self._config = config
            self._view = StoreView(self._view.state, config)

    def snapshot(self) -> StoreView:
        """A read-only view of the current state (O(1)): it keeps answering exactly as now, from
        any thread and without a lock, while the store ingests photos or installs a rebuild."""
        return self._view

    def _publish(self, state: StoreState) -> None:
        self._view = StoreView(state, self._config)  # one reference swap: readers see old or new

    def _commit(self, d: Draft) -> None:
        self._unsaved = d.unsaved
        self._publish(d.freeze(self._view.state.version + 1))

    @property
    def tree(self) -> VocabTree | None:
        return self._view.tree

    @property
    def generation(self) -> int:
        return self._view.generation

    @property
    def markov_finished(self) -> bool:
        return self._view.markov_finished

    @property
    def last_build_s(self) -> float:
        return self._view.last_build_s

    # the word-sorted row index (tests check it stays sorted through ingests)
    @property
    def _sw_words(self) -> np.ndarray:
        return self._view.state.table.sw_words

    @property
    def _sw_rows(self) -> np.ndarray:
        return self._view.state.table.sw_rows

    @property
    def _o_word(self) -> np.ndarray:
        return self._view.state.table.word

    def _load(self) -> None:
        """Open the photos and the derived state saved in the file; photos ingested after the
        last saved SOFA state (it is saved every config.sofa_persist_every ingests and on close)
        are replayed in ingest order; out-of-date or missing state is rebuilt."""
        c = self._config
        photos = persist.load_photos(self.db, self._desc)
        self._publish(empty_state(photos))
        tree_b = self.db.get_state("tree")
        sofa_b = self.db.get_state("sofa")
        if tree_b is None or sofa_b is None:
            if len(photos.features) >= c.min_photos_to_build:
                self.rebuild()
            return
        tree = VocabTree.from_bytes(tree_b)
        saved = persist.decode_sofa(sofa_b)
        words = self.db.words()
        if any(pid not in words or words[pid][0] != saved.generation for pid in saved.ids):
            log.warning("store %s: word rows out of date, rebuilding", self.db.path)
            self._publish(empty_state(photos, generation=saved.generation))
            self.rebuild()
            return
        d = persist.restore(photos, tree, saved, words, c)
        known = set(saved.ids)
        for pid in [p for p in photos.features if p not in known]:
            row = words.get(pid)
            if row is not None and row[0] == d.generation:
                ingest.apply(d, pid, row[1], row[2], row[3], c)
                d.unsaved += 1
            else:
                w, st = ingest.ingest_derived(d, pid, c)
                self.db.update(w, st)
        self._commit(d)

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
        c = self._config
        cur = self._view.state
        result, fresh = ingest.screen(cur.photos.digests, photos)
        if not fresh:
            return result
        rows = ingest.photo_rows(fresh, self.db.next_seq())
        d = Draft.from_state(cur, photos=cur.photos.with_added(fresh), unsaved=self._unsaved)
        if d.tree is None:
            self.db.ingest_many(rows, {}, {})
            self._lean(d, fresh)
            self._commit(d)
            if len(d.photos.features) >= c.min_photos_to_build:
                self.rebuild()
            return result
        # a failure below publishes nothing: the store stays as it was
        words, state = ingest.derive_batch(d, list(fresh), c)
        self.db.ingest_many(rows, words, state)
        self._lean(d, fresh)
        self._commit(d)
        if (c.auto_rebuild if rebuild is None else rebuild) and ingest.needs_rebuild(self._view.state, c):
            self.rebuild()
        return result

    def _lean(self, d: Draft, fresh: Mapping[str, object]) -> None:
        """Once the photos ``fresh`` are committed to the file: their descriptors leave memory
        (read on demand, sofa_store.ondemand); a store in memory keeps them."""
        if self._desc is None:
            return
        cache = self._desc
        feats = {p: (ondemand.lean(p, f, cache) if p in fresh else f) for p, f in d.photos.features.items()}
        d.photos = dataclasses.replace(d.photos, features=feats)

    def descriptor_cache_bytes(self) -> int:
        """Bytes of stored photos' descriptors held in memory now (0 for a store in memory, which
        holds them all in its photos)."""
        return 0 if self._desc is None else self._desc.cached_bytes()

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
            st, c = self._view.state, self._config
        return rebuilding.prepare(st.photos, st.generation, c, cancel)

    @_locked
    def install_rebuild(self, rb: PreparedRebuild) -> bool:
        """Install a prepared rebuild: one transaction writes its dictionary, words and ranks; photos
        stored since it was prepared are then quantised into the new dictionary (same transaction).
        Returns False (nothing changes) when the store was rebuilt in between."""
        cur = self._view.state
        if rb.base_generation != cur.generation or not rb.ids.issubset(cur.photos.features):
            return False
        d = Draft.from_state(rb.state, photos=cur.photos)
        words, state = dict(rb.words), dict(rb.db_state)
        late = [p for p in cur.photos.features if p not in rb.ids]  # ingest order
        if late and d.tree is not None:
            w, st = ingest.derive_batch(d, late, self._config)
            words.update(w)
            state.update(st)
        self.db.replace_derived(words, state)
        self._commit(d)
        return True

    def rebuild_due(self) -> bool:
        """The rebuild policy (module docstring) asks for a rebuild now."""
        return ingest.rebuild_due(self._view.state, self._config)

    def unsettled(self) -> int:
        """Photos stored since the last rebuild (0: the store equals a from-scratch build of its
        photos, the same on every replica holding the same photos)."""
        return self._view.unsettled()

    def fingerprint(self) -> str:
        """Short hash of the photo set, the words and the ranks: equal on two stores holding the
        same photos after a rebuild (whatever order the photos came in)."""
        return self._view.fingerprint()

    def bridge_word_base(self) -> int:
        """The lowest word id a bridge (a direct match added at the rebuild) can have: every leaf id
        of the current tree (a base-K number of depth digits) lies below it."""
        return self._view.bridge_word_base()

    # ----------------------------------------------------------------------- queries -------
    # each asks the current view (sofa_store.view.StoreView documents them)
    def photo_ids(self) -> list[str]:
        return self._view.photo_ids()

    def __len__(self) -> int:
        return len(self._view)

    def __contains__(self, photo_id: str) -> bool:
        return photo_id in self._view

    def features(self, photo_id: str) -> Features:
        return self._view.features(photo_id)

    def photo_K(self, photo_id: str) -> np.ndarray | None:
        return self._view.photo_K(photo_id)

    def photo_meta(self, photo_id: str) -> dict | None:
        return self._view.photo_meta(photo_id)

    def words_of(self, photo_id: str) -> np.ndarray:
        return self._view.words_of(photo_id)

    def quantize(self, features: Features, *, min_photos: int | None = None) -> np.ndarray:
        return self._view.quantize(features, min_photos=min_photos)

    def ranks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._view.ranks()

    def rank_of(self, word_ids: np.ndarray | Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        return self._view.rank_of(word_ids)

    def interval_of_words(self, word_ids: np.ndarray | Sequence[int]) -> Interval:
        return self._view.interval_of_words(word_ids)

    def interval(self, photo_id: str) -> Interval:
        return self._view.interval(photo_id)

    def overlapping(self, interval: Interval, min_overlap: float = 0.0) -> list[tuple[str, float]]:
        return self._view.overlapping(interval, min_overlap)

    def photos_with_word(self, word_id: int) -> list[tuple[str, int, np.ndarray]]:
        return self._view.photos_with_word(word_id)

    def words_near(self, photo_id: str, xy: np.ndarray | Sequence[float], k: int = 10) -> np.ndarray:
        return self._view.words_near(photo_id, xy, k)

    def correspondences(self, photo_a: str, photo_b: str) -> tuple[np.ndarray, np.ndarray]:
        return self._view.correspondences(photo_a, photo_b)

    def observations(self) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self._view.observations()

    def kendall(self) -> tuple[float, float]:
        return self._view.kendall()

    def stats(self) -> dict:
        return self._view.stats()

    # ---------------------------------------------------------------------- the file -------
    @_locked
    def integrity_check(self) -> str:
        return self.db.integrity_check()

    @_locked
    def flush(self) -> None:
        """Write the SOFA state now (it is otherwise written every config.sofa_persist_every
        ingests; the photos and their words are always written at once)."""
        st = self._view.state
        if self._unsaved and st.tree is not None:
            self.db.update({}, {"sofa": persist.sofa_bytes(Draft.from_state(st))})
            self._unsaved = 0

    @_locked
    def close(self) -> None:
        try:
            self.flush()
        finally:
            self.db.close()
            if self._desc is not None:
                self._desc.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
