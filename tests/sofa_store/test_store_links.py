"""Weak links and bridges (sofa_store.words.supported_mask, sofa_store.bridge) on ground truth.

A synthetic facade: a main crowd looks at its middle and right, a small group of photos looks at
its far left end from a different side (descriptors of the same points differ by a shared offset,
so the dictionary hardly links the group to the main crowd), and a poster hanging at both ends
(the same texture at the far left and the far right) gives the group a few look-alike words with
the main crowd's right end. Without cutting the weak links the group's ranks follow the poster to
the right; with the cut and the bridges they sit at the left, where the group looks.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from peer.geometry.camera import Camera
from sofa_store import Features, Store, StoreConfig
from sofa_store.bridge import components, mutual_ratio_matches
from sofa_store.kendall import discordant_share
from sofa_store.words import supported_mask

W, H = 1280, 720


def _look_at(c: np.ndarray, target: np.ndarray) -> np.ndarray:
    z = target - c
    z = z / np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def _unit_u8(v: np.ndarray) -> np.ndarray:
    v = np.maximum(v, 0.0)
    v = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    return np.clip(np.rint(v * 510.0), 0, 255).astype(np.uint8)


def _scene(seed: int = 0):
    """Photos (id, Features, K), the true x of each feature's point (NaN = distractor) and the ids
    of the side group."""
    rng = np.random.default_rng(seed)
    n_pts = 2500
    pts = np.c_[rng.uniform(-30, 30, n_pts), rng.uniform(-6, 6, n_pts), 20 + rng.uniform(-1, 1, n_pts)]
    base = rng.standard_normal((n_pts, 128)) ** 2
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    side_offset = rng.standard_normal((n_pts, 128)) ** 2
    side_offset *= 0.4 / np.linalg.norm(side_offset, axis=1, keepdims=True)
    # the poster: 8 points at the far right, repeated (same texture) at the far left
    poster = np.flatnonzero((pts[:, 0] > 24) & (np.abs(pts[:, 1]) < 3))[:8]
    copy = pts[poster] - np.array([50.0, 0.0, 0.0])
    f = 0.9 * W
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    shots = [(x, tx, False) for x, tx in zip(np.linspace(-4, 24, 12), np.linspace(-2, 26, 12), strict=True)]
    shots.append((-10.0, -14.0, False))  # the main crowd's leftmost look, overlapping the side group's view
    shots += [(-16.0, -22.0, True), (-17.0, -24.0, True), (-18.0, -25.0, True)]
    photos, truth, side = [], [], []
    for i, (cx, tx, is_side) in enumerate(shots):
        c = np.array([cx, rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5)])
        R = _look_at(c, np.array([tx, 0.0, 20.0]))
        cam = Camera(K, R, -R @ c, W, H)
        allp = np.r_[pts, copy]
        px, depth = cam.project(allp)
        vis = np.flatnonzero((depth > 0) & (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H))
        src = np.where(vis < n_pts, vis, poster[np.clip(vis - n_pts, 0, len(poster) - 1)])
        # seen from the side, a point looks different (offset); the poster is flat and looks the same
        off = side_offset[src] * ((vis < n_pts)[:, None] if is_side else 0.0)
        d = base[src] + off + rng.normal(0, 0.012, (len(vis), 128))
        kp = px[vis] + rng.normal(0, 0.4, (len(vis), 2))
        n_fake = len(vis) // 4
        kp = np.r_[kp, np.c_[rng.uniform(0, W, n_fake), rng.uniform(0, H, n_fake)]]
        desc = _unit_u8(np.r_[d, rng.standard_normal((n_fake, 128)) ** 2])
        tx_true = np.r_[allp[vis, 0], np.full(n_fake, np.nan)]
        order = rng.permutation(len(kp))
        n = len(kp)
        feat = Features(
            np.clip(kp[order], 0, [W - 1, H - 1]).astype(np.float32),
            desc[order],
            np.full(n, 4.0, np.float32),
            np.zeros(n, np.float32),
            W,
            H,
        )
        pid = f"s{i:03d}"
        photos.append((pid, feat, K))
        truth.append(tx_true[order])
        if is_side:
            side.append(pid)
    return photos, truth, side


def _build(photos, cfg: StoreConfig) -> Store:
    s = Store(":memory:", replace(cfg, min_photos_to_build=10**9, auto_rebuild=False))
    s.add_photos([(p, f, K, None) for p, f, K in photos])
    s.rebuild()
    return s


def _side_median_rank(store: Store, side: list[str]) -> float:
    ws = np.concatenate([store.words_of(p) for p in side])
    rx, _ = store.rank_of(ws[ws >= 0])
    return float(np.nanmedian(rx))


def _truth(store: Store, photos, truth) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ranked words with a true point, their x ranks, their true x as normalised ranks)."""
    words, rx, _ = store.ranks()
    acc, cnt = np.zeros(len(words)), np.zeros(len(words))
    for (pid, _, _), t in zip(photos, truth, strict=True):
        w = store.words_of(pid)
        j = np.flatnonzero(w >= 0)
        k = np.searchsorted(words, w[j])
        ok = np.isfinite(t[j])
        np.add.at(acc, k[ok], t[j][ok])
        np.add.at(cnt, k[ok], 1)
    m = cnt > 0
    tx = acc[m] / cnt[m]
    tr = np.empty(len(tx))
    tr[np.argsort(tx, kind="stable")] = np.arange(len(tx)) / max(1, len(tx) - 1)
    return words[m], rx[m], tr


