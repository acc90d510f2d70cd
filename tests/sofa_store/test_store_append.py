"""Appending a photo to the observation table writes into shared column buffers
(sofa_store.table.append_photo): a published table never changes, two appends to the same
table do not see each other, and the appended table equals one built from scratch."""

from __future__ import annotations

import numpy as np

from simulations.store_synth import make_scene
from sofa_store import Store, StoreConfig
from sofa_store.table import append_photo, build_table

COLS = ("photo", "feat", "word", "xy", "size", "mv", "sw_words", "sw_rows")


def _copy(t) -> dict[str, np.ndarray]:
    return {c: getattr(t, c).copy() for c in COLS}


def _same(t, saved: dict[str, np.ndarray]) -> None:
    for c in COLS:
        np.testing.assert_array_equal(getattr(t, c), saved[c], err_msg=c)


def test_published_tables_do_not_change_and_equal_a_fresh_build():
    sc = make_scene(n_photos=16, n_points=1500, max_features=300, seed=8)
    s = Store(":memory:", StoreConfig(min_photos_to_build=10**6, auto_rebuild=False))
    s.add_photos(list(zip(sc.ids[:10], sc.features[:10], strict=True)), rebuild=False)
    s.rebuild()
    views = []
    for pid, f in zip(sc.ids[10:], sc.features[10:], strict=True):
        views.append((s.snapshot(), _copy(s.snapshot().state.table)))
        s.add_photo(pid, f)  # one at a time: the incremental path appends to the table
    for v, saved in views:
        _same(v.state.table, saved)
    st = s.snapshot().state
    t = st.table
    assert t.buffers is not None  # the appends shared buffers
    fresh = build_table(t.ids, st.photos.features, st.leaf, st.ok, s.config.min_photos_per_word)
    for c in ("photo", "feat", "word", "xy", "size", "mv", "sw_words"):
        np.testing.assert_array_equal(getattr(t, c), getattr(fresh, c), err_msg=c)
    assert t.rows == fresh.rows and t.ids == fresh.ids
    # the index lists the same rows per word (a stable sort of the same words)
    np.testing.assert_array_equal(t.word[t.sw_rows], fresh.word[fresh.sw_rows])


def test_two_appends_to_one_table_are_independent():
    sc = make_scene(n_photos=6, n_points=800, max_features=200, seed=9)
    ids = sc.ids[:4]
    feats = dict(zip(ids, sc.features, strict=False))
    leaf = {p: np.where(np.arange(len(f)) % 3 == 0, np.arange(len(f)) % 50, -1) for p, f in feats.items()}
    ok = {p: np.ones(len(leaf[p]), bool) for p in ids}
    t = build_table(ids, feats, leaf, ok, 2)
    sel = np.arange(0, 30, 2)
    a = append_photo(t, sc.ids[4], sel, sel % 50, sc.features[4], 2)
    saved_t, saved_a = _copy(t), _copy(a)
    b = append_photo(t, sc.ids[5], sel[:5], (sel[:5] + 7) % 50, sc.features[5], 2)  # from t again, not a
    c = append_photo(a, sc.ids[5], sel[:3], sel[:3] % 50, sc.features[5], 2)  # a grows on
    _same(t, saved_t)
    _same(a, saved_a)
    assert len(b.word) == len(t.word) + 5 and len(c.word) == len(a.word) + 3
    np.testing.assert_array_equal(b.word[len(t.word):], (sel[:5] + 7) % 50)
    np.testing.assert_array_equal(c.word[len(a.word):], sel[:3] % 50)
    np.testing.assert_array_equal(c.word[: len(a.word)], saved_a["word"])
