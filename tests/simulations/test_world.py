"""Synthetic worlds: deterministic, crowd on one side, wide scenes, photos with ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from peer.cli import main
from simulations.world import SCENES, make_world


@pytest.fixture(scope="module")
def park():
    return make_world("park1", 0)


def test_scene_table_matches_paper():
    assert SCENES == {"urban1": 173, "urban2": 197, "urban3": 235, "park1": 90, "park2": 141, "park3": 206}


def test_unknown_scene_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown scene"):
        make_world("mars1", 0)


def test_crowd_cameras_are_deterministic_and_varied(park):
    cams = park.crowd_cameras()
    assert len(cams) == SCENES["park1"]
    again = park.crowd_cameras(5)
    assert all(np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t) for a, b in zip(cams, again, strict=False))
    hfov = [np.degrees(2 * np.arctan(c.width / 2 / c.K[0, 0])) for c in cams]
    assert min(hfov) >= 50 and max(hfov) <= 70 and len({round(h) for h in hfov}) == 3
    assert all((c.width, c.height) == (1280, 720) for c in cams)
    # crowd on one side: every camera stands in the crowd's area, far in front of the back of the scene
    ys = np.array([c.center[1] for c in cams])
    x0, x1, y0, y1 = park.crowd_area
    assert y0 <= ys.min() and ys.max() <= y1
    assert max(t.p0[1] for t in park.targets) > ys.max() + 20
    # headings vary so much that some pairs need > 100 degrees of rotation
    axes = np.array([c.R[2] for c in cams])
    ang = np.degrees(np.arccos(np.clip(axes @ axes.T, -1, 1)))
    assert ang.max() > 100
    bob = park.bob_cameras(3, seed=1)
    assert len(bob) == 3 and not any(np.allclose(b.center, c.center) for b in bob for c in cams)


def test_render_is_deterministic_and_people_move(park):
    cam = park.crowd_cameras(1)[0]
    a = park.render(cam, index=3)
    b = park.render(cam, index=3)
    assert a.image.shape == (720, 1280, 3) and a.image.dtype == np.uint8
    assert a.image.tobytes() == b.image.tobytes()
    c = park.render(cam, index=4)
    assert (a.surface >= 1_000_000).any()  # people in view
    moved = (a.surface >= 1_000_000) != (c.surface >= 1_000_000)
    assert moved.mean() > 1e-4
    # photometric variation between moments: exposure, white balance, noise (same geometry)
    s0 = park.render(cam, index=3, people=False)
    s1 = park.render(cam, index=5, people=False)
    assert np.array_equal(s0.depth, s1.depth)
    m0, m1 = s0.image.reshape(-1, 3).mean(0), s1.image.reshape(-1, 3).mean(0)
    assert np.abs(m0 - m1).max() > 1.0
    clean = park.render(cam, index=3, people=False, photometric=False).image.astype(float)
    assert np.abs(clean - park.render(cam, index=9, people=False, photometric=False).image).max() == 0
    img1, cam1 = park.photo(1)
    img1b, _ = park.photo(1)
    assert img1.tobytes() == img1b.tobytes()
    assert np.array_equal(cam1.R, park.crowd_cameras()[1].R)


def test_many_pairs_do_not_overlap(park):
    n = 24
    cams = park.crowd_cameras(n)
    ov = [park.overlap(cams[i], cams[j], grid=(16, 9)) for i in range(n) for j in range(i + 1, n)]
    ov = np.array(ov)
    assert (ov < 0.02).mean() > 0.15  # many pairs see disjoint parts (the ground left out)
    assert (ov > 0.3).any()  # and some overlap well


def test_true_order_follows_azimuth(park):
    ref = park.reference_camera()
    X = np.array([[-20.0, 30, 2], [0, 30, 2], [20, 30, 2], [0, 30, 8]])
    rx, ry = park.true_order(X, ref)
    assert rx[0] < rx[1] < rx[2]
    assert ry[3] < ry[1]


def test_cli_render_writes_cameras_json(tmp_path, capsys):
    out = tmp_path / "w"
    assert main(["world", "render", "--scene", "park1", "--photos", "2", "--out", str(out), "--sheet"]) == 0
    meta = json.loads((out / "cameras.json").read_text())
    assert sorted(meta["cameras"]) == ["0000.jpg", "0001.jpg"]
    assert (out / "images" / "0000.jpg").is_file() and (out / "sheet.png").is_file()
    w = make_world("park1", 0)
    cam = meta["cameras"]["0001.jpg"]
    assert np.allclose(cam["K"], w.crowd_cameras()[1].K)
    err = capsys.readouterr().err
    assert "rendered 2/2" in err
    assert main(["world", "render", "--scene", "park1", "--photos", "999", "--out", str(out)]) == 1


def test_look_cases_have_ground_truth(park):
    cases = park.look_cases(3, seed=0, min_angle_deg=40, max_overlap=0.0)
    assert len(cases) == 3
    for c in cases:
        assert c.angle_deg >= 40 and c.overlap == 0.0
        px, z = c.alice.project(c.target[None])
        assert z[0] > 0 and np.allclose(px[0], c.alice.K[:2, 2], atol=1e-6)
        # not in Bob's initial view, or at least far from its centre
        pb, zb = c.bob.project(c.target[None])
        assert zb[0] <= 0 or np.linalg.norm(pb[0] - c.bob.K[:2, 2]) > 300
    again = park.look_cases(3, seed=0, min_angle_deg=40, max_overlap=0.0)
    assert all(np.allclose(a.target, b.target) for a, b in zip(cases, again, strict=True))


@pytest.mark.slow
def test_sift_matches_between_rendered_photos_agree_with_ground_truth_F():
    import cv2

    from peer.geometry.camera import fundamental_from_cameras
    from simulations.match_quality import epipolar_distance, ratio_matches, sift_features

    w = make_world("urban1", 0)
    cams = w.crowd_cameras(30)
    # the best-overlapping pair among the first photos taken near each other (similar scale)
    near = [
        (i, j)
        for i in range(30)
        for j in range(i + 1, 30)
        if cams[i].R[2] @ cams[j].R[2] > 0.9 and np.linalg.norm(cams[i].center - cams[j].center) < 12
    ]
    best = max(near, key=lambda ij: w.overlap(cams[ij[0]], cams[ij[1]], grid=(16, 9)))
    i, j = best
    (ka, da), (kb, db) = sift_features(w.photo(i)[0]), sift_features(w.photo(j)[0])
    ia, ib = ratio_matches(da, db)
    assert len(ia) > 100
    d = epipolar_distance(fundamental_from_cameras(cams[i], cams[j]), ka[ia], kb[ib])
    _, mask = cv2.findFundamentalMat(ka[ia], kb[ib], cv2.USAC_MAGSAC, 1.0, 0.999)
    inl = mask.ravel() == 1
    assert inl.sum() > 50
    assert np.median(d[inl]) < 1.0
    # hard in the ways real crowds are: not every ratio-test match is right
    assert 0.3 < (d < 2.0).mean() < 0.995
    # a wrong camera does not fit (the check can fail)
    d_wrong = epipolar_distance(fundamental_from_cameras(cams[i], cams[(j + 1) % 30]), ka[ia], kb[ib])
    assert np.median(d_wrong[inl]) > 5.0
