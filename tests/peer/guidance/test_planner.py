"""One guidance step and the planner on real photos (herz-jesus guide case 00) against ground truth.

The store holds six photos (not Bob's photo 0011); Bob's view is the right part of 0011, Alice's
the left part of 0012, so the target is about 730 px left of Bob's view: outside it (not visible).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _camera_util import oriented_world

from peer.config import GuidanceConfig
from peer.features import extract_features, read_image
from peer.geometry.camera import Camera
from peer.guidance.planner import NO_OVERLAP, StepPlanner
from peer.guidance.target import locate_targets

pytestmark = pytest.mark.realdata
STORE_PHOTOS = ("0008.jpg", "0009.jpg", "0010.jpg", "0012.jpg", "0013.jpg", "0024.jpg")
DEST_OFFSET = np.array([0.0, 432.0])  # destination.jpg is 0012.jpg[432:840, 0:614]


@pytest.fixture(scope="module")
def world(shared_data):
    from sofa_store import Store, StoreConfig

    hj = shared_data / "herz-jesus-p25"
    case_dir = hj / "guide-cases" / "case_00"
    case = json.loads((case_dir / "case.json").read_text())
    store = Store(":memory:", StoreConfig(min_photos_to_build=len(STORE_PHOTOS)))
    for name in STORE_PHOTOS:
        store.add_photo(name, extract_features(read_image(hj / "images" / name)))
    cams = {k: Camera.from_json(v) for k, v in json.loads((hj / "cameras.json").read_text())["cameras"].items()}
    yield {
        "store": store,
        "case": case,
        "view": read_image(case_dir / "initial.jpg"),
        "dest": read_image(case_dir / "destination.jpg"),
        "cams": cams,
        "hj": hj,
    }
    store.close()


def _targets(w):
    if "targets" not in w:
        w["targets"] = _locate(w)
    return w["targets"]


def _locate(w, config: GuidanceConfig | None = None):
    store = w["store"]
    dest = extract_features(w["dest"])
    ids = store.photo_ids()
    photos = {p: store.features(p) for p in ids}
    return dest, locate_targets(dest, np.array(w["case"]["target"]), photos, ids, config=config or GuidanceConfig())


def _truth_point(w) -> np.ndarray:
    """P_T triangulated from its true pixel in 0011 (the case truth) and the target in 0012."""
    case, cams = w["case"], w["cams"]
    a = cams["0011.jpg"].cropped(922, 308, 614, 408)
    b = cams["0012.jpg"]
    pa, pb = np.array(case["truth"]), np.array(case["target"]) + DEST_OFFSET
    A = [pa[0] * a.P[2] - a.P[0], pa[1] * a.P[2] - a.P[1], pb[0] * b.P[2] - b.P[0], pb[1] * b.P[2] - b.P[1]]
    X = np.linalg.svd(np.array(A))[2][-1]
    return X[:3] / X[3]


def test_target_located_in_store_photos(world):
    _, pts = _targets(world)
    X = _truth_point(world)
    assert "0012.jpg" in pts and "0013.jpg" in pts
    assert np.linalg.norm(pts["0012.jpg"][0] - (np.array(world["case"]["target"]) + DEST_OFFSET)) < 2.0
    errs = []
    for pid, (p, wgt) in pts.items():
        q, z = world["cams"][pid].project(X[None])
        errs.append(np.linalg.norm(p - q[0]))
        assert 0 < wgt <= 1
    assert np.median(errs) < 6.0


def test_single_step_transfers_the_target_outside_the_view(world):
    dest, pts = _targets(world)
    planner = StepPlanner(world["store"], pts, None, GuidanceConfig())
    view = extract_features(world["view"])
    r = planner.step(view)
    truth = np.array(world["case"]["truth"])
    assert r.status == "ok" and r.final and not r.in_view
    assert 2 <= len(r.support) <= 4 and len(r.inlier_lines) == len(r.support)
    assert np.linalg.norm(r.point - truth) < 0.05 * 614
    assert r.direction[0] < -0.9  # turn left
    assert r.rotation_deg is None  # no K given


def test_rotation_when_K_is_known(world):
    _, pts = _targets(world)
    planner = StepPlanner(world["store"], pts, None)
    K = np.array(world["case"]["initial_K"])
    r = planner.step(extract_features(world["view"]), K)
    # the true rotation to centre the truth pixel
    from peer.geometry.rotation import axis_angle_to_center

    true_deg = axis_angle_to_center(K, np.array(world["case"]["truth"]), center=np.array([307.0, 204.0]))[1]
    assert abs(r.rotation_deg - true_deg) < 3.0 or r.rotation_deg > 20


def _target_ranks(world) -> tuple[float, float]:
    """SOFA ranks (gamma, gamma') of B_T: the median ranks of the 10 words of I_d nearest the target."""
    store = world["store"]
    dest = extract_features(world["dest"])
    dw = store.quantize(dest)
    ok = np.flatnonzero(dw >= 0)
    near = ok[np.argsort(np.linalg.norm(dest.keypoints[ok] - np.array(world["case"]["target"]), axis=1))[:10]]
    rx, ry = store.rank_of(dw[near])
    return float(np.nanmedian(rx)), float(np.nanmedian(ry))


def test_intermediate_point_when_the_target_has_no_support(world):
    """Without any photo holding P_T the planner picks a word between B_c and B_T (paper 3.3.3)."""
    store = world["store"]
    ranks = _target_ranks(world)
    planner = StepPlanner(store, {}, ranks)
    r = planner.step(extract_features(world["view"]))
    assert r.status == "intermediate" and not r.final and r.word is not None
    truth = np.array(world["case"]["truth"])
    c = np.array([307.0, 204.0])
    assert np.dot(r.point - c, truth - c) > 0  # towards the target
    assert np.linalg.norm(r.point - c) > 0.1 * 614  # and far enough to make Bob move


def test_no_overlapping_photo_is_reported(world, shared_data):
    other = read_image(sorted((shared_data / "sacre-coeur").rglob("*.jpg"))[0])
    _, pts = _targets(world)
    planner = StepPlanner(world["store"], pts, (0.5, 0.5))
    r = planner.step(extract_features(other))
    assert r.status == NO_OVERLAP and r.point is None and not r.final


def test_a_target_behind_the_view_turns_the_other_way():
    """Ground truth (synthetic cameras): P_T 150 degrees to Bob's left, behind his image plane.
    The transfer's pixel is the mirror image (to the right); the step must say behind, point the
    arrow left, give the true rotation (> 90 deg) and never call the point in view."""
    from peer.geometry.rotation import direction
    from peer.guidance.planner import _result
    from peer.guidance.support import transfer_supported

    view, photos, links = oriented_world(np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]]))
    ang = np.radians(150.0)
    d_cam = np.array([-np.sin(ang), -0.1, np.cos(ang)])  # camera frame: x right, y down, z forward
    X = view.center + view.R.T @ d_cam * 8.0
    pts = {pid: (photos[pid].project(X[None])[0][0], 1.0) for pid in photos}
    sp = transfer_supported(links, pts, (1280, 720), GuidanceConfig())
    assert sp.behind and sp.point[0] > 640  # the mirror pixel lies to the right
    r = _result(sp, (1280, 720), view.K, final=True, word=None, config=GuidanceConfig(), extra={})
    assert r.behind and not r.in_view and r.to_json()["behind"] is True
    assert r.direction[0] < -0.9  # turn left
    true_deg = np.degrees(np.arccos(d_cam @ direction(view.K, np.array([640.0, 360.0])) / np.linalg.norm(d_cam)))
    assert r.rotation_deg > 90 and abs(r.rotation_deg - true_deg) < 1.0


