"""The wide search of a guidance step (a view whose SOFA words name too few photos) and the
"no overlapping photo" answer, against the ground truth of a small synthetic world.

park1 seed 0: a store of the crowd photos that see most of photo 7's view, and a few that do not;
Bob's view is photo 7's camera (rendered at another moment). Overlap by ground truth is
``World.overlap`` (the share of the view whose scene point the photo sees unoccluded).
"""

from __future__ import annotations

import numpy as np
import pytest

from peer.config import GuidanceConfig
from peer.features import extract_features
from peer.guidance.photos import SessionPhotos
from peer.guidance.planner import NO_OVERLAP, NO_SUPPORT, StepPlanner
from simulations.rotating import yaw_pitch
from simulations.world import make_world

VIEW = 7  # the crowd photo whose camera is Bob's
NEAR = 6  # store photos that see most of Bob's view
FAR = 4  # ... and photos that see none of it


@pytest.fixture(scope="module")
def scene():
    from sofa_store import Store, StoreConfig

    world = make_world("park1", seed=0)
    cams = world.crowd_cameras()
    bob = cams[VIEW]
    ov = np.array([world.overlap(bob, c, grid=(16, 9)) if j != VIEW else -1.0 for j, c in enumerate(cams)])
    near = [int(j) for j in np.argsort(-ov, kind="stable")[:NEAR]]
    far = [int(j) for j in np.flatnonzero(ov == 0.0)[:FAR]]
    ids = near + far
    store = Store(":memory:", StoreConfig(min_photos_to_build=len(ids)))
    for j in ids:
        img, cam = world.photo(j)
        store.add_photo(f"p{j:03d}", extract_features(img), K=cam.K)
    img = world.render(bob, index=5000).image  # another moment: people moved
    yield {"world": world, "store": store, "bob": bob, "view": extract_features(img), "ov": ov,
           "near": near, "far": far}
    store.close()


def _gt(s, pid: str) -> float:
    return float(s["ov"][int(pid[1:])])


def test_similar_order_ranks_overlapping_photos_first(scene):
    order = SessionPhotos(scene["store"], GuidanceConfig()).similar_order(scene["view"])
    assert len(order) == NEAR + FAR
    ranks = {p: i for i, (p, _) in enumerate(order)}
    near = [ranks[f"p{j:03d}"] for j in scene["near"]]
    far = [ranks[f"p{j:03d}"] for j in scene["far"]]
    # every photo that sees none of the view ranks below every photo seeing most of it
    assert max(near) < min(far), (near, far)


def _few_words(planner: StepPlanner, keep: int) -> None:
    """The view quantizes to at most ``keep`` words (park1 seed 1 pair 0: 3 of 1971 features)."""
    q = planner.photos.quantize

    def few(view):
        w = np.array(q(view))
        on = np.flatnonzero(w >= 0)
        w[on[keep:]] = -1
        return w

    planner.photos.quantize = few  # type: ignore[method-assign]


def test_wide_search_links_photos_the_words_miss(scene):
    store, view = scene["store"], scene["view"]
    cfg = GuidanceConfig()
    wide = StepPlanner(store, {}, None, cfg)
    _few_words(wide, 1)
    r = wide.step(view, scene["bob"].K)
    assert r.extra.get("wide") is True
    linked = set(wide.last_links)
    # the photos it links overlap the view by ground truth, and most of those that see most of it are found
    assert linked and all(_gt(scene, p) > 0.2 for p in linked), {p: _gt(scene, p) for p in linked}
    assert len(linked & {f"p{j:03d}" for j in scene["near"]}) >= NEAR // 2
    assert r.status != NO_OVERLAP
    # the same view without the wide search links only the photos holding its one word: fewer
    narrow = StepPlanner(store, {}, None, GuidanceConfig(wide_below=0, wide_link_photos=0))
    _few_words(narrow, 1)
    narrow.step(view, scene["bob"].K)
    assert len(narrow.last_links) < len(linked)


@pytest.mark.parametrize("yaw", [0.0, 90.0, 180.0, -90.0])
def test_no_overlapping_photo_is_true_by_ground_truth(scene, yaw):
    """Bob's camera turned round: "no overlapping photo" only for a view no store photo sees much of,
    and never for one that a store photo sees a third of."""
    world, store = scene["world"], scene["store"]
    cam = scene["bob"].rotated(yaw_pitch(yaw))
    view = extract_features(world.render(cam, index=5001).image)
    r = StepPlanner(store, {}, None, GuidanceConfig()).step(view, cam.K)
    gt = max(world.overlap(cam, c, grid=(16, 9)) for c in
             (world.crowd_cameras()[int(p[1:])] for p in store.photo_ids()))
    if r.status == NO_OVERLAP:
        assert gt < 0.1, gt
    if gt >= 0.33:
        assert r.status != NO_OVERLAP


def test_weak_links_never_give_a_final_answer(scene):
    """No reliable F (min_f_inliers out of reach), weak links on (off by default): the weak links of
    the last try hold every photo
    that sees most of the view by ground truth, and what comes of them is no final answer. They are
    not all true: on this world photos that see none of the view also reach 15 inliers at ratio 0.9
    (up to 23 of 375 matches), which is why they may only lead Bob on."""
    store, view = scene["store"], scene["view"]
    planner = StepPlanner(store, {}, None, GuidanceConfig(min_f_inliers=100000, weak_f_inliers=15, weak_ratio=0.9))
    r = planner.step(view, scene["bob"].K)
    assert r.status == NO_SUPPORT and not r.final and r.point is None  # overlaps photos, weakly
    weak = set(r.extra["weak_links"])
    assert {f"p{j:03d}" for j in scene["near"]} <= weak, {p: _gt(scene, p) for p in weak}
    off = StepPlanner(store, {}, None, GuidanceConfig(min_f_inliers=100000, weak_f_inliers=0))
    assert off.step(view, scene["bob"].K).status == NO_OVERLAP
