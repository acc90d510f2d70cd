"""Store.snapshot(): a read-only view of one state that keeps answering exactly as when it was
taken while the store ingests photos or installs a rebuild, readable from another thread
without a lock; the store's own reads equal a fresh snapshot's."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from simulations.store_synth import make_scene
from sofa_store import Store, StoreConfig
from sofa_store.view import StoreView


@pytest.fixture(scope="module")
def scene():
    return make_scene(n_photos=16, n_points=1500, facade=50.0, max_features=300, seed=11)


def _items(scene, idx):
    return [(scene.ids[i], scene.features[i], scene.cameras[i].K, {"i": int(i)}) for i in idx]


def _answers(v, scene) -> dict:
    """Everything a view answers that guidance, the peer and the CLI read (arrays as arrays)."""
    ids = v.photo_ids()
    out: dict = {"ids": ids, "len": len(v), "gen": v.generation, "fp": v.fingerprint()}
    out["unsettled"] = v.unsettled()
    out["stats"] = {k: val for k, val in v.stats().items() if k != "last_build_s"}
    out["ranks"] = v.ranks()
    out["obs"] = v.observations()
    out["kendall"] = v.kendall()
    out["words"] = {p: v.words_of(p) for p in ids}
    out["iv"] = {p: v.interval(p) for p in ids}
    out["K"] = {p: v.photo_K(p) for p in ids}
    out["meta"] = {p: v.photo_meta(p) for p in ids}
    out["q"] = [v.quantize(f) for f in scene.features[-3:]] + [v.quantize(scene.features[0], min_photos=1)]
    if len(ids) >= 2:
        out["corr"] = v.correspondences(ids[0], ids[1])
        out["near"] = v.words_near(ids[1], [200.0, 150.0], 6)
        out["over"] = v.overlapping(v.interval(ids[0]))
    w = out["ranks"][0]
    if len(w):
        out["rank_of"] = v.rank_of(w[:: max(1, len(w) // 50)])
        out["pww"] = v.photos_with_word(int(w[len(w) // 2]))
        out["iv_words"] = v.interval_of_words(w[:40])
    return out


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return isinstance(b, list | tuple) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    return a == b


def test_snapshot_is_a_view_of_the_current_state(scene):
    s = Store(":memory:", StoreConfig(min_photos_to_build=4, auto_rebuild=False))
    s.add_photos(_items(scene, range(6)))
    v = s.snapshot()
    assert isinstance(v, StoreView)
    assert v.config == s.config and v.tree is s.tree
    assert _same(_answers(v, scene), _answers(s, scene))  # the store reads what a fresh snapshot reads
    assert s.snapshot() is v  # nothing changed: the same view (taking one costs nothing)
    s.close()


def test_view_taken_before_ingest_and_rebuild_answers_as_before(scene):
    s = Store(":memory:", StoreConfig(min_photos_to_build=4, auto_rebuild=False))
    s.add_photos(_items(scene, range(5)))
    v0 = s.snapshot()
    before = _answers(v0, scene)
    # one by one (incremental path), then a burst (one quantisation, one rank solve)
    s.add_photo(scene.ids[5], scene.features[5], K=scene.cameras[5].K)
    s.add_photos(_items(scene, range(6, 8)))
    v1 = s.snapshot()
    mid = _answers(v1, scene)
    s.add_photos(_items(scene, range(8, 13)))
    assert _same(_answers(v0, scene), before)
    assert _same(_answers(v1, scene), mid)
    assert s.photo_ids() == sorted(scene.ids[:13]) and v0.photo_ids() == sorted(scene.ids[:5])
    assert not _same(_answers(s, scene)["words"], mid["words"])
    # a rebuild prepared off the store, installed after more photos came: the old views stand
    rb = s.prepare_rebuild()
    s.add_photos(_items(scene, range(13, 16)))
    v2 = s.snapshot()
    late = _answers(v2, scene)
    assert s.install_rebuild(rb)
    assert s.generation == v2.generation + 1 and s.unsettled() == 3
    for v, ans in ((v0, before), (v1, mid), (v2, late)):
        assert _same(_answers(v, scene), ans)
    assert _same(_answers(s.snapshot(), scene), _answers(s, scene))
    s.close()


def test_published_arrays_are_read_only(scene):
    s = Store(":memory:", StoreConfig(min_photos_to_build=4))
    s.add_photos(_items(scene, range(6)))
    st = s.snapshot().state
    for a in (st.table.word, st.table.mv, st.table.sw_rows, st.ranks.wids, st.ranks.sol[0].r, st.ok[scene.ids[0]]):
        with pytest.raises(ValueError):
            a[:1] = a[:1]
    s.close()


def test_reader_thread_without_lock_while_a_burst_is_ingested(scene):
    s = Store(":memory:", StoreConfig(min_photos_to_build=4, batch_incremental_max=2))
    s.add_photos(_items(scene, range(4)))
    stop = threading.Event()
    errors: list[BaseException] = []
    seen: list[int] = []

    def reader() -> None:
        try:
            while not stop.is_set():
                v = s.snapshot()
                a = _answers(v, scene)
                # self-consistent: a second read of the same view gives the same answers, and
                # every worded feature's word is ranked in that view and found by its index
                assert _same(_answers(v, scene), a)
                ranked = set(a["ranks"][0].tolist())
                for p, w in a["words"].items():
                    ws = w[w >= 0]
                    assert set(ws.tolist()) <= ranked, p
                t = v.state.table
                assert np.all(np.diff(t.sw_words) >= 0)
                assert np.array_equal(t.word[t.sw_rows], t.sw_words)
                seen.append(len(a["ids"]))
        except BaseException as exc:  # the test reports it below
            errors.append(exc)

    th = threading.Thread(target=reader)
    th.start()
    try:
        s.add_photo(scene.ids[4], scene.features[4], K=scene.cameras[4].K)
        s.add_photos(_items(scene, range(5, 7)))
        s.add_photos(_items(scene, range(7, 12)))  # a burst, then the policy rebuilds
        s.add_photos(_items(scene, range(12, 16)), rebuild=False)
        s.rebuild()
    finally:
        stop.set()
        th.join(60)
    assert not errors, errors[0]
    assert seen and seen == sorted(seen)  # the reader only ever saw the store grow
    assert len(s) == 16 and s.unsettled() == 0
    s.close()
