"""The from-scratch rebuild pipeline (sofa_store.store module docstring): dictionary -> one word
per photo per leaf -> geometric check -> first rank fit with rank cleaning -> weak-link cut ->
bridges -> second rank fit. Runs on a private Draft of a photo set, off the store; the facade
installs the result (``PreparedRebuild``) in one transaction.

The draft's arrays are all made here, so the pipeline may change them in place until it freezes
the draft into the prepared state.
"""

from __future__ import annotations

import ctypes
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sofa_store.bridge import components, find_bridges
from sofa_store.config import StoreConfig
from sofa_store.persist import WordRows, sofa_bytes, word_rows_of
from sofa_store.ranking import full_ranks
from sofa_store.state import Draft, PhotoSet, StoreState, empty_state
from sofa_store.table import build_table
from sofa_store.vocabulary import VocabTree, build_tree
from sofa_store.words import geometric_votes, representatives, supported_mask


def release_free_memory() -> None:
    """Hand the allocator's free pages back to the system (glibc malloc_trim; elsewhere nothing).
    The k-means leaves many freed blocks of a few MB inside the heap: without this the rank fit
    that follows grows the resident size on top of them (the 2,000-photo build's peak)."""
    global _TRIM
    if _TRIM is None:
        try:
            _TRIM = ctypes.CDLL("libc.so.6").malloc_trim
        except (OSError, AttributeError):
            _TRIM = False
    if _TRIM:
        _TRIM(0)


_TRIM: Any = None  # glibc's malloc_trim once looked up (False: not available)


class RebuildCancelled(Exception):
    """prepare_rebuild stopped because its ``cancel`` said so (e.g. the peer is closing)."""


@dataclass(frozen=True)
class PreparedRebuild:
    """A from-scratch rebuild computed off the store (Store.prepare_rebuild)."""

    base_generation: int  # generation of the store it was prepared from
    ids: frozenset  # the photos it covers
    state: StoreState  # the rebuilt dictionary, words and ranks of those photos
    words: WordRows  # what install_rebuild writes: the word rows ...
    db_state: dict[str, bytes | bytearray | None]  # ... and the state keys (tree, sofa)
    seconds: float  # wall time of the rebuild


def bridge_word_base(d: Draft) -> int:
    """The lowest word id a bridge can have: every leaf id of the tree (a base-K number of depth
    digits) lies below it."""
    return int(d.tree.K**d.tree.depth) if d.tree is not None else 0


def prepare(
    photos: PhotoSet, base_generation: int, c: StoreConfig, cancel: Callable[[], bool] | None = None
) -> PreparedRebuild:
    """Rebuild dictionary, words and the full rank aggregation of ``photos`` from scratch.
    Deterministic: photos are taken in sorted id order, all seeds come from the config.
    ``cancel`` is asked between the stages; when it says True, RebuildCancelled is raised."""

    def check_cancel() -> None:
        if cancel is not None and cancel():
            raise RebuildCancelled("rebuild cancelled")

    t0 = time.perf_counter()
    feats = photos.features
    ids = sorted(feats)
    d = Draft.from_state(empty_state(photos, generation=base_generation + 1))
    n_feat = sum(len(feats[p]) for p in ids)
    if len(ids) < 2 or n_feat < 2:
        d.last_build_s = time.perf_counter() - t0
        return PreparedRebuild(
            base_generation, frozenset(feats), d.freeze(0), {}, {"tree": None, "sofa": None}, d.last_build_s
        )
    check_cancel()
    desc = np.empty((n_feat, 128), np.uint8)  # filled photo by photo: descriptors may be read on demand
    start = 0
    for pid in ids:
        a = feats[pid].descriptors
        desc[start : start + len(a)] = a
        start += len(a)
    tree, leaf, dist = build_tree(
        desc,
        t_k=c.t_k,
        depth=c.depth,
        iters=c.kmeans_iters,
        train_max=c.kmeans_train_max,
        seed=c.seed,
        leaf_iters=c.kmeans_leaf_iters,
        train_per_center=c.kmeans_train_per_center,
        threads=c.build_threads,
    )
    d.tree = tree
    start = 0
    for pid in ids:
        n = len(feats[pid])
        d.leaf[pid] = representatives(leaf[start : start + n], dist[start : start + n], c.word_radius_d2())
        d.dist[pid] = dist[start : start + n].astype(np.float32)
        d.ok[pid] = np.ones(n, bool)
        start += n
    del desc, leaf, dist  # (every feature's leaf and distance: 48 MB at 2,000 photos, copied per photo above)
    release_free_memory()
    d.table = build_table(ids, feats, d.leaf, d.ok, c.min_photos_per_word)
    check_cancel()
    if c.geo_check:
        geometric_check(d, c)
    check_cancel()
    full_ranks(d, c, clean=True)
    # after the first fit (and its rank cleaning, which drops most look-alike matches between
    # photos the fit places far apart) cut the links no pair supports, join what falls off the
    # largest linked group through direct matches, and fit again
    check_cancel()
    changed = cut_weak_links(d, c)
    if c.bridge:
        check_cancel()
        changed |= add_bridges(d, c)
    if changed:
        check_cancel()
        full_ranks(d, c, clean=True)
    d.built_photos = len(ids)
    rows = d.table.rows
    fits = [float(d.table.mv[rows[p][0] : rows[p][1]].sum()) / max(1, len(feats[p])) for p in ids]
    d.built_fit = float(np.mean(fits))
    d.recent_fit = []
    words = word_rows_of(d, ids)
    tree_b = tree.to_bytes()
    d.tree = tree = VocabTree.from_bytes(tree_b)  # the same tree as views of its bytes: held once, not twice
    db_state: dict[str, bytes | bytearray | None] = {"tree": tree_b, "sofa": sofa_bytes(d)}
    d.last_build_s = time.perf_counter() - t0
    return PreparedRebuild(base_generation, frozenset(feats), d.freeze(0), words, db_state, d.last_build_s)


