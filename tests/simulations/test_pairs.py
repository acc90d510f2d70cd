"""Pair selection geometry against ground truth (pure cameras), and pairs chosen in a real world."""

from __future__ import annotations

import numpy as np
import pytest

from peer.geometry.camera import Camera
from simulations.pairs import (
    face_point,
    heading_camera,
    in_frame,
    is_occluded,
    overlap_share,
    rotation_to_face,
)


def _cam(yaw_deg: float = 0.0, centre=(0.0, 0.0, 0.0), w: int = 640, h: int = 360) -> Camera:
    K = np.array([[500.0, 0, (w - 1) / 2], [0, 500.0, (h - 1) / 2], [0, 0, 1]])
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    c = np.asarray(centre, float)
    return Camera(K, R, -R @ c, w, h)


def test_face_point_centres_the_point_and_rotation_matches():
    cam = _cam()
    X = np.array([10.0, -1.0, 3.0])  # far right, a little up
    rot = rotation_to_face(cam, X)
    expected = np.degrees(np.arccos(X[2] / np.linalg.norm(X)))
    assert rot == pytest.approx(expected, abs=1e-6)
    faced = face_point(cam, X)
    px, z = faced.project(X[None])
    assert z[0] > 0
    assert px[0] == pytest.approx([(cam.width - 1) / 2, (cam.height - 1) / 2], abs=1e-6)
    assert np.allclose(faced.center, cam.center)


def test_face_point_behind_the_camera():
    cam = _cam()
    X = np.array([0.5, 0.0, -5.0])  # nearly behind: > 170 degrees
    assert rotation_to_face(cam, X) > 170
    faced = face_point(cam, X)
    px, z = faced.project(X[None])
    assert z[0] > 0 and px[0] == pytest.approx([(cam.width - 1) / 2, (cam.height - 1) / 2], abs=1e-6)


def test_overlap_share_and_in_frame():
    cam = _cam()
    pts = np.array([[0, 0, 5.0], [100, 0, 5.0], [0, 0, -5.0], [np.nan, 0, 1]])
    assert list(in_frame(cam, pts[:3])) == [True, False, False]
    assert overlap_share(cam, pts) == pytest.approx(1 / 3)
    turned = heading_camera(cam, 90.0, 0.0)
    assert overlap_share(turned, pts[:1]) == 0.0


def test_is_occluded_by_depth_map():
    cam = _cam()
    X = np.array([0.0, 0.0, 10.0])  # at the centre pixel, depth 10
    far = np.full((cam.height, cam.width), 10.0, np.float32)
    near = far.copy()
    v, u = (cam.height - 1) // 2, (cam.width - 1) // 2
    near[v - 5 : v + 6, u - 5 : u + 6] = 4.0  # a pole in front of the target
    assert not is_occluded(far, cam, X, 0.02)
    assert is_occluded(near, cam, X, 0.02)
    assert is_occluded(far, cam, np.array([0.0, 0.0, -10.0]), 0.02)  # behind: not visible


@pytest.mark.slow
def test_pairs_in_a_world_are_valid_against_ground_truth():
    from simulations.pairs import LARGE_ROTATION_DEG, Pair, PairConfig, choose_pairs, face_point
    from simulations.world import make_world

    world = make_world("park1", seed=0)
    cfg = PairConfig(n_pairs=4, n_large=1, n_occluded=1, n_seats=8)
    pairs = choose_pairs(world, "park1", seed=3, config=cfg, n_photos=40)
    again = choose_pairs(world, "park1", seed=3, config=cfg, n_photos=40)
    assert [p.to_json() for p in pairs] == [q.to_json() for q in again]  # deterministic by seed
    assert len(pairs) == 4
    crowd = world.crowd_cameras(40)
    assert any(p.rotation_deg > LARGE_ROTATION_DEG for p in pairs)
    for p in pairs:
        assert Pair.from_json(p.to_json()).to_json() == p.to_json()
        cd = crowd[p.destination]
        # P_T is the scene point behind I_d's centre pixel: it projects there, in front of I_d
        px, z = cd.project(p.target_array[None])
        assert z[0] > 0 and np.allclose(px[0], [cd.width / 2, cd.height / 2], atol=0.5)
        # Outside I^0, with no overlap between the two views (independent check by rendering I_d)
        assert not in_frame(p.initial, p.target_array[None])[0]
        pts = world.render(cd, index=0, people=False, photometric=False).points[::40, ::40].reshape(-1, 3)
        assert overlap_share(p.initial, pts) == 0.0 or world.overlap(p.initial, cd) == 0.0
        assert rotation_to_face(p.initial, p.target_array) == pytest.approx(p.rotation_deg)
        # The occlusion flag agrees with the renderer's depth when Bob faces P_T
        facing = face_point(p.initial, p.target_array)
        depth = world.render(facing, index=0, people=False, photometric=False).depth
        assert is_occluded(depth, facing, p.target_array, 0.02) == p.occluded


def test_narrower_centre_window_fills_only_what_the_strict_one_leaves():
    from simulations.pairs import PairConfig, choose_pairs, static_centre
    from simulations.world import make_world

    world = make_world("park1", seed=0)
    crowd = world.crowd_cameras(40)
    # A strict window so wide that few photos pass it: the fallback must fill up to n_pairs, with
    # destinations the strict window refused and the narrow one accepts (checked on ground truth).
    strict = PairConfig(n_pairs=4, n_large=0, n_occluded=0, n_seats=8, centre_share=0.12, centre_share_fallback=0.0)
    with pytest.raises(ValueError, match="found only"):
        choose_pairs(world, "park1", seed=3, config=strict, n_photos=40)
    cfg = PairConfig(n_pairs=4, n_large=0, n_occluded=0, n_seats=8, centre_share=0.12, centre_share_fallback=0.03)
    pairs = choose_pairs(world, "park1", seed=3, config=cfg, n_photos=40)
    assert len(pairs) == 4
    wide = [static_centre(world, crowd[p.destination], p.destination, 0.12) for p in pairs]
    assert not all(wide)
    for p, w in zip(pairs, wide, strict=True):
        assert w or static_centre(world, crowd[p.destination], p.destination, 0.03)