def _side_error(store: Store, photos, truth, side: list[str]) -> float:
    """|median x rank - median true rank| of the side group's words."""
    words, rx, tr = _truth(store, photos, truth)
    ws = np.concatenate([store.words_of(p) for p in side])
    sel = np.isin(words, ws[ws >= 0])
    return abs(float(np.median(rx[sel])) - float(np.median(tr[sel])))


def test_side_group_ranked_where_it_looks():
    photos, truth, side = _scene()
    old = _build(photos, replace(StoreConfig(), link_min_shared=0, bridge=False))
    new = _build(photos, StoreConfig())
    # the failure this guards against: the poster pulls the side group towards the right end
    assert _side_error(old, photos, truth, side) > 0.3
    assert _side_error(new, photos, truth, side) < 0.1
    k_old = discordant_share(*_truth(old, photos, truth)[1:])
    k_new = discordant_share(*_truth(new, photos, truth)[1:])
    assert k_new < 0.05 < k_old
    # every side photo keeps ranked words (the bridges link it); bridge words are no tree leaves,
    # so a new view never quantises into one
    base = new.bridge_word_base()
    assert base == old.bridge_word_base() > 0
    assert (new.ranks()[0] >= base).any() and not (old.ranks()[0] >= base).any()
    for pid in side:
        assert (new.words_of(pid) >= 0).sum() >= 20
    assert new.quantize(photos[-1][1]).max() < base


def test_bridged_rebuild_is_deterministic_and_persists(tmp_path):
    photos, _, side = _scene(seed=1)
    a = _build(photos, StoreConfig())
    b = _build(list(reversed(photos)), StoreConfig())
    assert a.fingerprint() == b.fingerprint()
    p = tmp_path / "s.sqlite"
    s = Store(str(p), replace(StoreConfig(), min_photos_to_build=10**9, auto_rebuild=False))
    s.add_photos([(pid, f, K, None) for pid, f, K in photos])
    s.rebuild()
    fp, med = s.fingerprint(), _side_median_rank(s, side)
    s.close()
    r = Store(str(p))
    assert r.fingerprint() == fp and _side_median_rank(r, side) == med
    r.close()


