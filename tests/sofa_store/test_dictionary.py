"""Vocabulary tree and word observations against clustered data with known clusters."""

from __future__ import annotations

import numpy as np

from sofa_store.vocabulary import VocabTree, branching, build_tree
from sofa_store.words import geometric_votes, multi_view_mask, representatives


def _clustered(n_centres=3000, per=3, noise=6.0, seed=0):
    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((n_centres, 128)) ** 2
    centres = centres / np.linalg.norm(centres, axis=1, keepdims=True) * 510
    lab = np.repeat(np.arange(n_centres), per)
    X = np.clip(centres[lab] + rng.normal(0, noise, (len(lab), 128)), 0, 255).astype(np.uint8)
    return X, lab, centres


def test_branching_follows_the_paper():
    # K = k^(1/3), k = t_k * w
    assert branching(95_000, 0.9, 3) == 45
    assert branching(400_000, 0.9, 3) == 72
    assert branching(1000, 0.5, 3) == 8


def _same_and_pure(leaf, lab, n_centres):
    same = np.mean([len(set(leaf[lab == c])) == 1 for c in range(0, n_centres, 7)])
    pure = np.mean([len(set(lab[leaf == w])) == 1 for w in np.unique(leaf)[:500]])
    return same, pure


def test_tree_trades_recall_for_precision_with_t_k():
    X, lab, _ = _clustered(3000, 2)
    tree, leaf, dist = build_tree(X, t_k=0.9, depth=3, seed=0)
    assert tree.K == branching(len(X), 0.9, 3)
    assert leaf.min() >= 0 and leaf.max() < tree.K**3 and tree.valid[-1][leaf].all()
    same9, pure9 = _same_and_pure(leaf, lab, 3000)
    _, leaf3, _ = build_tree(X, t_k=0.3, depth=3, seed=0)
    same3, pure3 = _same_and_pure(leaf3, lab, 3000)
    # t_k = 0.9 (~1.1 features per leaf): leaves are nearly pure, copies often split;
    # a smaller dictionary joins more copies and mixes more points (measured 0.44/0.96 vs 0.78/0.72)
    assert pure9 > 0.9 and same9 > 0.3
    assert same3 > same9 + 0.2 and pure3 < pure9
    # descending the tree reproduces the build assignment, distances included
    q, qd = tree.quantize(X)
    assert np.mean(q == leaf) > 0.99
    np.testing.assert_allclose(qd[q == leaf], dist[q == leaf], rtol=1e-3, atol=1.0)


def test_tree_new_views_land_with_their_point():
    X, lab, centres = _clustered()
    tree, leaf, _ = build_tree(X, seed=0)
    rng = np.random.default_rng(5)
    c = np.arange(0, 3000, 3)
    new = np.clip(centres[c] + rng.normal(0, 6.0, (len(c), 128)), 0, 255).astype(np.uint8)
    q, _ = tree.quantize(new)
    # leaf of the majority of the point's training copies
    hit = [q[i] in set(leaf[lab == cc]) for i, cc in enumerate(c)]
    assert np.mean(hit) > 0.6


def test_tree_is_deterministic_and_round_trips():
    X, _, _ = _clustered(800, 3)
    t1, l1, _ = build_tree(X, seed=3)
    t2, l2, _ = build_tree(X, seed=3)
    np.testing.assert_array_equal(l1, l2)
    t3 = VocabTree.from_bytes(t1.to_bytes())
    np.testing.assert_array_equal(t3.quantize(X)[0], t1.quantize(X)[0])
    assert t3.K == t1.K and t3.n_leaves == t1.n_leaves


def test_representatives_one_per_leaf_nearest_within_radius():
    leaf = np.array([5, 5, 7, 5, 9, 9, -1])
    dist = np.array([4.0, 1.0, 2.0, 1.0, 100.0, 50.0, 0.0])
    rep = representatives(leaf, dist)
    np.testing.assert_array_equal(rep, [-1, 5, 7, -1, -1, 9, -1])  # tie at 1.0: lower index
    rep = representatives(leaf, dist, max_dist2=10.0)
    np.testing.assert_array_equal(rep, [-1, 5, 7, -1, -1, -1, -1])


