"""The parts behind the Store facade, each on its own: the observation table (built vs extended
photo by photo), the rebuild pipeline as a function of a photo set, the SOFA state blob round
trip, the batch screening of ingest, and drafts that never change the state they came from."""

from __future__ import annotations

import numpy as np
import pytest

from simulations.store_synth import make_scene
from sofa_store import Store, StoreConfig
from sofa_store.ingest import apply, screen
from sofa_store.persist import decode_sofa, restore, sofa_bytes
from sofa_store.rebuild import PreparedRebuild, RebuildCancelled, prepare
from sofa_store.state import EMPTY_PHOTOS, Draft
from sofa_store.table import append_photo, build_table
from sofa_store.view import StoreView


@pytest.fixture(scope="module")
def scene():
    return make_scene(n_photos=10, n_points=1200, max_features=300, seed=7)


@pytest.fixture(scope="module")
def photos(scene):
    items = [(p, f, cam.K, None) for p, f, cam in zip(scene.ids, scene.features, scene.cameras, strict=True)]
    _, fresh = screen({}, items)
    return EMPTY_PHOTOS.with_added(fresh)


@pytest.fixture(scope="module")
def prepared(photos) -> PreparedRebuild:
    return prepare(photos, 0, StoreConfig())


def test_prepare_is_the_store_rebuild(scene, photos, prepared):
    cfg = StoreConfig()
    assert prepared.base_generation == 0 and prepared.state.generation == 1
    assert prepared.ids == frozenset(scene.ids) and set(prepared.words) == set(scene.ids)
    s = Store(":memory:", StoreConfig(min_photos_to_build=10**6))
    s.add_photos([(p, photos.features[p], photos.K[p]) for p in scene.ids])
    s.rebuild()
    v = StoreView(prepared.state, cfg)
    assert v.fingerprint() == s.fingerprint()
    for p in scene.ids:
        assert np.array_equal(v.words_of(p), s.words_of(p))
    assert prepare(photos, 0, cfg).state.table.word.tobytes() == prepared.state.table.word.tobytes()
    with pytest.raises(RebuildCancelled):
        prepare(photos, 0, cfg, cancel=lambda: True)
    s.close()


def test_table_extended_photo_by_photo_equals_the_built_table(prepared):
    st, c = prepared.state, StoreConfig()
    ids = list(st.table.ids)
    t = build_table(ids[:3], st.photos.features, st.leaf, st.ok, c.min_photos_per_word)
    for p in ids[3:]:
        sel = np.flatnonzero((st.leaf[p] >= 0) & st.ok[p])
        t = append_photo(t, p, sel, st.leaf[p][sel], st.photos.features[p], c.min_photos_per_word)
    full = st.table
    assert t.ids == full.ids and t.rows == full.rows
    for a, b in zip(t.arrays(), full.arrays(), strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)


def test_sofa_blob_round_trip(photos, prepared):
    st, c = prepared.state, StoreConfig()
    blob = sofa_bytes(Draft.from_state(st))
    assert blob == prepared.db_state["sofa"]
    d = restore(photos, st.tree, decode_sofa(blob), prepared.words, c)
    v, ref = StoreView(d.freeze(1), c), StoreView(st, c)
    assert v.fingerprint() == ref.fingerprint()
    assert {k: x for k, x in v.stats().items() if k != "last_build_s"} == {
        k: x for k, x in ref.stats().items() if k != "last_build_s"
    }


def test_screen_checks_a_batch(scene):
    f0, f1 = scene.features[0], scene.features[1]
    ok, fresh = screen({}, [("a", f0), ("a", f0), ("b", f1, None, {"x": 1})])
    assert ok == [True, False, True] and list(fresh) == ["a", "b"] and fresh["b"][2] == {"x": 1}
    ok, fresh = screen({"a": fresh["a"][3]}, [("a", f0)])
    assert ok == [False] and not fresh
    with pytest.raises(ValueError, match="different content"):
        screen({}, [("a", f0), ("a", f1)])
    with pytest.raises(ValueError, match="JSON"):
        screen({}, [("c", f0, None, {"x": object()})])


def test_a_draft_leaves_its_state_alone(scene, prepared):
    st, c = prepared.state, StoreConfig()
    before = StoreView(st, c)
    fp, words = before.fingerprint(), {p: before.words_of(p) for p in st.table.ids}
    # take a photo out of a draft's table and put it back through the incremental path
    last = st.table.ids[-1]
    d = Draft.from_state(st)
    d.table = build_table(st.table.ids[:-1], st.photos.features, st.leaf, st.ok, c.min_photos_per_word)
    apply(d, last, st.leaf[last], st.dist[last], st.ok[last], c)
    after = StoreView(d.freeze(1), c)
    assert after.words_of(last).shape == words[last].shape
    assert StoreView(st, c).fingerprint() == fp
    for p, w in words.items():
        assert np.array_equal(StoreView(st, c).words_of(p), w)
