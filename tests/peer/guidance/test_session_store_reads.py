"""A guidance session reads the store only through its public query methods (and its vocabulary
``tree``), so a read-only view of the store with just those serves it: the same answers as the
store itself. The planner is built by its own constructor and owned by the session."""

from __future__ import annotations

import json

import numpy as np
import pytest

from peer.features import extract_features, read_image
from peer.guidance import GuidanceSession
from peer.guidance.photos import SessionPhotos
from peer.guidance.planner import StepPlanner

pytestmark = pytest.mark.realdata
STORE_PHOTOS = ("0008.jpg", "0009.jpg", "0010.jpg", "0012.jpg", "0013.jpg", "0024.jpg")
W, H = 614, 408
X0, Y0 = 922, 308  # Bob's view initial.jpg is 0011.jpg[308:716, 922:1536]
DEST_OFFSET = np.array([0.0, 432.0])  # destination.jpg is 0012.jpg[432:840, 0:614]
QUERIES = ("photo_ids", "features", "photo_K", "words_of", "quantize", "ranks", "rank_of", "photos_with_word",
           "words_near", "correspondences", "tree")


class ReadView:
    """Only the store's query methods guidance may call; records which it called."""

    def __init__(self, store) -> None:
        self._store, self.used = store, set()

    def __getattr__(self, name: str):
        if name not in QUERIES:
            raise AttributeError(f"guidance read store.{name}")
        self.used.add(name)
        return getattr(self._store, name)


@pytest.fixture(scope="module")
def world(shared_data):
    from sofa_store import Store, StoreConfig

    hj = shared_data / "herz-jesus-p25"
    case_dir = hj / "guide-cases" / "case_00"
    store = Store(":memory:", StoreConfig(min_photos_to_build=len(STORE_PHOTOS)))
    for name in STORE_PHOTOS:
        store.add_photo(name, extract_features(read_image(hj / "images" / name)))
    full = read_image(hj / "images" / "0011.jpg")
    yield {
        "store": store,
        "case": json.loads((case_dir / "case.json").read_text()),
        "view": np.ascontiguousarray(full[Y0:Y0 + H, X0:X0 + W]),
        "dest": read_image(case_dir / "destination.jpg"),
    }
    store.close()


@pytest.mark.parametrize("by_id", [False, True])
def test_a_read_view_of_the_store_gives_the_same_answer(world, by_id):
    tgt = np.array(world["case"]["target"]) + (DEST_OFFSET if by_id else 0.0)
    dest = "0012.jpg" if by_id else world["dest"]
    view = ReadView(world["store"])
    got = GuidanceSession(view, world["view"], None, dest, tgt).step_result.to_json()
    want = GuidanceSession(world["store"], world["view"], None, dest, tgt).step_result.to_json()
    for k in ("step_s", "setup_s"):
        got.pop(k), want.pop(k)
    assert got == want and got["final"]
    assert {"photo_ids", "features", "words_of", "quantize", "rank_of"} <= view.used


def test_the_session_owns_a_planner_built_by_its_constructor(world):
    s = GuidanceSession(world["store"], world["view"], None, world["dest"], tuple(world["case"]["target"]))
    assert isinstance(s.planner, StepPlanner) and s.planner.photos is s._photos
    assert s.planner.target_points and s.planner.target_ranks is not None
    bare = StepPlanner(world["store"], {}, None)
    assert isinstance(bare.photos, SessionPhotos) and bare.target_points == {} and not bare.carried_on
    bare.retarget({"0012.jpg": (np.zeros(2), 1.0)}, carried_on=["0012.jpg"])
    assert set(bare.target_points) == {"0012.jpg"} and bare.carried_on == {"0012.jpg"}
