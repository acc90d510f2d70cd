"""The Store against synthetic ground truth: words are scene points, ranks follow the scene's
x/y order, queries, idempotent ingest, bad input, reopen, order independence."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from simulations.store_synth import make_scene
from sofa_store import Features, Store, StoreConfig
from sofa_store.kendall import discordant_share


@pytest.fixture(scope="module")
def scene():
    return make_scene(n_photos=14, n_points=1500, seed=3)


@pytest.fixture(scope="module")
def built(scene):
    s = Store(":memory:", StoreConfig(min_photos_to_build=10**6))
    for pid, f in zip(scene.ids, scene.features, strict=True):
        assert s.add_photo(pid, f, K=scene.cameras[0].K) is True
    s.rebuild()
    return s


def _point_of_word(scene, store):
    """word id -> list of ground-truth points of its observations."""
    out: dict[int, list[int]] = {}
    for i, pid in enumerate(scene.ids):
        w = store.words_of(pid)
        for j in np.flatnonzero(w >= 0):
            out.setdefault(int(w[j]), []).append(int(scene.point_of[i][j]))
    return out


def test_words_are_scene_points(scene, built):
    pw = _point_of_word(scene, built)
    assert len(pw) > 500
    pure = [len(set(v)) == 1 and v[0] >= 0 for v in pw.values()]
    assert np.mean(pure) > 0.97
    assert all(len(v) >= 2 for v in pw.values())  # multi-view only


def test_at_most_one_feature_per_photo_per_word(scene, built):
    for pid in scene.ids:
        w = built.words_of(pid)
        w = w[w >= 0]
        assert len(w) == len(np.unique(w))


def test_ranks_follow_true_order(scene, built):
    words, rx, ry = built.ranks()
    assert len(words) == built.stats()["multi_view_words"]
    assert rx.min() == 0.0 and rx.max() == 1.0
    pw = _point_of_word(scene, built)
    P = np.array([scene.points[max(pw[int(w)][0], 0)] for w in words])
    # true order: projection onto a reference camera looking at the facade (x right, y down)
    ref = dataclasses.replace(scene.cameras[0], R=np.eye(3), t=np.array([0.0, 0.0, 0.0]))
    px, _ = ref.project(P)
    assert discordant_share(rx, px[:, 0]) < 0.05
    assert discordant_share(ry, px[:, 1]) < 0.08
    kx, ky = built.kendall()
    assert kx < 0.05 and ky < 0.05


def test_rank_of_and_unranked(built):
    words, rx, ry = built.ranks()
    qx, qy = built.rank_of(np.r_[words[:5], -1, 10**12])
    np.testing.assert_array_equal(qx[:5], rx[:5])
    np.testing.assert_array_equal(qy[:5], ry[:5])
    assert np.isnan(qx[5:]).all() and np.isnan(qy[5:]).all()


def test_intervals_and_overlap(scene, built):
    # the photos whose cameras look at the same part of the facade overlap most
    pid = scene.ids[0]
    iv = built.interval(pid)
    assert 0 <= iv[0] < iv[1] <= 1 and 0 <= iv[2] < iv[3] <= 1
    ov = built.overlapping(iv)
    assert ov[0][0] == pid and ov[0][1] == pytest.approx(1.0)
    shares = [s for _, s in ov]
    assert shares == sorted(shares, reverse=True)
    # overlap share tracks the true share of shared scene points
    truth = []
    mine = set(scene.point_of[0][scene.point_of[0] >= 0])
    for other, _ in ov[1:]:
        j = scene.ids.index(other)
        theirs = set(scene.point_of[j][scene.point_of[j] >= 0])
        truth.append(len(mine & theirs) / len(mine))
    assert np.corrcoef([s for _, s in ov[1:]], truth)[0, 1] > 0.5
    # a new view's words give nearly the same interval as the photo itself (not exactly: the
    # stored photo keeps only the words the weak-link cut left it, a new view sees every ranked
    # word, also those at the photo's edges that it shares with few photos)
    q = built.quantize(scene.features[0])
    iq = built.interval_of_words(q[q >= 0])
    assert np.allclose(iq, iv, atol=0.1)


def test_queries_agree(scene, built):
    a, b = scene.ids[0], scene.ids[1]
    ia, ib = built.correspondences(a, b)
    wa, wb = built.words_of(a), built.words_of(b)
    np.testing.assert_array_equal(wa[ia], wb[ib])
    assert len(ia) == len(np.intersect1d(wa[wa >= 0], wb[wb >= 0]))
    # correspondences are the same 3D point
    assert np.mean(scene.point_of[0][ia] == scene.point_of[1][ib]) > 0.97
    w = int(wa[ia[0]])
    obs = built.photos_with_word(w)
    assert (a, int(ia[0])) in [(p, i) for p, i, _ in obs]
    for p, i, xy in obs:
        np.testing.assert_allclose(xy, built.features(p).keypoints[i], atol=1e-3)
    xy = built.features(a).keypoints[ia[0]]
    near = built.words_near(a, xy, k=3)
    assert near[0] == w and len(near) == 3


def test_quantize_new_view_matches_its_photo(scene, built):
    q = built.quantize(scene.features[2])
    w = built.words_of(scene.ids[2])
    has = w >= 0
    assert np.mean(q[has] == w[has]) > 0.9


def test_idempotent_and_conflicting_ingest(scene, built):
    before = built.stats()
    assert built.add_photo(scene.ids[0], scene.features[0], K=scene.cameras[0].K) is False
    assert built.stats() == before
    f = scene.features[0]
    other = Features(f.keypoints + 1.0, f.descriptors, f.scales, f.angles, f.width, f.height)
    with pytest.raises(ValueError, match="different content"):
        built.add_photo(scene.ids[0], other)
    assert built.stats() == before


def test_bad_input_leaves_store_unchanged(scene, tmp_path):
    db = tmp_path / "s.db"
    s = Store(db)
    s.add_photo(scene.ids[0], scene.features[0])
    s.add_photo(scene.ids[1], scene.features[1])
    before = (s.stats(), s.photo_ids())
    f = scene.features[2]
    empty = Features(
        np.zeros((0, 2), np.float32),
        np.zeros((0, 128), np.uint8),
        np.zeros(0, np.float32),
        np.zeros(0, np.float32),
        640,
        480,
    )
    with pytest.raises(ValueError, match="no features"):
        s.add_photo("empty", empty)
    with pytest.raises(ValueError, match="K must be"):
        s.add_photo("badK", f, K=np.eye(2))
    broken = Features(f.keypoints, f.descriptors, f.scales, f.angles, f.width, f.height)
    object.__setattr__(broken, "descriptors", f.descriptors[:-1])  # arrays no longer match
    with pytest.raises(ValueError, match="mismatched"):
        s.add_photo("broken", broken)
    with pytest.raises(ValueError):
        Features(f.keypoints, f.descriptors[:-1], f.scales, f.angles, f.width, f.height)
    assert (s.stats(), s.photo_ids()) == before
    s.close()
    s2 = Store(db)
    assert s2.photo_ids() == before[1]
    assert s2.integrity_check() == "ok"
    s2.close()


def test_reopen_and_carry_on(scene, tmp_path):
    db = tmp_path / "s.db"
    s = Store(db, StoreConfig(min_photos_to_build=4, auto_rebuild=False))
    for pid, f in zip(scene.ids[:6], scene.features[:6], strict=True):
        s.add_photo(pid, f)
    words_before = {p: s.words_of(p) for p in s.photo_ids()}
    ranks_before = s.ranks()
    s.close()
    s = Store(db, StoreConfig(min_photos_to_build=4, auto_rebuild=False))
    assert s.photo_ids() == scene.ids[:6]
    for p, w in words_before.items():
        np.testing.assert_array_equal(s.words_of(p), w)
    for a, b in zip(s.ranks(), ranks_before, strict=True):
        np.testing.assert_array_equal(a, b)
    assert s.add_photo(scene.ids[6], scene.features[6]) is True
    assert (s.words_of(scene.ids[6]) >= 0).sum() > 50
    s.close()
    s = Store(db)
    assert len(s.photo_ids()) == 7 and s.integrity_check() == "ok"
    s.close()


def _feature_ranks(store, ids):
    """(photo, feature) -> (rx, ry) of its word, for every worded feature."""
    out = {}
    for pid in ids:
        w = store.words_of(pid)
        j = np.flatnonzero(w >= 0)
        rx, ry = store.rank_of(w[j])
        out.update({(pid, int(a)): (x, y) for a, x, y in zip(j, rx, ry, strict=True)})
    return out


def test_incremental_add_is_close_to_rebuild(scene):
    s = Store(":memory:", StoreConfig(min_photos_to_build=8, auto_rebuild=False))
    for pid, f in zip(scene.ids, scene.features, strict=True):
        s.add_photo(pid, f)
    inc = _feature_ranks(s, scene.ids)
    s.rebuild()
    full = _feature_ranks(s, scene.ids)
    common = sorted(set(inc) & set(full))
    # a tree trained on 8 photos words fewer features of later photos (hence the rebuild policy)
    assert len(common) > 0.3 * len(full)
    a = np.array([inc[k] for k in common])
    b = np.array([full[k] for k in common])
    # incremental ranks (tree built on 8 photos, 6 added with warm start) agree with a full
    # rebuild; stated tolerance: < 5% discordant pairs and a median rank difference < 0.08 (the
    # normalised ranks also move because the rebuilt store ranks more words)
    for ax in (0, 1):
        assert discordant_share(a[:, ax], b[:, ax]) < 0.05
        assert np.median(np.abs(a[:, ax] - b[:, ax])) < 0.08


@pytest.mark.slow
def test_order_independence():
    """The same 50 photos in three orders: identical words and ranks after rebuild(); the
    incremental state (auto-built and auto-rebuilt while ingesting) within tolerance of it."""
    sc = make_scene(n_photos=50, n_points=2500, facade=80.0, max_features=300, seed=11)
    orders = [np.arange(50), np.arange(50)[::-1], np.random.default_rng(0).permutation(50)]
    stores = []
    for order in orders:
        s = Store(":memory:")
        for i in order:
            s.add_photo(sc.ids[i], sc.features[i])
        stores.append((s, _feature_ranks(s, sc.ids)))
    full = []
    for s, _ in stores:
        s.rebuild()
        full.append(({p: s.words_of(p) for p in sc.ids}, s.ranks()))
    for words, ranks in full[1:]:
        for p in sc.ids:
            np.testing.assert_array_equal(words[p], full[0][0][p])
        for a, b in zip(ranks, full[0][1], strict=True):
            np.testing.assert_array_equal(a, b)
    ref = _feature_ranks(stores[0][0], sc.ids)
    for _, inc in stores:
        common = sorted(set(inc) & set(ref))
        # photos after the last automatic rebuild word fewer features (their tree is older)
        assert len(common) > 0.3 * len(ref)
        a = np.array([inc[k] for k in common])
        b = np.array([ref[k] for k in common])
        for ax in (0, 1):
            assert discordant_share(a[:, ax], b[:, ax]) < 0.05
            assert np.median(np.abs(a[:, ax] - b[:, ax])) < 0.08


def test_threads_share_a_file_store(scene, tmp_path):
    """Network callbacks ingest from other threads: the store serialises them."""
    import threading

    s = Store(tmp_path / "t.db", StoreConfig(min_photos_to_build=4))
    errors: list[BaseException] = []

    def ingest(i: int) -> None:
        try:
            s.add_photo(scene.ids[i], scene.features[i])
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=ingest, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert s.photo_ids() == sorted(scene.ids[:8])
    assert s.stats()["multi_view_words"] > 100
    s.close()


def test_markov_aggregator_in_the_store():
    """The paper's chain as the store's aggregator on a small scene: same kind of answer."""
    sc = make_scene(n_photos=6, n_points=600, facade=30.0, max_features=150, seed=4)
    s = Store(":memory:", StoreConfig(aggregator="markov", markov_time_limit_s=30.0, min_photos_to_build=10**6))
    for pid, f in zip(sc.ids, sc.features, strict=True):
        s.add_photo(pid, f)
    s.rebuild()
    words, rx, ry = s.ranks()
    assert len(words) > 20
    np.testing.assert_allclose(np.sort(rx), np.linspace(0, 1, len(words)))
    if s.markov_finished:
        kx, ky = s.kendall()
        assert kx < 0.15 and ky < 0.15
    with pytest.raises(ValueError, match="aggregator"):
        Store(":memory:", StoreConfig(aggregator="nope"))
