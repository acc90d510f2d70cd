"""Evidence before a success claim (peer.guidance.confirm), against a synthetic world's ground truth.

urban3 world seed 0 (a tuning seed): Alice's photo 3 is I_d, P_T the scene point behind its centre;
Bob stands at crowd seat 132 (0.3 m from Alice). Faced exactly at P_T his view is confirmed; turned
8 deg away the target is found where it truly is, off the centre region; turned 40 deg it is not in
the view and nothing confirms it. park2 world seed 1: the known false claim of last session (pair 0
ended "success" 0.107 view widths off), its final camera from the evaluation's results: not
confirmed. The session ends "unconfirmed" (not "success") on a claim the evidence does not back,
and the overlay shows that state.
"""

from __future__ import annotations

import numpy as np
import pytest

from peer.config import GuidanceConfig
from peer.features import extract_features
from peer.geometry.camera import Camera
from peer.guidance import GuidanceSession
from peer.guidance.confirm import CONFIRMED, ELSEWHERE, UNCONFIRMED, confirm_claim, judge_point, supports_agree
from peer.guidance.planner import StepResult
from peer.live.overlay import UNCONFIRMED_TEXT, draw_overlay, in_centre_region
from simulations.pairs import face_point
from simulations.rotating import yaw_pitch
from simulations.world import jpeg_round_trip, make_world

# park2 seed 1 pair 0: the final camera of the run that claimed success 0.107 view widths off
PARK2_S1_P0_FINAL = {
    "K": [[1312.1944586107495, 0.0, 645.5], [0.0, 1312.1944586107495, 355.5], [0.0, 0.0, 1.0]],
    "R": [[0.3689579846485631, 0.8858361198531555, -0.2813616433126105],
          [-0.07452167832724953, -0.27355059647914254, -0.9589664178818756],
          [-0.9264537360404764, 0.37478585876391707, -0.0349146824020022]],
    "t": [-1.8572430777742583, 2.4213217746865254, -1.7048338313164337], "width": 1280, "height": 720,
}


def _view(world, cam: Camera, index: int = 10_000) -> np.ndarray:
    """Bob's view from cam (the render index places the scene's people; the bench used 10_000 + pair)."""
    return jpeg_round_trip(world.render(cam, index=index).image, 88)


@pytest.fixture(scope="module")
def urban():
    world = make_world("urban3", 0)
    img_d, cam_d = world.photo(3)
    t = np.array([cam_d.width / 2.0, cam_d.height / 2.0])
    X = world.point_at(cam_d, t)
    bob = face_point(world.crowd_cameras()[132], X)
    return {"world": world, "dest_img": img_d, "dest": extract_features(img_d), "t": t, "X": X, "bob": bob}


def _truth(cam: Camera, X: np.ndarray) -> np.ndarray:
    px, z = cam.project(X[None])
    assert z[0] > 0
    return px[0]


def test_a_truly_centred_view_is_confirmed_where_the_target_is(urban):
    cam = urban["bob"]
    c = confirm_claim(extract_features(_view(urban["world"], cam)), urban["dest"], urban["t"],
                      lines_by_photo={}, hops={})
    assert c.verdict == CONFIRMED and c.how == "destination"
    assert np.linalg.norm(c.point - _truth(cam, urban["X"])) < 3.0  # px, of a 1280-wide view
    assert c.sigma_px < 0.02 * cam.width


def test_a_view_turned_8_deg_away_finds_the_target_off_the_centre(urban):
    cam = urban["bob"].rotated(yaw_pitch(8.0))
    truth = _truth(cam, urban["X"])
    assert not in_centre_region(truth, cam.width, cam.height)  # ground truth: not centred
    c = confirm_claim(extract_features(_view(urban["world"], cam)), urban["dest"], urban["t"],
                      lines_by_photo={}, hops={})
    assert c.verdict == ELSEWHERE and np.linalg.norm(c.point - truth) < 3.0


def test_a_view_turned_40_deg_away_is_not_confirmed(urban):
    cam = urban["bob"].rotated(yaw_pitch(40.0))
    c = confirm_claim(extract_features(_view(urban["world"], cam)), urban["dest"], urban["t"],
                      lines_by_photo={}, hops={})
    assert c.verdict == UNCONFIRMED and c.point is None and c.reason


def test_the_known_false_claim_is_not_confirmed():
    world = make_world("park2", 1)
    img_d, cam_d = world.photo(4)  # pair 0's I_d
    t = np.array([cam_d.width / 2.0, cam_d.height / 2.0])
    X = world.point_at(cam_d, t)
    cam = Camera.from_json(PARK2_S1_P0_FINAL)
    truth = _truth(cam, X)
    off = np.linalg.norm(truth - [cam.width / 2, cam.height / 2]) / cam.width
    assert 0.10 < off < 0.115 and not in_centre_region(truth, cam.width, cam.height)  # the geometry of the claim
    c = confirm_claim(extract_features(_view(world, cam)), extract_features(img_d), t, lines_by_photo={}, hops={})
    assert c.verdict != CONFIRMED


