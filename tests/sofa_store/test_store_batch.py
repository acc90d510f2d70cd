"""Batch ingest (Store.add_photos) and rebuilds prepared off the store (prepare/install_rebuild),
against a synthetic scene with known 3D points: a burst ingested in one transaction is stored,
quantised and ranked; batches in any order and split give the same store as photo-by-photo
ingest after a rebuild; a rebuild prepared while more photos arrive is installed and the late
photos get words from the new dictionary; all or nothing on bad input; reopen carries on."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from simulations.store_synth import make_scene
from sofa_store import Features, Store, StoreConfig
from sofa_store.kendall import discordant_share


@pytest.fixture(scope="module")
def scene():
    return make_scene(n_photos=24, n_points=1800, facade=60.0, max_features=300, seed=5)


def _items(scene, idx):
    return [(scene.ids[i], scene.features[i], scene.cameras[i].K, {"i": int(i)}) for i in idx]


def _true_x(scene, store):
    """(ranks_x, true facade x) of every ranked word (true x: mean over its observations)."""
    words, rx, _ = store.ranks()
    acc = np.zeros(len(words))
    cnt = np.zeros(len(words))
    for i, pid in enumerate(scene.ids):
        if pid not in store:
            continue
        w = store.words_of(pid)
        j = np.flatnonzero(w >= 0)
        pt = scene.point_of[i][j]
        good = pt >= 0
        k = np.searchsorted(words, w[j][good])
        np.add.at(acc, k, scene.points[pt[good], 0])
        np.add.at(cnt, k, 1)
    m = cnt > 0
    return rx[m], acc[m] / cnt[m]


def test_burst_is_stored_quantised_and_ranked_in_one_call(scene, tmp_path):
    s = Store(tmp_path / "b.db")
    assert s.add_photos(_items(scene, range(4)), rebuild=False) == [True] * 4  # first tree built here
    assert s.tree is not None and s.generation == 1
    res = s.add_photos(_items(scene, range(4, 24)), rebuild=False)  # a burst: one transaction
    assert res == [True] * 20
    assert s.photo_ids() == sorted(scene.ids)
    assert s.generation == 1  # no rebuild inside: the caller schedules it
    assert s.rebuild_due() and s.unsettled() == 20
    # every photo of the burst has words in the current dictionary and those words are ranked
    # (a tree trained on 4 photos covers far-away parts of the facade badly: the rebuild fixes that)
    worded = [int((s.words_of(p) >= 0).sum()) for p in scene.ids[4:]]
    assert min(worded) > 0 and np.median(worded) > 20, worded
    rx, tx = _true_x(scene, s)
    assert len(rx) > 200 and discordant_share(rx, tx) < 0.15
    # repeated: nothing changes
    fp = s.fingerprint()
    assert s.add_photos(_items(scene, [3, 7, 7])) == [False, False, False]
    assert s.fingerprint() == fp
    s.close()
    # reopen: the burst is there, with the same words and ranks
    s2 = Store(tmp_path / "b.db")
    assert s2.photo_ids() == sorted(scene.ids) and s2.fingerprint() == fp
    assert s2.photo_meta(scene.ids[9]) == {"i": 9}
    s2.rebuild()
    assert s2.unsettled() == 0 and not s2.rebuild_due()
    rx, tx = _true_x(scene, s2)
    assert discordant_share(rx, tx) < 0.05
    s2.close()


def test_batches_in_any_order_equal_photo_by_photo_after_rebuild(scene):
    one = Store(":memory:")
    for it in _items(scene, range(24)):
        one.add_photo(it[0], it[1], K=it[2], meta=it[3])
    one.rebuild()
    order = np.random.default_rng(1).permutation(24)
    two = Store(":memory:")
    for chunk in (order[:3], order[3:5], order[5:17], order[17:]):
        two.add_photos(_items(scene, chunk), rebuild=False)
    two.rebuild()
    assert one.fingerprint() == two.fingerprint()
    for p in scene.ids:
        np.testing.assert_array_equal(one.words_of(p), two.words_of(p))


def test_background_rebuild_with_photos_arriving_meanwhile(scene, tmp_path):
    s = Store(tmp_path / "r.db")
    s.add_photos(_items(scene, range(12)), rebuild=False)
    rb = s.prepare_rebuild()  # (another thread in a peer) the store is not held while this runs
    s.add_photos(_items(scene, range(12, 24)), rebuild=False)  # late photos, old dictionary
    gen = s.generation
    assert s.install_rebuild(rb) is True
    assert s.generation == gen + 1
    assert s.unsettled() == 12  # the late photos came after the rebuild's photo set
    late = [int((s.words_of(p) >= 0).sum()) for p in scene.ids[12:]]
    assert min(late) > 0 and np.median(late) > 20, late
    for p in scene.ids[12:]:  # their words come from the NEW dictionary
        w = s.words_of(p)
        leaf, _ = s.tree.quantize(s.features(p).descriptors)
        assert np.all(w[w >= 0] == leaf[w >= 0])
    assert s.install_rebuild(rb) is False  # stale: the store has moved on
    # a settle rebuild gives exactly the from-scratch store, also after reopening
    s.install_rebuild(s.prepare_rebuild())
    assert s.unsettled() == 0
    ref = Store(":memory:")
    ref.add_photos(_items(scene, range(23, -1, -1)))
    ref.rebuild()
    assert s.fingerprint() == ref.fingerprint()
    fp = s.fingerprint()
    s.close()
    s3 = Store(tmp_path / "r.db")
    assert s3.fingerprint() == fp and s3.integrity_check() == "ok"
    s3.close()


def test_bad_item_stores_nothing_of_the_batch(scene, tmp_path):
    s = Store(tmp_path / "x.db")
    s.add_photos(_items(scene, range(6)))
    fp, ids = s.fingerprint(), s.photo_ids()
    f = scene.features[7]
    bad_shapes = Features(f.keypoints, f.descriptors, f.scales, f.angles, f.width, f.height)
    object.__setattr__(bad_shapes, "keypoints", f.keypoints[:-1])  # mutated after construction
    other = scene.features[8]
    cases = [
        _items(scene, [6]) + [("p_bad", bad_shapes, None, None)],
        _items(scene, [6]) + [(scene.ids[2], other, None, None)],  # same id, other content
        _items(scene, [6]) + [("p_meta", f, None, {"x": object()})],
        _items(scene, [6]) + [("p_none", "not features", None, None)],
    ]
    for batch in cases:
        with pytest.raises(ValueError):
            s.add_photos(batch)
        assert s.photo_ids() == ids and s.fingerprint() == fp
    with pytest.raises(ValueError, match="photo_id, features"):
        s.add_photos([("only-an-id",)])
    s.close()
    s2 = Store(tmp_path / "x.db")
    assert s2.photo_ids() == ids
    s2.close()


def test_large_batch_config_uses_incremental_path(scene):
    """batch_incremental_max >= the batch size: photo by photo (with the geometric check)."""
    cfg = dataclasses.replace(StoreConfig(), batch_incremental_max=100)
    a = Store(":memory:", cfg)
    a.add_photos(_items(scene, range(4)), rebuild=False)
    a.add_photos(_items(scene, range(4, 24)), rebuild=False)
    b = Store(":memory:")
    b.add_photos(_items(scene, range(4)), rebuild=False)
    for it in _items(scene, range(4, 24)):
        b.add_photos([it], rebuild=False)
    assert a.fingerprint() == b.fingerprint()


CHILD = """
import sys
from simulations.store_synth import make_scene
from sofa_store import Store
sc = make_scene(n_photos=18, n_points=1800, facade=60.0, max_features=300, seed=5)
s = Store(sys.argv[1])
print("ready", flush=True)
items = [(pid, f, None, {"n": len(f)}) for pid, f in zip(sc.ids, sc.features)]
for k in range(0, 18, 3):
    s.add_photos(items[k : k + 3], rebuild=False)
    if k % 6 == 3:
        s.install_rebuild(s.prepare_rebuild())
    print(" ".join(p for p, _, _, _ in items[k : k + 3]), flush=True)
