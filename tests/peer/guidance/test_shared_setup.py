"""Set up once, share it (peer.guidance.shared_setup): a session built on a setup computed by
another session, sent as bytes and installed, takes exactly the steps of one that computed its
own (same answers, same outcome) on a synthetic world, and so does one given the photo-photo F's of
earlier sessions; a setup that does not fit is refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from peer.config import GuidanceConfig
from peer.features import extract_features
from peer.guidance import GuidanceSession
from peer.guidance.shared_setup import (
    SetupRejected,
    config_digest,
    decode_setup,
    encode_setup,
    export_setup,
)
from simulations.pairs import face_point
from simulations.rotating import yaw_pitch
from simulations.world import jpeg_round_trip, make_world

MAX = 1 << 20


@pytest.fixture(scope="module")
def urban():
    from sofa_store import Store, StoreConfig

    world = make_world("urban3", 0)
    cams = world.crowd_cameras()
    # the photos nearest I_d (camera 3) and those nearest Bob's seat (camera 132): the target is
    # carried from the first to the second, and Bob's first view needs an intermediate point
    near_d = sorted(range(len(cams)), key=lambda i: np.linalg.norm(cams[i].center - cams[3].center))
    near_b = sorted(range(len(cams)), key=lambda i: np.linalg.norm(cams[i].center - cams[132].center))
    ids = sorted(set(near_d[:6] + near_b[1:16]) - {132})
    store = Store(":memory:", StoreConfig(min_photos_to_build=len(ids)))
    for i in ids:
        img, cam = world.photo(i)
        store.add_photo(f"p{i:04d}", extract_features(img), K=cam.K)
    _, cam_d = world.photo(3)
    X = world.point_at(cam_d, np.array([cam_d.width / 2.0, cam_d.height / 2.0]))
    yield {"world": world, "store": store, "X": X, "bob": face_point(cams[132], X)}
    store.close()


def _frames(urban, turns: list[float]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Bob's views, turned ``turns`` degrees from facing the target, with their K."""
    out = []
    for deg in turns:
        cam = urban["bob"].rotated(yaw_pitch(deg))
        out.append((jpeg_round_trip(urban["world"].render(cam, index=10_000).image, 88), cam.K))
    return out


def _answers(s: GuidanceSession) -> list[dict]:
    """Every step's answer without its timings."""
    drop = {"step_s", "setup_s"}
    return [{k: v for k, v in r.to_json().items() if k not in drop} for r in s.steps]


def _run(store, frames, setup=None, pairs=None) -> GuidanceSession:
    s = GuidanceSession(store, None, frames[0][1], "p0003", setup=setup, pairs=pairs)
    for img, K in frames:
        s.capture(img, K=K)
    return s


def test_a_shared_setup_gives_the_same_steps_as_a_local_one(urban):
    store = urban["store"].snapshot()
    frames = _frames(urban, [70.0, 35.0, 5.0])
    local = _run(store, frames)
    builder = GuidanceSession(store, None, frames[0][1], "p0003")
    sent = encode_setup(export_setup(builder))
    got = decode_setup(sent, MAX)
    assert got.photos == builder.setup_photos > 0 and len(got.located) > 1
    shared = _run(store, frames, setup=got)
    assert _answers(shared) == _answers(local)
    assert shared.outcome == local.outcome
    assert shared.setup_photos == local.setup_photos
    # the carrier the steps carried on is the same, in the same order
    a, b = shared._carrier, local._carrier
    assert list(a.located) == list(b.located) and a.tried == b.tried
    for p in a.located:
        assert np.array_equal(a.located[p][0].point, b.located[p][0].point) and a.located[p][1] == b.located[p][1]
    # three steps, the first an intermediate point, the last a confirmed success
    assert [r.status for r in local.steps][0] == "intermediate" and local.outcome == "success"
    # a round trip of the wire form is exact
    assert encode_setup(decode_setup(sent, MAX)) == sent
    # the photo-photo F's of those sessions, handed to the next one (a responder's cache): same steps
    pairs = dict(local._photos._photo_pairs)
    assert pairs
    assert _answers(_run(store, frames, setup=got, pairs=pairs)) == _answers(local)


def test_a_setup_that_does_not_fit_is_refused(urban):
    store = urban["store"].snapshot()
    frames = _frames(urban, [50.0])
    s = export_setup(GuidanceSession(store, None, frames[0][1], "p0003"))
    with pytest.raises(SetupRejected, match="target"):
        GuidanceSession(store, None, None, "p0003", target=(10.0, 20.0), setup=s)
    with pytest.raises(SetupRejected, match="first photos"):
        GuidanceSession(store, None, None, "p0003", setup=dataclasses.replace(s, ids=tuple(reversed(s.ids))))
    with pytest.raises(SetupRejected, match="not in this store"):
        GuidanceSession(store, None, None, "p0003", setup=dataclasses.replace(s, ids=s.ids + ("p9999",)))
    data = encode_setup(s)
    with pytest.raises(SetupRejected):
        decode_setup(data[:-3], MAX)
    with pytest.raises(SetupRejected, match="bytes"):
        decode_setup(data, len(data) - 1)
    assert config_digest(GuidanceConfig()) != config_digest(GuidanceConfig(max_steps=3))
