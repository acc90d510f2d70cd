"""The guidance session API on real photos (herz-jesus case 00): start, feed preview frames, capture,
finish with success; destination given as a store photo id; bad input; it never loops forever."""

from __future__ import annotations

import json

import numpy as np
import pytest

from peer.config import GuidanceConfig
from peer.features import extract_features, read_image
from peer.guidance import TOO_MANY_STEPS, GuidanceSession

pytestmark = pytest.mark.realdata
STORE_PHOTOS = ("0008.jpg", "0009.jpg", "0010.jpg", "0012.jpg", "0013.jpg", "0024.jpg")
W, H = 614, 408
X0, Y0 = 922, 308  # Bob's view initial.jpg is 0011.jpg[308:716, 922:1536]
DEST_OFFSET = np.array([0.0, 432.0])  # destination.jpg is 0012.jpg[432:840, 0:614]


@pytest.fixture(scope="module")
def world(shared_data):
    from sofa_store import Store, StoreConfig

    hj = shared_data / "herz-jesus-p25"
    case_dir = hj / "guide-cases" / "case_00"
    store = Store(":memory:", StoreConfig(min_photos_to_build=len(STORE_PHOTOS)))
    for name in STORE_PHOTOS:
        store.add_photo(name, extract_features(read_image(hj / "images" / name)))
    yield {
        "store": store,
        "case": json.loads((case_dir / "case.json").read_text()),
        "full": read_image(hj / "images" / "0011.jpg"),
        "dest": read_image(case_dir / "destination.jpg"),
    }
    store.close()


def crop(full: np.ndarray, x0: int, y0: int) -> np.ndarray:
    x0 = int(np.clip(x0, 0, full.shape[1] - W))
    y0 = int(np.clip(y0, 0, full.shape[0] - H))
    return np.ascontiguousarray(full[y0:y0 + H, x0:x0 + W])


def test_session_guides_to_the_target(world):
    truth_full = np.array(world["case"]["truth"]) + [X0, Y0]  # P_T in 0011's full pixels
    s = GuidanceSession(world["store"], crop(world["full"], X0, Y0), None, world["dest"],
                        tuple(world["case"]["target"]))
    r = s.step_result
    assert r.status == "ok" and r.final and not r.in_view and not s.done
    assert np.linalg.norm(r.point - np.array(world["case"]["truth"])) < 0.05 * W
    # a preview frame 40 px to the left: the tracker moves the point 40 px to the right
    st0 = s.feed(crop(world["full"], X0, Y0))
    st = s.feed(crop(world["full"], X0 - 40, Y0))
    assert st.point is not None and st.final and st.tracking
    assert abs((st.point[0] - st0.point[0]) - 40) < 3 and abs(st.point[1] - st0.point[1]) < 3
    # Bob turns to centre the answer and captures
    est = r.point + [X0, Y0]
    x1, y1 = int(round(est[0] - W / 2)), int(round(est[1] - H / 2))
    r1 = s.capture(crop(world["full"], x1, y1))
    x1, y1 = int(np.clip(x1, 0, world["full"].shape[1] - W)), int(np.clip(y1, 0, world["full"].shape[0] - H))
    assert r1.final and r1.in_view
    assert np.linalg.norm(r1.point + [x1, y1] - truth_full) < 0.03 * W
    if s.done:
        assert s.outcome == "success"
    state = s.feed(crop(world["full"], x1, y1))
    assert state.point is not None


def test_destination_as_store_photo_id(world):
    tgt = np.array(world["case"]["target"]) + DEST_OFFSET
    s = GuidanceSession(world["store"], crop(world["full"], X0, Y0), None, "0012.jpg", tgt)
    r = s.step_result
    assert r.final and np.linalg.norm(r.point - np.array(world["case"]["truth"])) < 0.05 * W
    assert "0012.jpg" in r.support or len(r.support) >= 2


def test_bad_input_raises(world):
    with pytest.raises(ValueError, match="not in the store"):
        GuidanceSession(world["store"], crop(world["full"], X0, Y0), None, "nope.jpg")
    with pytest.raises(ValueError, match="finite"):
        GuidanceSession(world["store"], crop(world["full"], X0, Y0), None, "0012.jpg", (np.nan, 1.0))
    with pytest.raises(ValueError, match="K must be"):
        GuidanceSession(world["store"], crop(world["full"], X0, Y0), np.eye(2), "0012.jpg")


def test_session_stops_after_max_steps(world):
    cfg = GuidanceConfig(max_steps=1)
    s = GuidanceSession(world["store"], crop(world["full"], X0, Y0), None, world["dest"],
                        tuple(world["case"]["target"]), config=cfg)
    for _ in range(4):  # Bob never turns: the same view again and again
        s.capture(crop(world["full"], X0, Y0))
        if s.done:
            break
    assert s.done and s.outcome == TOO_MANY_STEPS
    n = len(s.steps)
    s.capture(crop(world["full"], X0, Y0))  # a finished session takes no more steps
    assert len(s.steps) == n


def test_a_view_without_a_precise_transfer_keeps_the_tracked_final_answer(world):
    """Bob turns 150 px towards the answer and captures; from there the transfer is (made) imprecise:
    the previous final answer, moved by the tracker's homography, is kept (within 3% of the truth)."""
    from dataclasses import replace

    truth_full = np.array(world["case"]["truth"]) + [X0, Y0]
    s = GuidanceSession(world["store"], crop(world["full"], X0, Y0), None, world["dest"],
                        tuple(world["case"]["target"]))
    assert s.step_result.final
    for dx in (30, 60, 90, 120, 150):  # preview frames while he turns left
        s.feed(crop(world["full"], X0 - dx, Y0))
    # from the next view on no transfer is precise enough to be final
    s.planner.config = replace(s.planner.config, max_final_sigma=0.0, max_final_sigma_rel=0.0)
    r = s.capture(crop(world["full"], X0 - 150, Y0))
    assert r.final and r.extra.get("carried") is True
    assert np.linalg.norm(r.point + [X0 - 150, Y0] - truth_full) < 0.03 * W
    off = GuidanceSession(world["store"], crop(world["full"], X0, Y0), None, world["dest"],
                          tuple(world["case"]["target"]), config=GuidanceConfig(carry_final=False))
    off.planner.config = replace(off.planner.config, max_final_sigma=0.0, max_final_sigma_rel=0.0)
    assert not off.capture(crop(world["full"], X0 - 150, Y0)).final  # without carrying: not final


def test_an_imprecise_final_answer_is_not_carried(world):
    """A final answer outside the view may be imprecise in pixels (its std is bounded relative to
    its distance): it is not carried into the next view, which must transfer the target anew."""
    from dataclasses import replace

    s = GuidanceSession(world["store"], crop(world["full"], X0, Y0), None, world["dest"],
                        tuple(world["case"]["target"]))
    assert s.step_result.final
    # as an answer far outside the first view from nearly parallel lines
    s.steps[-1] = replace(s.steps[-1], in_view=False, sigma_px=0.2 * W)
    s.planner.config = replace(s.planner.config, max_final_sigma=0.0, max_final_sigma_rel=0.0)
    r = s.capture(crop(world["full"], X0 - 150, Y0))
    assert not r.final and not r.extra.get("carried")
