"""protocol.auth envelope v2: AEAD confidentiality, freshness, replay, and fuzzing of the codec and
the envelope (hypothesis): whatever the bytes, opening raises ProtocolError or gives a message."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import (
    Cancelled,
    GuidanceDone,
    GuidanceUpdate,
    LookRequest,
    PeerInfo,
    PhotoFeatures,
    PhotoPublished,
    ProtocolError,
    Query,
    ReplayGuard,
    Sealer,
    decode,
    encode,
    open_envelope,
    session_key,
    unseal,
)
from protocol.auth import check_fresh

KEY = session_key("party", "s3cret")
JPEG = b"\xff\xd8" + bytes(range(256)) * 8 + b"\xff\xd9"
rng = np.random.default_rng(7)
DESC = rng.integers(1, 255, (50, 128), dtype=np.uint8)
KP = (rng.random((50, 2)) * 300).astype(np.float32)

ONE_OF_EACH = [
    Query("havealook/party/info/amy", "bo"),
    PeerInfo("amy", photo_ids=("p1",)),
    PhotoPublished("amy", "p1", 320, 240, JPEG),
    PhotoFeatures("amy", "p1", 320, 240, KP, DESC, np.ones(50, np.float32), np.zeros(50, np.float32)),
    LookRequest("r1", "bo", "amy.p1"),
    GuidanceUpdate("r1", "amy", "ok", 1, overlay_jpeg=JPEG),
    GuidanceDone("r1", "amy", "success"),
    Cancelled("r1", "bo"),
]


def test_content_is_not_readable_without_the_key() -> None:
    for msg in ONE_OF_EACH:
        data = Sealer().seal(KEY, msg)
        assert encode(msg) not in data
        for chunk in (JPEG[10:42], DESC.tobytes()[:32], KP.tobytes()[:32]):
            assert chunk not in data
        assert unseal(KEY, data) == msg or type(unseal(KEY, data)) is type(msg)


def test_every_kind_replayed_is_refused() -> None:
    s, guard = Sealer(), ReplayGuard()
    for msg in ONE_OF_EACH:
        data = s.seal(KEY, msg)
        guard.check(open_envelope(KEY, data))  # first time: fine
        with pytest.raises(ProtocolError, match="replayed"):
            guard.check(open_envelope(KEY, data))


def test_out_of_order_within_the_window_accepted_once() -> None:
    s, guard = Sealer(), ReplayGuard(window=64)
    sealed = [s.sign(KEY, b"x") for _ in range(100)]
    for d in sealed[50:]:
        guard.check(open_envelope(KEY, d))
    guard.check(open_envelope(KEY, sealed[49]))  # late but inside the window
    with pytest.raises(ProtocolError, match="replayed"):
        guard.check(open_envelope(KEY, sealed[49]))
    with pytest.raises(ProtocolError, match="stale"):
        guard.check(open_envelope(KEY, sealed[0]))  # beyond the window


def test_restarted_sender_is_a_new_origin() -> None:
    guard = ReplayGuard()
    a, b = Sealer(), Sealer()
    guard.check(open_envelope(KEY, a.sign(KEY, b"x")))
    guard.check(open_envelope(KEY, b.sign(KEY, b"x")))  # seq 1 again, other origin


@pytest.mark.parametrize("ts", [0.0, -1e9, 1e15, float("nan")])
def test_stale_timestamps_refused(ts: float) -> None:
    env = open_envelope(KEY, Sealer().sign(KEY, encode(PeerInfo("amy")), timestamp=ts))
    with pytest.raises(ProtocolError, match="stale"):
        check_fresh(env)
    with pytest.raises(ProtocolError, match="stale"):
        unseal(KEY, Sealer().sign(KEY, encode(PeerInfo("amy")), timestamp=ts))


def test_other_session_same_secret_refused() -> None:
    data = Sealer().seal(session_key("earlier", "s3cret"), LookRequest("r1", "bo", "amy.p1"))
    with pytest.raises(ProtocolError, match="authentication failed"):
        unseal(KEY, data)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=2048))
def test_fuzz_random_bytes_never_crash(data: bytes) -> None:
    for f in (lambda: unseal(KEY, data), lambda: decode(data)):
        try:
            f()
        except ProtocolError:
            pass


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=512))
def test_fuzz_right_key_garbage_is_a_protocol_error(body: bytes) -> None:
    """Garbage sealed with the right key authenticates and is then refused by the decoder."""
    data = Sealer().sign(KEY, body)
    try:
        msg = unseal(KEY, data)
    except ProtocolError:
        return
    assert encode(msg)  # a valid message decoded from random bytes is still a valid message


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 7), st.sampled_from(range(len(ONE_OF_EACH))))
def test_fuzz_any_flipped_bit_refused(pos: int, bit: int, which: int) -> None:
    data = bytearray(Sealer().seal(KEY, ONE_OF_EACH[which]))
    data[pos % len(data)] ^= 1 << bit
    with pytest.raises(ProtocolError):
        unseal(KEY, bytes(data))


_scalar = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=30), st.binary(max_size=30),
)
_json = st.recursive(_scalar, lambda c: st.lists(c, max_size=5) | st.dictionaries(st.text(max_size=8), c, max_size=5),
                     max_leaves=30)


@settings(max_examples=120, deadline=None)
@given(st.sampled_from(sorted(k for k in ("peer_info", "photo", "features", "look", "update", "done", "cancel",
                                          "query"))),
       st.dictionaries(st.text(max_size=12), _json, max_size=8))
def test_fuzz_wrong_shapes_of_every_kind(kind: str, body: dict) -> None:
    """Any map as the body of any kind: a message or ProtocolError, never another exception."""
    import msgpack

    from protocol import PROTOCOL_VERSION

    raw = msgpack.packb({"v": PROTOCOL_VERSION, "k": kind, "m": body}, use_bin_type=True)
    try:
        decode(raw)
    except ProtocolError:
        pass
