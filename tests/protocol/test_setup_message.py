"""The message and keys of a shared guidance setup (GuidanceSetup; setup/ keys): a round trip,
refusals naming the field, tampered bytes refused, the claimed id is the builder's."""

from __future__ import annotations

import pytest

from peer.net.wire import claimed, reject_sender
from protocol import ProtocolError, decode, encode, keys, seal, session_key, unseal
from protocol.limits import MAX_SETUP_BYTES
from protocol.messages import GuidanceSetup

H = "0123456789abcdef"


def _setup(**kw) -> GuidanceSetup:
    base = dict(request_id="r1", builder="ann", photo_id="bob.p01", fingerprint=H, config=H, body=b"\x81\x01\x02",
                target=(10.5, 20.0), setup_s=3.5, timestamp=1.0)
    base.update(kw)
    return GuidanceSetup(**base)


def test_round_trip_and_tampering() -> None:
    m = _setup()
    got = decode(encode(m))
    assert isinstance(got, GuidanceSetup)
    assert (got.request_id, got.builder, got.photo_id, got.fingerprint, got.config, got.body, got.target,
            got.setup_s) == ("r1", "ann", "bob.p01", H, H, b"\x81\x01\x02", (10.5, 20.0), 3.5)
    assert decode(encode(_setup(target=None))).target is None
    k = session_key("s", "secret")
    sealed = bytearray(seal(k, m))
    sealed[len(sealed) // 2] ^= 1
    with pytest.raises(ProtocolError):
        unseal(k, bytes(sealed))


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"photo_id": "nodot"}, "photo_id"),
        ({"builder": "a.b"}, "builder"),
        ({"fingerprint": "XYZ"}, "fingerprint"),
        ({"config": "not hex"}, "config"),
        ({"body": b"x" * (MAX_SETUP_BYTES + 1)}, "body"),
        ({"target": (1.0, float("nan"))}, "target"),
        ({"setup_s": float("inf")}, "setup_s"),
    ],
)
def test_malformed_ones_are_refused_naming_the_field(kw, field) -> None:
    with pytest.raises(ProtocolError, match=field):
        _setup(**kw)


def test_keys_and_the_claimed_id() -> None:
    key = keys.setup("s", "r1", "ann")
    assert key == "havealook/s/setup/r1/ann"
    assert keys.parse(key, "s") == ("setup", ["r1", "ann"])
    assert keys.setups("s") == "havealook/s/setup/*/*" and keys.setups("s", "r1") == "havealook/s/setup/r1/*"
    assert keys.setups_by("s", "ann") == "havealook/s/setup/*/ann"
    with pytest.raises(ProtocolError):
        keys.parse("havealook/s/setup/r1", "s")  # the builder's id is part of the key
    # the signer of a setup speaks for its builder (the wire binds that id to its key)
    assert claimed("setup", _setup(), ["r1", "ann"]) == "ann"
    assert reject_sender(key) == "ann"