def test_side_fallback_when_the_rank_box_holds_no_usable_word(world):
    """An empty rank box (as when B_T's rank is wrong in size, park3): the sign of gamma - alpha
    alone still leads Bob towards the target (planner._toward_side); without the fallback the
    step fails as the paper's planner would."""
    from dataclasses import replace

    from peer.guidance.planner import NO_SUPPORT

    store = world["store"]
    ranks = _target_ranks(world)
    empty_box = replace(GuidanceConfig(), rank_margin=-1.0)  # no word lies in the box
    view = extract_features(world["view"])
    r = StepPlanner(store, {}, ranks, empty_box).step(view)
    assert r.status == "intermediate" and r.extra.get("side_fallback") and r.word is not None
    truth = np.array(world["case"]["truth"])
    c = np.array([307.0, 204.0])
    assert (r.point[0] - c[0]) * (truth[0] - c[0]) > 0  # the target's side
    assert abs(r.point[0] - c[0]) >= 0.1 * 614
    off = StepPlanner(store, {}, ranks, replace(empty_box, side_fallback=False)).step(view)
    assert off.status == NO_SUPPORT



def test_target_ranks_from_the_photos_holding_it_when_id_has_no_ranked_word(world):
    """I_d that shares no word with the crowd has no SOFA rank of its own (park2 pairs 1 and 6):
    the target's ranks then come from the words nearest it in the photos where it was located,
    and agree with those I_d's own words give when it has them."""
    from peer.guidance.session import target_ranks

    store = world["store"]
    dest, pts = _targets(world)
    t = np.array(world["case"]["target"])
    own = target_ranks(store, dest, store.quantize(dest), t, None, pts)
    assert own is not None and np.allclose(own, _target_ranks(world))
    unranked = np.full(len(dest.keypoints), -1, np.int64)  # no word of I_d known to the store
    got = target_ranks(store, dest, unranked, t, None, pts)
    assert got is not None and abs(got[0] - own[0]) < 0.05 and abs(got[1] - own[1]) < 0.08
    assert target_ranks(store, dest, unranked, t, None, {}) is None