def test_judging_a_point_and_lines_against_the_centre_region():
    w, h = 1280, 720  # centre region x 512..768, y 288..432
    assert judge_point(np.array([640.0, 360.0]), 5.0, w, h, 2.0) == CONFIRMED
    assert judge_point(np.array([762.0, 360.0]), 5.0, w, h, 2.0) == UNCONFIRMED  # within 2 std of the edge
    assert judge_point(np.array([785.0, 360.0]), 5.0, w, h, 2.0) == ELSEWHERE
    # three lines through (640, 360) at 0, 60 and 120 deg agree; move one 150 px and they do not
    normals = [np.array([np.cos(a), np.sin(a)]) for a in np.radians([0.0, 60.0, 120.0])]
    lines = np.array([[n[0], n[1], -n @ [640.0, 360.0]] for n in normals])
    assert supports_agree(lines, w, h, 2.0, 3, 6.0)[0] == CONFIRMED
    bad = lines.copy()
    bad[2, 2] -= 150.0
    assert supports_agree(bad, w, h, 2.0, 3, 6.0)[0] == UNCONFIRMED
    assert supports_agree(lines[:2], w, h, 2.0, 3, 6.0)[0] == UNCONFIRMED  # too few lines


@pytest.fixture(scope="module")
def session_store(urban):
    from sofa_store import Store, StoreConfig

    world = urban["world"]
    cams = world.crowd_cameras()
    d = cams[3].center
    ids = sorted(range(len(cams)), key=lambda i: np.linalg.norm(cams[i].center - d))[1:9]
    ids = [i for i in ids if i != 132]
    store = Store(":memory:", StoreConfig(min_photos_to_build=len(ids)))
    for i in ids:
        img, cam = world.photo(i)
        store.add_photo(f"p{i:04d}", extract_features(img), K=cam.K)
    yield store
    store.close()


def _claim_at_centre(w: int, h: int) -> StepResult:
    z = np.zeros((0, 3))
    return StepResult("ok", np.array([w / 2.0, h / 2.0]), True, True, [], z, z, np.zeros(2), None, 1.0,
                      sigma_px=1.0)


def test_the_session_claims_only_what_the_evidence_confirms(urban, session_store):
    world, X = urban["world"], urban["X"]
    cfg = GuidanceConfig()
    # truly centred: a claim at the centre is confirmed, the outcome is success
    cam = urban["bob"]
    frame = _view(world, cam)
    s = GuidanceSession(session_store, frame, cam.K, urban["dest_img"], tuple(urban["t"]), config=cfg)
    s.outcome = None
    r = s._claim(extract_features(frame), _claim_at_centre(cam.width, cam.height))
    assert s.outcome == "success" and r.extra["confirm"]["verdict"] == CONFIRMED
    # 40 deg away (P_T not in the view): the same claim ends "unconfirmed", never success
    cam = urban["bob"].rotated(yaw_pitch(40.0))
    frame = _view(world, cam)
    s = GuidanceSession(session_store, frame, cam.K, urban["dest_img"], tuple(urban["t"]), config=cfg)
    s.outcome = None
    r = s._claim(extract_features(frame), _claim_at_centre(cam.width, cam.height))
    s.steps[-1] = r
    assert s.outcome == "unconfirmed" and r.status == "unconfirmed"
    st = s.overlay_state()
    assert st.unconfirmed and not st.centred and st.status == UNCONFIRMED_TEXT
    assert st.to_json()["unconfirmed"] is True
    from peer.web.overlay import data_state  # the browser page's state of the same overlay

    assert data_state(st, cam.width, cam.height, s.outcome) == "unconfirmed"
    img = draw_overlay(frame, st)
    assert img.shape == frame.shape and not np.array_equal(img, frame)
    # 8 deg away: the claim is not made; the target found directly is the answer Bob is led to
    cam = urban["bob"].rotated(yaw_pitch(8.0))
    frame = _view(world, cam)
    s = GuidanceSession(session_store, frame, cam.K, urban["dest_img"], tuple(urban["t"]), config=cfg)
    s.outcome = None
    r = s._claim(extract_features(frame), _claim_at_centre(cam.width, cam.height))
    assert s.outcome is None and r.final and r.extra["reaim"] == 1
    assert np.linalg.norm(r.point - _truth(cam, X)) < 3.0
    assert not in_centre_region(r.point, cam.width, cam.height)