def geometric_check(d: Draft, c: StoreConfig) -> None:
    """Reject the observations that contradict a fundamental matrix of their photo pair
    (words.geometric_votes over the pairs sharing most words)."""
    t = d.table
    rows = np.flatnonzero(t.mv)
    inl, outl, _ = geometric_votes(
        t.photo[rows],
        t.word[rows],
        t.xy[rows],
        len(t.ids),
        min_shared=c.geo_min_shared,
        max_partners=c.geo_max_partners,
        threshold=c.geo_threshold_px,
        max_iters=c.geo_max_iters,
        confidence=c.geo_confidence,
        min_inlier_share=c.geo_min_inlier_share,
        threads=c.build_threads,
    )
    bad = rows[outl > inl]
    d.reject(t, bad)
    if len(bad):
        d.table = build_table(t.ids, d.photos.features, d.leaf, d.ok, c.min_photos_per_word)


def cut_weak_links(d: Draft, c: StoreConfig) -> bool:
    """Reject the observations that link their photo only through pairs sharing fewer than
    config.link_min_shared words (words.supported_mask). Returns whether any was rejected."""
    T = c.link_min_shared
    if T <= 1:
        return False
    t = d.table
    rows = np.flatnonzero(t.mv)
    keep = supported_mask(t.photo[rows], t.word[rows], len(t.ids), T)
    bad = rows[~keep]
    d.reject(t, bad)
    if len(bad):
        d.table = build_table(t.ids, d.photos.features, d.leaf, d.ok, c.min_photos_per_word)
    return len(bad) > 0


def add_bridges(d: Draft, c: StoreConfig) -> bool:
    """Join photos outside the largest linked group to it through verified direct matches
    (sofa_store.bridge). A match extends the word one side already has to the other side,
    or becomes a new word (ids from bridge_word_base() up, never a leaf of the tree, and small:
    readers index dense tables by word id). Returns whether any word changed."""
    t = d.table
    ids = t.ids
    rows = np.flatnonzero(t.mv)
    label = components(t.photo[rows], t.word[rows], len(ids), max(1, c.link_min_shared))
    if not (label != 0).any():
        return False
    bridges = find_bridges(
        [d.photos.features[p] for p in ids],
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
        threads=c.build_threads,
    )
    if not bridges:
        return False
    leaf, ok = d.leaf, d.ok  # this rebuild's own arrays (module docstring): changed in place
    mv_words = set(t.word[rows].tolist())
    have = {p: set(leaf[p][ok[p] & (leaf[p] >= 0)].tolist()) for p in ids}
    next_id = bridge_word_base(d)
    changed = False
    for a, b, ia, ib in bridges:
        pa, pb = ids[a], ids[b]
        for fa, fb in zip(ia.tolist(), ib.tolist(), strict=True):
            la, lb = int(leaf[pa][fa]), int(leaf[pb][fb])
            wa = la if (ok[pa][fa] and la in mv_words) else -1
            wb = lb if (ok[pb][fb] and lb in mv_words) else -1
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
                have[p].discard(int(leaf[p][f]))
                leaf[p][f] = w
                ok[p][f] = True
                have[p].add(w)
            mv_words.add(pairs[0][2])
            changed = True
    if changed:
        d.table = build_table(ids, d.photos.features, d.leaf, d.ok, c.min_photos_per_word)
    return changed
