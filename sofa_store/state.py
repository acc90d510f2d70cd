"""The store's state as values: the stored photos and everything derived from them.

A published ``StoreState`` is never changed: ingest and rebuild build a ``Draft`` (a working copy
whose containers are its own, whose arrays are shared with the state it came from and never
written in place), then ``Draft.freeze`` makes the next state and the store swaps its reference.
So a reader holding a state (``sofa_store.view.StoreView``) needs no lock. ``freeze`` marks the
derived arrays read-only, so an in-place write to a published array raises instead of silently
changing what a reader sees.

Only numpy and the store's own value types here: no I/O.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from sofa_store.aggregate_lsq import LsqSolution
from sofa_store.features import Features
from sofa_store.vocabulary import VocabTree


@dataclass(frozen=True)
class PhotoSet:
    """The stored photos: what was ingested, keyed by photo id, in ingest order."""

    features: Mapping[str, Features]
    K: Mapping[str, np.ndarray | None]  # (3, 3) intrinsics or None
    meta: Mapping[str, dict | None]
    digests: Mapping[str, str]  # content hash of (features, K), tells a re-send from a clash

    def with_added(self, fresh: Mapping[str, tuple[Features, np.ndarray | None, dict | None, str]]) -> PhotoSet:
        """A new set with ``fresh`` (photo id -> (features, K, meta, digest)) appended (new dicts)."""
        return PhotoSet(
            {**self.features, **{p: v[0] for p, v in fresh.items()}},
            {**self.K, **{p: v[1] for p, v in fresh.items()}},
            {**self.meta, **{p: v[2] for p, v in fresh.items()}},
            {**self.digests, **{p: v[3] for p, v in fresh.items()}},
        )


EMPTY_PHOTOS = PhotoSet({}, {}, {}, {})


@dataclass
class ColumnBuffers:
    """Over-allocated column arrays (name -> (capacity, ...) array) whose first ``used`` rows hold
    the rows of the longest table built on them. Tables are prefixes (views) of them: appending
    writes rows past ``used`` only, which no published table can see, so a published table never
    changes. Only the table that ends at ``used`` may append in place (the store appends from its
    latest state, under its lock); any other copies (sofa_store.table.append_photo)."""

    cols: dict[str, np.ndarray]
    used: int


@dataclass(frozen=True)
class ObservationTable:
    """One row per kept word observation (a photo's representative feature of a leaf).

    M rows; photo indices refer to ``ids``. ``sw_rows`` lists the rows sorted by word (stable),
    ``sw_words`` their words: the index behind every look-up by word."""

    ids: tuple[str, ...]  # photo index order
    pidx: Mapping[str, int]  # photo id -> index in ids
    rows: Mapping[str, tuple[int, int]]  # photo id -> its row range [start, end)
    photo: np.ndarray  # (M,) int64 photo index
    feat: np.ndarray  # (M,) int64 feature index in the photo
    word: np.ndarray  # (M,) int64 word id
    xy: np.ndarray  # (M, 2) float64 keypoint, pixels
    size: np.ndarray  # (M, 2) float64 (width, height) of the photo, pixels
    mv: np.ndarray  # (M,) bool: the word is seen in >= config.min_photos_per_word photos
    sw_words: np.ndarray  # (M,) int64 word of sw_rows, sorted
    sw_rows: np.ndarray  # (M,) int64 rows sorted by word
    # the column buffers behind photo/feat/word/xy/size when they are views of longer arrays
    # (sofa_store.table.append_photo appends in place of copying every row); not content
    buffers: ColumnBuffers | None = field(default=None, compare=False, repr=False)

    def arrays(self) -> tuple[np.ndarray, ...]:
        return (self.photo, self.feat, self.word, self.xy, self.size, self.mv, self.sw_words, self.sw_rows)


EMPTY_TABLE = ObservationTable(
    (),
    {},
    {},
    np.zeros(0, np.int64),
    np.zeros(0, np.int64),
    np.zeros(0, np.int64),
    np.zeros((0, 2), np.float64),
    np.zeros((0, 2), np.float64),
    np.zeros(0, bool),
    np.zeros(0, np.int64),
    np.zeros(0, np.int64),
)


@dataclass(frozen=True)
class RankState:
    """The rank solution of the multi-view words: one LsqSolution per axis (x, y) over W words."""

    wids: np.ndarray  # (W,) int64 word id of each compact solution index
    widx: Mapping[int, int]  # word id -> compact index
    sol: tuple[LsqSolution | None, LsqSolution | None]


EMPTY_RANKS = RankState(np.zeros(0, np.int64), {}, (None, None))


@dataclass(frozen=True)
class StoreState:
    """Everything the store answers from, at one moment. Never changed once published."""

    photos: PhotoSet
    tree: VocabTree | None  # the dictionary (None until the first build)
    generation: int  # rebuilds so far; word ids are only valid within one generation
    leaf: Mapping[str, np.ndarray]  # per photo (N,) int64 representative leaf or -1
    dist: Mapping[str, np.ndarray]  # per photo (N,) float32 squared distance to the leaf centroid
    ok: Mapping[str, np.ndarray]  # per photo (N,) bool, False = rejected by cleaning
    table: ObservationTable
    ranks: RankState
    built_photos: int  # photos the dictionary was built on
    built_fit: float  # mean share of multi-view features per photo at build time
    recent_fit: tuple[float, ...]  # the same share of the last incremental photos
    markov_finished: bool  # the Markov aggregator reached steady state (lsq: True)
    last_build_s: float  # wall time of the last rebuild, NaN when none ran in this process
    version: int  # grows with every published state (a reader may key its caches on it)


def empty_state(photos: PhotoSet = EMPTY_PHOTOS, *, generation: int = 0, version: int = 0) -> StoreState:
    """No dictionary, no words: a new store, or the start of a rebuild."""
    return StoreState(
        photos, None, generation, {}, {}, {}, EMPTY_TABLE, EMPTY_RANKS, 0, float("nan"), (), True, float("nan"), version
    )


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass
class Draft:
    """A working copy of a StoreState for ingest and rebuild (see module docstring).

    Its dicts and lists are its own (copied once in ``from_state``): changing them never touches
    the state it came from. Its arrays may be shared with that state: replace them, never write
    into them (those of a published state are read-only and raise). ``unsaved`` is persistence
    bookkeeping (ingests since the SOFA state was last written), carried for the facade."""

    photos: PhotoSet
    tree: VocabTree | None
    generation: int
    leaf: dict[str, np.ndarray]
    dist: dict[str, np.ndarray]
    ok: dict[str, np.ndarray]
    table: ObservationTable
    wids: np.ndarray
    widx: dict[int, int]
    sol: list[LsqSolution | None]
    built_photos: int
    built_fit: float
    recent_fit: list[float]
    markov_finished: bool
    last_build_s: float
    unsaved: int = 0
    _frozen: bool = field(default=False, init=False, repr=False)

    @classmethod
    def from_state(cls, st: StoreState, *, photos: PhotoSet | None = None, unsaved: int = 0) -> Draft:
        """A working copy of ``st`` (its photos replaced by ``photos`` when given)."""
        return cls(
            photos if photos is not None else st.photos,
            st.tree,
            st.generation,
            dict(st.leaf),
            dict(st.dist),
            dict(st.ok),
            st.table,
            st.ranks.wids,
            dict(st.ranks.widx),
            list(st.ranks.sol),
            st.built_photos,
            st.built_fit,
            list(st.recent_fit),
            st.markov_finished,
            st.last_build_s,
            unsaved,
        )

    def reject(self, t: ObservationTable, rows: np.ndarray) -> None:
        """Mark the observations ``rows`` (K,) of table ``t`` rejected (ok False); copy on write:
        each photo touched gets a new ok array."""
        by_photo: dict[str, list[int]] = {}
        for r in rows:
            by_photo.setdefault(t.ids[int(t.photo[r])], []).append(int(t.feat[r]))
        for pid, feats in by_photo.items():
            ok = self.ok[pid].copy()
            ok[feats] = False
            self.ok[pid] = ok

    def freeze(self, version: int) -> StoreState:
        """The next state (this draft must not be used afterwards: the state shares its dicts)."""
        assert not self._frozen, "a draft is frozen once"
        self._frozen = True
        for d in (self.leaf, self.dist, self.ok):
            for a in d.values():
                _readonly(a)
        for a in self.table.arrays():
            _readonly(a)
        _readonly(self.wids)
        for s in self.sol:
            if s is not None:
                for a in (s.r, s.s, s.b, s.weight):
                    _readonly(a)
        return StoreState(
            self.photos,
            self.tree,
            self.generation,
            self.leaf,
            self.dist,
            self.ok,
            self.table,
            RankState(self.wids, self.widx, (self.sol[0], self.sol[1])),
            self.built_photos,
            self.built_fit,
            tuple(self.recent_fit),
            self.markov_finished,
            self.last_build_s,
            version,
        )
