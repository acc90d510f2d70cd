"""protocol.codec: every message round-trips exactly; anything malformed, unknown or too large
raises ProtocolError with a message naming the problem."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from protocol import (
    PROTOCOL_VERSION,
    Cancelled,
    GuidanceDone,
    GuidanceUpdate,
    LookRequest,
    PeerInfo,
    PhotoFeatures,
    PhotoPublished,
    ProtocolError,
    decode,
    encode,
    limits,
)
from protocol.codec import ARRAY_EXT

NAN6 = np.full(6, np.nan, np.float32).tobytes()
JPEG = b"\xff\xd8\xff\xe0" + bytes(range(256)) * 4 + b"\xff\xd9"


def _features(n: int = 50, seed: int = 0, half: bool = True) -> PhotoFeatures:
    rng = np.random.default_rng(seed)
    f = np.float16 if half else np.float32
    return PhotoFeatures(
        peer_id="alice",
        photo_id="p-007",
        width=1280,
        height=720,
        keypoints=(rng.random((n, 2)) * [1280, 720]).astype(np.float32),
        descriptors=rng.integers(0, 256, (n, 128), dtype=np.uint8),
        scales=(rng.random(n) * 30).astype(f),
        angles=(rng.random(n) * 360).astype(f),
        K=np.array([[1000.0, 0, 640], [0, 1000, 360], [0, 0, 1]]),
        timestamp=1.5,
        meta={"seat": 3, "scene": "urban1"},
    )


def _all_messages() -> list:
    return [
        PeerInfo("alice", name="Alice", photos=3, photo_ids=("a", "b-2", "c"), source="world",
                 can_answer=True, timestamp=2.0),
        PeerInfo("carl", photo_ids=("c1",), held=("alice.a", "bob.x-1")),
        PhotoPublished("alice", "p-007", 1280, 720, JPEG, K=np.eye(3), timestamp=3.0),
        PhotoPublished("bob", "x", 10, 10, JPEG),
        _features(),
        _features(0),
        LookRequest("r1", "alice", "alice.p-007", target=(100.5, 200.0), timestamp=4.0),
        LookRequest("r2", "alice", "bob.x"),
        GuidanceUpdate("r1", "bob", "intermediate", 2, direction=(0.6, -0.8), rotation_deg=12.5,
                       centred=False, point=(1500.0, -20.0), confidence=0.7, overlay_jpeg=JPEG,
                       timestamp=5.0),
        GuidanceUpdate("r1", "carol", "no overlapping photo", 0),
        GuidanceDone("r1", "bob", "success", steps=3, centred=True, support=("a.1", "b.2"), detail="ok"),
        Cancelled("r1", "alice", reason="found it"),
    ]


def _fields_equal(a, b) -> None:
    assert type(a) is type(b)
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y, name


@pytest.mark.parametrize("msg", _all_messages(), ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(msg) -> None:
    data = encode(msg)
    assert isinstance(data, bytes)
    _fields_equal(msg, decode(data))


def test_features_are_compact() -> None:
    n = 2000
    data = encode(_features(n))
    # 128 B descriptor + 8 B keypoint + 2+2 B scale/angle per feature, plus a small header
    assert len(data) < n * 140 + 2000
    assert len(data) >= n * 140


def test_arrays_decoded_writable_and_native() -> None:
    d = decode(encode(_features()))
    d.keypoints[0, 0] = 1.0  # a copy, not a view into the message buffer
    assert d.keypoints.dtype == np.float32 and d.descriptors.dtype == np.uint8


def _raw(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _ext(dtype: str, shape, raw: bytes) -> msgpack.ExtType:
    return msgpack.ExtType(ARRAY_EXT, _raw([dtype, shape, raw]))


def _photo_body(**over):
    body = {"peer_id": "a", "photo_id": "b", "width": 4, "height": 4, "jpeg": JPEG, "K": None,
            "timestamp": 0.0}
    body.update(over)
    return {"v": PROTOCOL_VERSION, "k": "photo", "m": body}


def _feat_body(n=3, **over):
    body = {
        "peer_id": "a", "photo_id": "b", "width": 4, "height": 4,
        "keypoints": _ext("float32", [n, 2], bytes(8 * n)),
        "descriptors": _ext("uint8", [n, 128], bytes(128 * n)),
        "scales": _ext("float16", [n], bytes(2 * n)),
        "angles": _ext("float16", [n], bytes(2 * n)),
    }
    body.update(over)
    return {"v": PROTOCOL_VERSION, "k": "features", "m": body}


BAD = {
    "empty": b"",
    "not msgpack": b"\xc1\xc1\xc1",
    "truncated": encode(_features())[:-10],
    "trailing bytes": encode(PeerInfo("a")) + b"\x00",
    "not a map": _raw([1, 2, 3]),
    "extra top key": _raw({"v": PROTOCOL_VERSION, "k": "peer_info", "m": {"peer_id": "a"}, "x": 1}),
    "wrong version": _raw({"v": PROTOCOL_VERSION + 1, "k": "peer_info", "m": {"peer_id": "a"}}),
    "unknown kind": _raw({"v": PROTOCOL_VERSION, "k": "pickle", "m": {}}),
    "missing field": _raw({"v": PROTOCOL_VERSION, "k": "look", "m": {"request_id": "r"}}),
    "unknown field": _raw(_photo_body(evil=1)),
    "bad id": _raw(_photo_body(peer_id="a/b")),
    "wildcard id": _raw(_photo_body(photo_id="**")),
    "negative width": _raw(_photo_body(width=-1)),
    "huge width": _raw(_photo_body(width=limits.MAX_IMAGE_SIDE + 1)),
    "bool as int": _raw(_photo_body(width=True)),
    "not a jpeg": _raw(_photo_body(jpeg=b"GIF89a....")),
    "string jpeg": _raw(_photo_body(jpeg="\xff\xd8")),
    "nan timestamp": _raw(_photo_body(timestamp=float("nan"))),
    "K wrong shape": _raw(_photo_body(K=_ext("float64", [2, 2], bytes(32)))),
    "unknown ext": _raw(_photo_body(K=msgpack.ExtType(42, b"x"))),
    "object dtype": _raw(_photo_body(K=_ext("object", [3, 3], bytes(72)))),
    "array size mismatch": _raw(_photo_body(K=_ext("float64", [3, 3], bytes(71)))),
    "array negative shape": _raw(_photo_body(K=_ext("float64", [-3, 3], bytes(72)))),
    "array too many dims": _raw(_photo_body(K=_ext("float64", [1, 1, 1, 3, 3], bytes(72)))),
    "array huge claim": _raw(_photo_body(K=_ext("float64", [10**9, 10**9], bytes(8)))),
    "descriptors wrong dtype": _raw(_feat_body(descriptors=_ext("float32", [3, 128], bytes(4 * 384)))),
    "descriptors wrong count": _raw(_feat_body(descriptors=_ext("uint8", [4, 128], bytes(512)))),
    "keypoints 3 columns": _raw(_feat_body(keypoints=_ext("float32", [3, 3], bytes(36)))),
    "nan keypoints": _raw(_feat_body(keypoints=_ext("float32", [3, 2], NAN6))),
    "too many features": _raw(_feat_body(
        n=limits.MAX_FEATURES + 1,
        descriptors=_ext("uint8", [limits.MAX_FEATURES + 1, 128], b""),
    )),
    "look bad global id": _raw({"v": PROTOCOL_VERSION, "k": "look",
                                "m": {"request_id": "r", "requester": "a", "photo_id": "nodot"}}),
    "target not a pair": _raw({"v": PROTOCOL_VERSION, "k": "look",
                               "m": {"request_id": "r", "requester": "a", "photo_id": "a.b", "target": [1]}}),
    "overlay too big": _raw({"v": PROTOCOL_VERSION, "k": "update", "m": {
        "request_id": "r", "responder": "b", "state": "ok", "step": 0,
        "overlay_jpeg": bytes(limits.MAX_OVERLAY_BYTES + 1)}}),
    "long reason": _raw({"v": PROTOCOL_VERSION, "k": "cancel", "m": {
        "request_id": "r", "requester": "a", "reason": "x" * (limits.MAX_STRING + 1)}}),
    "meta nested": _raw(_feat_body(meta={"a": {"b": 1}})),
    "bad photo id in info": _raw({"v": PROTOCOL_VERSION, "k": "peer_info",
                                  "m": {"peer_id": "a", "photo_ids": ["ok", "../x"]}}),
    "non-str map key": _raw({"v": PROTOCOL_VERSION, "k": "peer_info", "m": {1: "a"}}),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_malformed_raises_protocol_error(name: str) -> None:
    with pytest.raises(ProtocolError) as info:
        decode(BAD[name])
    assert str(info.value)  # a message saying what is wrong


def test_oversized_message_refused_before_parsing() -> None:
    with pytest.raises(ProtocolError, match="limit"):
        decode(b"\x00" * (limits.MAX_MESSAGE_BYTES + 1))


def test_error_names_the_field() -> None:
    with pytest.raises(ProtocolError, match="descriptors"):
        decode(BAD["descriptors wrong dtype"])
    with pytest.raises(ProtocolError, match="version"):
        decode(BAD["wrong version"])
    with pytest.raises(ProtocolError, match="unknown message kind"):
        decode(BAD["unknown kind"])


def test_invalid_messages_cannot_be_built_locally() -> None:
    with pytest.raises(ProtocolError, match="peer_id"):
        PeerInfo("bad id with spaces")
    for bad in (("alice",), ("a.b.c",), ("a/b.c",), "alice.a", (3,)):
        with pytest.raises(ProtocolError):
            PeerInfo("carl", held=bad)
    with pytest.raises(ProtocolError, match="keypoints"):
        PhotoFeatures("a", "b", 4, 4, np.zeros((2, 2), np.float64), np.zeros((2, 128), np.uint8),
                      np.zeros(2, np.float32), np.zeros(2, np.float32))
    with pytest.raises(ProtocolError):
        encode("not a message")  # type: ignore[arg-type]


def test_protocol_error_is_value_error() -> None:
    assert issubclass(ProtocolError, ValueError)
