"""Integration: the store as the peer node drives it (incremental ingests in arrival order, reopen).

Regression for the demo's ingest KeyError in Store._update_ranks_incremental: _append_rows
inserted a photo's new words into the word-sorted row index with np.insert, which keeps the
given order for equal insertion positions; two new words falling into the same gap of the
sorted index (common when the dictionary has many unused leaves) left the index unsorted, so
later searchsorted look-ups returned rows of other words.
"""

from __future__ import annotations

import numpy as np
import pytest

from simulations.store_synth import make_scene
from sofa_store import Store, StoreConfig


@pytest.fixture(scope="module")
def scene():
    return make_scene(n_photos=10, n_points=1200, seed=5)


def _check_word_index(store: Store) -> None:
    """Every multi-view observation a photo reports (words_of) is found by photos_with_word, and
    nothing photos_with_word returns carries another word."""
    # the word-sorted row index behind photos_with_word, correspondences and the rank updates
    assert np.all(np.diff(store._sw_words) >= 0), "word index not sorted"
    assert np.array_equal(store._o_word[store._sw_rows], store._sw_words)
    found: dict[int, set[tuple[str, int]]] = {}
    for pid in store.photo_ids():
        for feat, w in enumerate(store.words_of(pid)):
            if w >= 0:
                found.setdefault(int(w), set()).add((pid, feat))
    for w, obs in found.items():
        got = {(p, i) for p, i, _ in store.photos_with_word(w)}
        assert got == obs, f"word {w}: index gives {sorted(got)[:4]}..., words_of gives {sorted(obs)[:4]}..."


def test_incremental_ingest_keeps_word_index_sorted(scene, tmp_path):
    # no rebuild after the first build: every later photo goes through the incremental path; a
    # wide word radius gives words in leaves the first photos left empty (new words in one gap)
    cfg = StoreConfig(auto_rebuild=False, min_photos_to_build=2, geo_check=False, word_radius=0.5)
    order = np.random.default_rng(1).permutation(len(scene.ids))
    path = tmp_path / "s.sqlite"
    store = Store(path, config=cfg)
    for k, i in enumerate(order):
        assert store.add_photo(scene.ids[i], scene.features[i])
        if k % 3 == 2:
            _check_word_index(store)
    _check_word_index(store)
    n_words = store.stats()["multi_view_words"]
    store.close()
    # reopened from SQLite (persisted SOFA state plus replayed ingests): same index
    again = Store(path, config=cfg)
    assert again.photo_ids() == sorted(scene.ids)
    assert again.stats()["multi_view_words"] == n_words
    _check_word_index(again)
    again.close()


def test_failed_ingest_leaves_store_usable(scene, tmp_path):
    cfg = StoreConfig(auto_rebuild=False, min_photos_to_build=2, geo_check=False, word_radius=0.5)
    store = Store(tmp_path / "s.sqlite", config=cfg)
    for i in range(6):
        store.add_photo(scene.ids[i], scene.features[i])
    before = store.stats()
    bad = scene.features[6]
    with pytest.raises(ValueError):  # K of the wrong shape: rejected before anything is stored
        store.add_photo("broken", bad, K=np.eye(2))
    assert store.stats() == before
    assert "broken" not in store.photo_ids()
    for i in range(6, 10):
        assert store.add_photo(scene.ids[i], scene.features[i])
    _check_word_index(store)
    store.close()


def test_reopen_after_crash_replays_unsaved_ingests(scene, tmp_path):
    """A peer killed between SOFA state writes (every config.sofa_persist_every ingests) reopens
    its store file with every photo and the same words (the unsaved ingests are replayed)."""
    cfg = StoreConfig(auto_rebuild=False, min_photos_to_build=2, geo_check=False, word_radius=0.5,
                      sofa_persist_every=4)
    path = tmp_path / "s.sqlite"
    store = Store(path, config=cfg)
    for i in range(7):  # built at 2, state written at 2 + 4 = 6, one ingest unsaved
        store.add_photo(scene.ids[i], scene.features[i])
    words = {p: store.words_of(p) for p in store.photo_ids()}
    store.db.close()  # like SIGKILL: no flush of the SOFA state
    again = Store(path, config=cfg)
    assert again.photo_ids() == sorted(scene.ids[:7])
    for p, w in words.items():
        assert np.array_equal(again.words_of(p), w), p
    _check_word_index(again)
    for i in range(7, 10):  # and it carries on
        assert again.add_photo(scene.ids[i], scene.features[i])
    _check_word_index(again)
    again.close()