print("end", flush=True)
"""


@pytest.mark.slow
@pytest.mark.parametrize("kill_after", [1, 4])
def test_sigkill_mid_batch_leaves_whole_batches(tmp_path, kill_after):
    """A process killed in the middle of batches and rebuilds: the file is sound, holds every batch
    whose add_photos returned and each other batch whole or not at all; it carries on."""
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    db = tmp_path / "crash.db"
    env = {"PYTHONPATH": str(root), "OPENBLAS_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    p = subprocess.Popen([sys.executable, "-c", CHILD, str(db)], stdout=subprocess.PIPE, text=True, env=env, cwd=root)
    done: list[str] = []
    try:
        assert p.stdout.readline().strip() == "ready"
        for _ in range(kill_after):
            line = p.stdout.readline().strip()
            assert line and line != "end", "child ended before the kill point"
            done += line.split()
        time.sleep(0.05)  # inside the next batch or rebuild
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == -signal.SIGKILL
    sc = make_scene(n_photos=18, n_points=1800, facade=60.0, max_features=300, seed=5)
    s = Store(db)
    assert s.integrity_check() == "ok"
    ids = s.photo_ids()
    assert set(done) <= set(ids)
    assert len(ids) % 3 == 0 and ids == sc.ids[: len(ids)]  # whole batches, in order
    for i, pid in enumerate(ids):
        np.testing.assert_array_equal(s.features(pid).descriptors, sc.features[i].descriptors)
        assert s.photo_meta(pid) == {"n": len(sc.features[i])}
    # it carries on: the next batch, then a rebuild equal to a fresh store of the same photos
    n = len(ids)
    nxt = [(sc.ids[i], sc.features[i], None, {"n": len(sc.features[i])}) for i in range(n, min(n + 3, 18))]
    assert s.add_photos(nxt, rebuild=False) == [True] * len(nxt)
    s.rebuild()
    ref = Store(":memory:")
    ref.add_photos([(sc.ids[i], sc.features[i]) for i in range(n + len(nxt))])
    ref.rebuild()
    assert s.fingerprint() == ref.fingerprint()
    s.close()
