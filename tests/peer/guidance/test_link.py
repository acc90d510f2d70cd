"""Linking a view to store photos (peer/guidance/link.py): coarse vocabulary-node matching against
exact matching and the herz-jesus ground-truth cameras."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from peer.config import GuidanceConfig
from peer.geometry.camera import Camera, fundamental_from_cameras
from peer.geometry.fundamental import epipolar_distance, two_view
from peer.guidance.link import CoarseNodes, IndexedFeatures, index_features, link_view, match_pair
from sofa_store.vocabulary import build_tree


def test_coarse_nodes_are_the_nearest_valid_centres_in_order():
    rng = np.random.default_rng(0)
    X = rng.integers(0, 255, (400, 128)).astype(np.uint8)
    tree, _, _ = build_tree(X, t_k=0.9, depth=2, seed=0)
    nodes = CoarseNodes.from_tree(tree)
    got = nodes.assign(X, 3)
    C = tree.centroids[0].astype(np.float64)
    d = ((X[:, None, :].astype(np.float64) - C[None]) ** 2).sum(-1)
    d[:, ~tree.valid[0]] = np.inf
    assert np.array_equal(got, np.argsort(d, axis=1, kind="stable")[:, :3])
    assert np.array_equal(nodes.assign(X, 1)[:, 0], got[:, 0])
    assert CoarseNodes.from_tree(None) is None


@pytest.fixture(scope="module")
def pair(shared_data):
    from peer.features import extract_features, read_image

    hj = shared_data / "herz-jesus-p25"
    cams = {k: Camera.from_json(v) for k, v in json.loads((hj / "cameras.json").read_text())["cameras"].items()}
    full = read_image(hj / "images" / "0004.jpg")
    fv = extract_features(full[308:1028, 0:1280])  # a 1280x720 view
    fp = extract_features(read_image(hj / "images" / "0005.jpg"))
    fq = extract_features(read_image(hj / "images" / "0006.jpg"))
    tree, _, _ = build_tree(np.vstack([fp.descriptors, fq.descriptors]), seed=0)  # a store's tree
    F_true = fundamental_from_cameras(cams["0005.jpg"], cams["0004.jpg"].cropped(0, 308, 1280, 720))
    return fp, fv, CoarseNodes.from_tree(tree), F_true


@pytest.mark.realdata
def test_coarse_matching_keeps_the_geometry_of_exact_matching(pair):
    fp, fv, nodes, F_true = pair
    cfg = GuidanceConfig()
    exact = two_view(fp.keypoints, fp.descriptors_float(), fv.keypoints, fv.descriptors_float(),
                     ratio=cfg.ratio, threshold_px=cfg.f_threshold_px, min_inliers=cfg.min_f_inliers, seed=cfg.seed)
    photo = index_features(fp, nodes)
    coarse = match_pair(photo, fv, cfg)
    assert exact is not None and coarse is not None and exact.n_inliers > 200
    assert coarse.n_inliers >= 0.85 * exact.n_inliers
    # the inliers are true correspondences, as with exact matching
    assert np.median(epipolar_distance(F_true, coarse.pts_a, coarse.pts_b)) < 1.0
    assert np.percentile(epipolar_distance(F_true, coarse.pts_a, coarse.pts_b), 90) < 3.0
    # switched off, or without a quantiser: exactly the exact matching
    off = match_pair(photo, fv, dataclasses.replace(cfg, coarse_match=False))
    plain = match_pair(fp, fv, cfg)
    for tv in (off, plain):
        assert np.array_equal(tv.idx_a, exact.idx_a) and np.array_equal(tv.idx_b, exact.idx_b)
    # link_view takes the same path for each photo
    links = link_view(fv, {"p": photo}, ["p"], cfg)
    assert np.array_equal(links["p"].idx_a, coarse.idx_a)


@pytest.mark.realdata
def test_indexed_features_are_the_same_features_with_caches(pair):
    fp, _, nodes, _ = pair
    g = index_features(fp, nodes)
    assert isinstance(g, IndexedFeatures) and len(g) == len(fp) and g.width == fp.width
    assert np.array_equal(g.descriptors_float(), fp.descriptors_float())
    assert g.descriptors_float() is g.descriptors_float()  # computed once
    with pytest.raises(ValueError):
        g.descriptors_float()[0, 0] = 1.0  # shared: read-only
    assert np.array_equal(g.nodes(3), nodes.assign(fp.descriptors, 3))
    assert index_features(g, nodes) is g
    assert index_features(fp, None).nodes(1) is None


@pytest.mark.realdata
def test_planner_word_overlap_and_pairs_are_the_set_definitions(shared_data):
    """StepPlanner.overlap_order / word_pairs (indexed once per session) against plain set operations."""
    from peer.features import extract_features, read_image
    from peer.guidance.planner import StepPlanner
    from sofa_store import Store, StoreConfig

    img = shared_data / "herz-jesus-p25" / "images"
    names = ("0008.jpg", "0009.jpg", "0010.jpg", "0012.jpg")
    store = Store(":memory:", StoreConfig(min_photos_to_build=len(names)))
    for n in names:
        store.add_photo(n, extract_features(read_image(img / n)))
    planner = StepPlanner(store, {}, None)
    full = read_image(img / "0011.jpg")
    for x, y in ((256, 304), (0, 0)):
        vw = planner._quantize(extract_features(full[y:y + 720, x:x + 1280]))
        assert (vw >= 0).sum() > 10
        vw = np.r_[vw, vw[vw >= 0][:5]]  # a word twice in the view: its first feature counts
        u = np.unique(vw[vw >= 0])
        want = sorted(((p, int(np.isin(store.words_of(p), u).sum())) for p in names), key=lambda t: (-t[1], t[0]))
        assert planner.overlap_order(vw) == want and want[0][1] > 0
        for p in names:
            pw = store.words_of(p)
            vp, vv = np.flatnonzero(pw >= 0), np.flatnonzero(vw >= 0)
            _, ip, iv = np.intersect1d(pw[vp], vw[vv], return_indices=True)
            got = planner.word_pairs(p, vw)
            assert np.array_equal(got[0], vp[ip]) and np.array_equal(got[1], vv[iv])
    store.close()