def test_supported_mask_cuts_weak_pairs_only():
    # photos 0, 1, 2 share 12 words each pair (strong); photo 3 shares 3 words with photo 0 only
    rows = []
    for w in range(12):
        rows += [(0, w), (1, w), (2, w)]
    for w in range(100, 112):
        rows += [(0, w), (1, w)]
    for w in (0, 1, 200):
        rows.append((3, w))
    rows.append((0, 200))
    ph = np.array([r[0] for r in rows])
    wd = np.array([r[1] for r in rows])
    keep = supported_mask(ph, wd, 4, 10)
    # photo 3's three observations go (its only partner shares 3 words); word 200 has no observer left
    assert not keep[ph == 3].any()
    assert not keep[(ph == 0) & (wd == 200)].any()
    assert keep[ph != 3][wd[ph != 3] != 200].all()
    # the same table in another row order gives the same decision
    perm = np.random.default_rng(0).permutation(len(ph))
    assert np.array_equal(supported_mask(ph[perm], wd[perm], 4, 10), keep[perm])
    # the largest strong group keeps a word seen by two separate groups
    ph2 = np.r_[ph, 3, 4, 4]
    wd2 = np.r_[wd, 300, 300, 0]
    lab = components(ph2[supported_mask(ph2, wd2, 5, 10)], wd2[supported_mask(ph2, wd2, 5, 10)], 5, 10)
    assert lab[0] == lab[1] == lab[2] == 0 and lab[3] != 0 and lab[4] != 0


def test_mutual_ratio_matches_on_known_pairs():
    rng = np.random.default_rng(3)
    a = rng.standard_normal((200, 128)) ** 2
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    perm = rng.permutation(200)
    b = a[perm] + rng.normal(0, 0.01, (200, 128))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    ia, ib = mutual_ratio_matches(a.astype(np.float32), b.astype(np.float32), 0.8)
    assert len(ia) == 200 and np.array_equal(perm[ib], ia)


def test_incremental_ingest_after_a_bridged_rebuild():
    photos, truth, side = _scene(seed=2)
    last = photos[5]  # a main-crowd photo, ingested after the rebuild
    rest = [p for p in photos if p[0] != last[0]]
    s = _build(rest, StoreConfig())
    assert (s.ranks()[0] >= s.bridge_word_base()).any()
    assert s.add_photo(last[0], last[1], K=last[2]) is True
    w = s.words_of(last[0])
    rx, _ = s.rank_of(w[w >= 0])
    assert np.isfinite(rx).sum() >= 50
    # its words sit where its neighbours' do (ground truth: the mean true x of its points)
    words, rxa, tr = _truth(s, photos, truth)
    sel = np.isin(words, w[w >= 0])
    assert abs(float(np.median(rxa[sel])) - float(np.median(tr[sel]))) < 0.1
    iv = s.interval(last[0])
    assert np.isfinite(iv).all()
    assert _side_error(s, photos, truth, side) < 0.1


def test_rebuild_on_one_or_several_threads_is_the_same_store(tmp_path):
    """StoreConfig.build_threads: pair fits, bridges and k-means groups on threads give the same
    tree bytes, words and ranks as one thread (SQLite files, a scene that bridges)."""
    photos, _, side = _scene(seed=1)
    out = []
    for threads in (1, 3):
        s = Store(str(tmp_path / f"t{threads}.sqlite"),
                  replace(StoreConfig(), min_photos_to_build=10**9, auto_rebuild=False, build_threads=threads))
        s.add_photos([(pid, f, K, None) for pid, f, K in photos])
        rb = s.prepare_rebuild()
        assert s.install_rebuild(rb)
        out.append((s.fingerprint(), rb.db_state["tree"], {p: s.words_of(p).tolist() for p in s.photo_ids()}))
        assert (s.ranks()[0] >= s.bridge_word_base()).any()  # bridges were found: the threaded path ran
        s.close()
    assert out[0][0] == out[1][0]
    assert out[0][1] == out[1][1]
    assert out[0][2] == out[1][2]
