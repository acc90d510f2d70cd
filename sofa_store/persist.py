"""What the store keeps in its SQLite file besides the photos, as bytes and back: the SOFA state
blob (photo order, ranked words, rank solutions, rebuild-policy figures) and the per-photo word
rows; and reading a store's photos and derived state back from a StoreDB (all SQL stays in
sofa_store.db).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import numpy as np

from sofa_store import aggregate_lsq as lsq
from sofa_store.config import StoreConfig
from sofa_store.db import StoreDB
from sofa_store.features import Features
from sofa_store.npy_lock import NPY_LOCK
from sofa_store.ondemand import DescriptorCache, StoredFeatures
from sofa_store.state import Draft, PhotoSet, empty_state
from sofa_store.table import build_table
from sofa_store.vocabulary import VocabTree

# photo id -> (dictionary generation, leaf (N,) int64, dist (N,) float32, ok (N,) bool)
WordRows = dict[str, tuple[int, np.ndarray, np.ndarray, np.ndarray]]


def _npz(**arrays: Any) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def sofa_bytes(d: Draft) -> bytes:
    """The SOFA state blob of a draft (npz)."""
    ids = d.table.ids
    arrays = {
        "generation": np.int64(d.generation),
        "ids": np.array(ids, dtype=str),
        "wids": d.wids,
        "built_photos": np.int64(d.built_photos),
        "built_fit": np.float64(d.built_fit),
        "recent_fit": np.array(d.recent_fit, np.float64),
    }
    for a in (0, 1):
        sol = d.sol[a] or lsq.LsqSolution(np.zeros(0), np.ones(len(ids)), np.zeros(len(ids)), np.ones(0), 1.0)
        arrays.update({f"r{a}": sol.r, f"s{a}": sol.s, f"b{a}": sol.b, f"sig{a}": np.float64(sol.sigma)})
    return _npz(**arrays)


def word_rows_of(d: Draft, ids: list[str]) -> WordRows:
    """The word rows of the photos ``ids`` of a draft."""
    return {p: (d.generation, d.leaf[p], d.dist[p], d.ok[p]) for p in ids}


def load_photos(db: StoreDB, cache: DescriptorCache | None = None) -> PhotoSet:
    """Every stored photo, in ingest order (with ``cache``: descriptors on demand, sofa_store.ondemand)."""
    features: dict[str, Features] = {}
    K: dict[str, np.ndarray | None] = {}
    meta: dict[str, dict | None] = {}
    digests: dict[str, str] = {}
    for row in db.photos(descriptors=cache is None):
        pid = row["id"]
        if cache is not None:
            features[pid] = StoredFeatures(
                pid, cache, row["keypoints"], row["scales"], row["angles"], row["width"], row["height"]
            )
        else:
            features[pid] = Features(
                row["keypoints"], row["descriptors"], row["scales"], row["angles"], row["width"], row["height"]
            )
        K[pid] = row["K"]
        meta[pid] = row["meta"]
        digests[pid] = row["digest"]
    return PhotoSet(features, K, meta, digests)


@dataclass(frozen=True)
class SavedSofa:
    """The decoded SOFA state blob."""

    generation: int
    ids: list[str]  # photo order of the observation table
    wids: np.ndarray  # (W,) int64
    built_photos: int
    built_fit: float
    recent_fit: list[float]
    sol: list[lsq.LsqSolution]  # x, y


def decode_sofa(b: bytes) -> SavedSofa:
    with NPY_LOCK:  # the npz's members are parsed as they are read (see sofa_store.npy_lock)
        z = np.load(io.BytesIO(b), allow_pickle=False)
        return SavedSofa(
            int(z["generation"]),
            [str(s) for s in z["ids"]],
            z["wids"].astype(np.int64),
            int(z["built_photos"]),
            float(z["built_fit"]),
            [float(v) for v in z["recent_fit"]],
            [lsq.LsqSolution(z[f"r{a}"], z[f"s{a}"], z[f"b{a}"], np.ones(0), float(z[f"sig{a}"])) for a in (0, 1)],
        )


def restore(photos: PhotoSet, tree: VocabTree, saved: SavedSofa, words: WordRows, c: StoreConfig) -> Draft:
    """A draft of the saved state: the photos ``saved.ids`` with their word rows (of the saved
    generation, checked by the caller), the table and the saved ranks."""
    d = Draft.from_state(empty_state(photos, generation=saved.generation))
    d.tree = tree
    for pid in saved.ids:
        _, leaf, dist, ok = words[pid]
        d.leaf[pid], d.dist[pid], d.ok[pid] = leaf, dist, ok
    d.built_photos = saved.built_photos
    d.built_fit = saved.built_fit
    d.recent_fit = list(saved.recent_fit)
    d.table = build_table(saved.ids, photos.features, d.leaf, d.ok, c.min_photos_per_word)
    d.wids = saved.wids
    d.widx = {int(w): i for i, w in enumerate(d.wids)}
    d.sol = list(saved.sol)
    return d