def test_multi_view_mask():
    photo = np.array([0, 0, 1, 1, 2])
    word = np.array([1, 2, 1, 3, 3])
    ok = np.array([True, True, True, True, False])
    np.testing.assert_array_equal(multi_view_mask(photo, word, ok, 2), [True, False, True, False, False])


def test_geometric_votes_reject_wrong_correspondences():
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-5, 5, (300, 2)), rng.uniform(15, 25, 300)]
    K = np.array([[800, 0, 640], [0, 800, 360], [0, 0, 1.0]])

    def proj(R, t):
        x = (X @ R.T + t) @ K.T
        return x[:, :2] / x[:, 2:]

    a = np.eye(3)
    th = 0.15
    b = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    xa = proj(a, np.zeros(3))
    xb = proj(b, np.array([-2.0, 0.1, 0.3]))
    wrong = rng.random(300) < 0.3
    xb[wrong] = rng.uniform([0, 0], [1280, 720], (int(wrong.sum()), 2))
    photo = np.r_[np.zeros(300, int), np.ones(300, int)]
    word = np.r_[np.arange(300), np.arange(300)]
    inl, outl, fitted = geometric_votes(photo, word, np.r_[xa, xb], 2, min_shared=20)
    assert fitted == 1
    bad = outl > inl
    # the wrong observations of photo 1 (and their partners) are voted out, the right ones kept
    assert np.mean(bad[300:][wrong]) > 0.95
    assert np.mean(~bad[300:][~wrong]) > 0.95


def test_tree_from_bytes_views_its_bytes_and_reads_any_npz():
    """from_bytes shares the bytes' memory (read-only arrays, no second copy of the leaves) and
    still reads a compressed npz (np.load) with the same result."""
    import io

    X, _, _ = _clustered(500, 3, seed=4)
    t, _, _ = build_tree(X, seed=1)
    b = t.to_bytes()
    v = VocabTree.from_bytes(b)
    assert np.shares_memory(v.centroids[-1], np.frombuffer(b, np.uint8))
    assert not v.centroids[-1].flags.writeable
    buf = io.BytesIO()
    np.savez_compressed(buf, **np.load(io.BytesIO(b)))
    c = VocabTree.from_bytes(buf.getvalue())
    for tree in (v, c):
        for a, o in zip(tree.centroids + tree.valid, t.centroids + t.valid, strict=True):
            assert a.dtype == o.dtype
            np.testing.assert_array_equal(a, o)
        np.testing.assert_array_equal(tree.quantize(X)[0], t.quantize(X)[0])


def test_a_built_tree_lives_in_its_own_bytes_a_valid_npz():
    """build_tree writes the centroids into the tree's .npz bytes (no second copy of the leaves at
    to_bytes); the bytes are a stored zip whose CRCs check, np.load reads the same arrays, and a
    tree copied from them gives the same bytes (deterministic layout)."""
    import io
    import zipfile

    X, _, _ = _clustered(400, 3, seed=5)
    t, leaf, _ = build_tree(X, seed=2)
    b = t.to_bytes()
    assert t.to_bytes() is b  # returned as built, not copied
    assert np.shares_memory(t.centroids[-1], np.frombuffer(b, np.uint8))
    assert not t.centroids[-1].flags.writeable
    with zipfile.ZipFile(io.BytesIO(bytes(b))) as zf:
        assert zf.testzip() is None
    z = np.load(io.BytesIO(bytes(b)))
    assert int(z["K"]) == t.K and int(z["depth"]) == t.depth and int(z["n_train"]) == len(X)
    for lev in range(t.depth):
        np.testing.assert_array_equal(z[f"c{lev}"], t.centroids[lev])
        np.testing.assert_array_equal(z[f"v{lev}"], t.valid[lev])
    copy = VocabTree(t.K, t.depth, [np.array(c) for c in t.centroids], [np.array(v) for v in t.valid], t.n_train)
    assert bytes(copy.to_bytes()) == bytes(b)
    np.testing.assert_array_equal(t.quantize(X)[0], leaf)