def test_target_carried_on_to_the_photos_a_view_overlaps(world):
    """At setup only I_d (0012) and its best-overlapping photo get the target; a view that gives no
    final answer gets it carried on to the photos it overlaps (session._carry_on), where the true
    P_T projects. They are not chained to."""
    from dataclasses import replace

    from peer.guidance.session import GuidanceSession

    cfg = replace(GuidanceConfig(), target_max_photos=2, target_propagate_photos=2,
                  target_sparse_below=0)  # not carried through the store before the first step
    tgt = np.array(world["case"]["target"]) + DEST_OFFSET

    def session(**kw):
        return GuidanceSession(world["store"], world["view"], None, "0012.jpg", tgt, config=replace(cfg, **kw))

    off = session(carry_on_photos=0)
    setup = set(off._carrier.located)
    assert len(setup) <= 2 and set(off.planner.last_links) - setup  # the view overlaps photos without it
    s = session()
    got = set(s._carrier.located) - setup
    assert got and got <= s.planner.carried_on
    X = _truth_point(world)
    for pid in got:
        q, _z = world["cams"][pid].project(X[None])
        assert np.linalg.norm(s._carrier.located[pid][0].point - q[0]) < 10.0, pid
    assert got <= set(s.planner.target_points)
    assert s._carry_on() == []  # each photo is tried once


def test_target_carried_through_the_store_when_few_photos_hold_it(world):
    """When the setup's candidates leave the target in fewer than ``target_sparse_below`` photos, it
    is carried on through the rest of the store before the first step: the photos it reaches hold
    it where the true P_T projects, and they are not chained to (like those reached in guidance)."""
    from dataclasses import replace

    from peer.guidance.session import GuidanceSession

    cfg = replace(GuidanceConfig(), target_max_photos=2, target_propagate_photos=2, carry_on_photos=0)
    tgt = np.array(world["case"]["target"]) + DEST_OFFSET

    def session(**kw):
        return GuidanceSession(world["store"], world["view"], None, "0012.jpg", tgt, config=replace(cfg, **kw))

    setup = set(session(target_sparse_below=0)._carrier.located)
    assert len(setup) <= 2
    s = session(target_sparse_below=3)
    got = set(s._carrier.located) - setup
    assert got and got <= s.planner.carried_on and got <= set(s.planner.target_points)
    X = _truth_point(world)
    for pid in got:
        q, _z = world["cams"][pid].project(X[None])
        assert np.linalg.norm(s._carrier.located[pid][0].point - q[0]) < 10.0, pid
    assert set(session(target_sparse_below=len(setup))._carrier.located) == setup  # enough: nothing more