# park2 world seed 0 (a tuning seed) pair 2 (71 deg turn): I_d is crowd photo 13, P_T the scene point
# behind its centre, Bob's seat camera from the evaluation's pair
PARK2_S0_P2 = {
    "destination": 13, "target": [49.586713982717356, 64.0, 5.847005085407789],
    "initial": {"K": [[1108.5125168440816, 0.0, 634.5], [0.0, 1108.5125168440816, 362.5], [0.0, 0.0, 1.0]],
                "R": [[0.9027618819611907, 0.4301406182643642, 0.00018165087392315717],
                      [-0.02211921412589999, 0.04684465842057656, -0.9986572576935054],
                      [-0.4295715596316195, 0.9015456874150141, 0.0518039444352253]],
                "t": [26.433428101444754, 1.495583673623045, -3.253811332459465], "width": 1280, "height": 720},
}
# urban3 world seed 0 pair 1 (138 deg turn): I_d crowd photo 140; crowd photos 154 and 228 see P_T near Bob
URBAN3_S0_P1 = {
    "destination": 140, "target": [37.60573071937387, 9.739779478508044, 6.832682475979852],
    "initial": {"K": [[948.8390198481536, 0.0, 642.5], [0.0, 948.8390198481536, 364.5], [0.0, 0.0, 1.0]],
                "R": [[0.5458284451750702, 0.8364413747629129, 0.049367347736065485],
                      [-0.03616068924274958, 0.08237838554503164, -0.9959448810795121],
                      [-0.8371163079233702, 0.5418298885994777, 0.07521076272065703]],
                "t": [7.421548584851334, 0.8737688025641848, -14.955765732716856], "width": 1280, "height": 720},
}
OLD_RULE = GuidanceConfig(confirm_guided=False, confirm_closest_k=0)  # last session's evidence rule


def _turned(cam: Camera, share: float) -> Camera:
    """cam yawed so that its centre's point lands ``share`` of the width off the centre."""
    return cam.rotated(yaw_pitch(float(np.degrees(np.arctan(share * cam.width / cam.K[0, 0])))))


@pytest.fixture(scope="module")
def park2_p2():
    world = make_world("park2", 0)
    img_d, cam_d = world.photo(PARK2_S0_P2["destination"])
    X = np.asarray(PARK2_S0_P2["target"], float)
    t = np.array([cam_d.width / 2.0, cam_d.height / 2.0])
    assert np.linalg.norm(_truth(cam_d, X) - t) < 1.0  # P_T is I_d's centre
    bob = face_point(Camera.from_json(PARK2_S0_P2["initial"]), X)
    return {"world": world, "dest": extract_features(img_d), "t": t, "X": X, "bob": bob}


def test_a_true_success_the_old_rule_left_unconfirmed_is_confirmed(park2_p2):
    # Bob faced 0.06 W beside P_T (truly centred): 36 F inliers with I_d, 6 near the target agree
    # on a local map; I_d's features around the target matched along their epipolar lines add ~300
    cam = _turned(park2_p2["bob"], 0.06)
    truth = _truth(cam, park2_p2["X"])
    assert in_centre_region(truth, cam.width, cam.height)
    view = extract_features(_view(park2_p2["world"], cam, 10_002))
    old = confirm_claim(view, park2_p2["dest"], park2_p2["t"], lines_by_photo={}, hops={}, config=OLD_RULE)
    assert old.verdict == UNCONFIRMED
    c = confirm_claim(view, park2_p2["dest"], park2_p2["t"], lines_by_photo={}, hops={})
    assert c.verdict == CONFIRMED and c.how == "destination" and c.detail["dest_guided"] > 50
    assert np.linalg.norm(c.point - truth) < 3.0


@pytest.mark.parametrize("share", [0.14, 0.25])
def test_a_near_miss_is_never_claimed(park2_p2, share):
    # P_T just outside the centre region (its half-width is 0.1 W) and farther: never confirmed;
    # where the view locates it, that is where it truly is
    cam = _turned(park2_p2["bob"], share)
    truth = _truth(cam, park2_p2["X"])
    assert not in_centre_region(truth, cam.width, cam.height)
    c = confirm_claim(extract_features(_view(park2_p2["world"], cam, 10_002)), park2_p2["dest"], park2_p2["t"],
                      lines_by_photo={}, hops={})
    assert c.verdict != CONFIRMED
    if c.point is not None:
        assert c.verdict == ELSEWHERE and np.linalg.norm(c.point - truth) < 3.0


def test_a_view_is_confirmed_through_store_photos_and_finds_a_miss_there():
    # urban3 seed 0 pair 1 (138 deg), Bob faced at P_T: crowd photos 154 and 228 (both see P_T, near
    # Bob) locate it from I_d, and the view from them: confirmed at the truth; turned 0.25 W away:
    # found elsewhere through them, at the truth. Only the store-photo evidence (_confirm_via)
    from peer.geometry.fundamental import two_view
    from peer.guidance.confirm import _confirm_via

    world = make_world("urban3", 0)
    img_d, cam_d = world.photo(URBAN3_S0_P1["destination"])
    X = np.asarray(URBAN3_S0_P1["target"], float)
    t = np.array([cam_d.width / 2.0, cam_d.height / 2.0])
    dest = extract_features(img_d)
    photos = {f"p{i}": extract_features(world.photo(i)[0]) for i in (154, 228)}
    cfg = GuidanceConfig()
    bob = face_point(Camera.from_json(URBAN3_S0_P1["initial"]), X)
    for share, want in ((0.0, CONFIRMED), (0.25, ELSEWHERE)):
        cam = _turned(bob, share) if share else bob
        truth = _truth(cam, X)
        assert in_centre_region(truth, cam.width, cam.height) == (want == CONFIRMED)
        view = extract_features(_view(world, cam, 10_001))
        via = {}
        for pid, f in photos.items():
            link = two_view(f.keypoints, f.descriptors_float(), view.keypoints, view.descriptors_float(),
                            ratio=cfg.ratio, threshold_px=cfg.f_threshold_px, min_inliers=cfg.min_f_inliers, seed=0)
            assert link is not None
            via[pid] = (f, link)
        detail: dict = {}
        c = _confirm_via(t, dest, view, via, cfg, detail)
        assert c is not None and c.verdict == want and c.how.startswith("via ")
        assert np.linalg.norm(c.point - truth) < 5.0
        assert len(detail["via_located"]) == 2
        # and through confirm_claim: whatever the view alone says, never a claim off the truth
        c = confirm_claim(view, dest, t, lines_by_photo={}, hops={}, via=via)
        assert c.verdict == want and np.linalg.norm(c.point - truth) < 5.0


def test_a_confirmed_claim_answers_where_the_evidence_located_the_target(urban, session_store):
    # Bob turned so that P_T lies 0.05 W off the centre (truly centred); the transfer's claim is
    # taken at the very centre: success, and the answer is the direct location, at the truth
    world, X = urban["world"], urban["X"]
    cam = _turned(urban["bob"], 0.05)
    truth = _truth(cam, X)
    assert in_centre_region(truth, cam.width, cam.height)
    frame = _view(world, cam)
    on = GuidanceConfig(confirm_report_located=True)  # opt-in since the merge (peer/config.py says why)
    s = GuidanceSession(session_store, frame, cam.K, urban["dest_img"], tuple(urban["t"]), config=on)
    s.outcome = None
    r = s._claim(extract_features(frame), _claim_at_centre(cam.width, cam.height))
    assert s.outcome == "success" and r.extra["confirm"]["verdict"] == CONFIRMED
    assert np.linalg.norm(r.point - truth) < 3.0 and r.extra["transfer_point"] == [cam.width / 2.0, cam.height / 2.0]


def test_a_target_located_at_the_border_of_the_centre_region_leads_bob_there(urban, session_store):
    # P_T just inside the centre region (0.7 px within its border, 0.1 W off the centre): located
    # there but too near the border to confirm. Not "unconfirmed" (the old end): Bob is led to the
    # located target, which is the truth
    world, X = urban["world"], urban["X"]
    cam = _turned(urban["bob"], 0.1 - 0.7 / urban["bob"].width)
    truth = _truth(cam, X)
    assert in_centre_region(truth, cam.width, cam.height)
    frame = _view(world, cam)
    view = extract_features(frame)
    c = confirm_claim(view, urban["dest"], urban["t"], lines_by_photo={}, hops={})
    assert c.verdict == UNCONFIRMED and c.point is not None and np.linalg.norm(c.point - truth) < 3.0
    on = GuidanceConfig(confirm_reaim_border=True)  # opt-in since the merge (peer/config.py says why)
    s = GuidanceSession(session_store, frame, cam.K, urban["dest_img"], tuple(urban["t"]), config=on)
    s.outcome, s.reaims = None, 0  # the claim as the first one of this session
    r = s._claim(view, _claim_at_centre(cam.width, cam.height))
    assert s.outcome is None and r.final and r.extra["reaim"] == 1
    assert np.linalg.norm(r.point - truth) < 3.0
    off = GuidanceConfig(confirm_reaim_border=False)  # the old end of the same claim
    s = GuidanceSession(session_store, frame, cam.K, urban["dest_img"], tuple(urban["t"]), config=off)
    s.outcome, s.reaims = None, 0
    s._claim(view, _claim_at_centre(cam.width, cam.height))
    assert s.outcome == "unconfirmed"
