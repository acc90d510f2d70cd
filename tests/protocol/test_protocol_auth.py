"""protocol.auth: HMAC-SHA256 per session; wrong, missing or tampered tags are refused."""

from __future__ import annotations

import pytest

from protocol import LookRequest, PeerInfo, ProtocolError, encode, seal, session_key, sign, unseal, verify
from protocol.auth import MAGIC, TAG_BYTES


def test_seal_unseal_round_trip() -> None:
    key = session_key("party", "s3cret")
    msg = LookRequest("r1", "alice", "alice.p1", target=(10.0, 20.0))
    assert unseal(key, seal(key, msg)) == msg


def test_wrong_secret_rejected() -> None:
    data = seal(session_key("party", "s3cret"), PeerInfo("mallory"))
    with pytest.raises(ProtocolError, match="authentication failed"):
        unseal(session_key("party", "guess"), data)


def test_same_secret_other_session_rejected() -> None:
    data = seal(session_key("party", "s3cret"), PeerInfo("alice"))
    with pytest.raises(ProtocolError, match="authentication failed"):
        unseal(session_key("other", "s3cret"), data)


def test_missing_tag_rejected() -> None:
    key = session_key("party", "s3cret")
    with pytest.raises(ProtocolError, match="no authentication tag"):
        unseal(key, encode(PeerInfo("alice")))  # unsigned payload
    with pytest.raises(ProtocolError, match="no authentication tag"):
        verify(key, MAGIC + b"\x00" * (TAG_BYTES - 1))


@pytest.mark.parametrize("where", [0, 5, 40, -1])
def test_any_flipped_byte_rejected(where: int) -> None:
    key = session_key("party", "s3cret")
    data = bytearray(seal(key, PeerInfo("alice", name="Alice")))
    data[where] ^= 0x01
    with pytest.raises(ProtocolError):
        unseal(key, bytes(data))


def test_tag_checked_before_parsing() -> None:
    key = session_key("party", "s3cret")
    garbage = b"\xc1" * 50
    with pytest.raises(ProtocolError, match="authentication"):
        verify(key, sign(session_key("party", "other"), garbage))
    # correctly signed garbage passes authentication but fails decoding, still ProtocolError
    assert verify(key, sign(key, garbage)) == garbage
    with pytest.raises(ProtocolError, match="malformed"):
        unseal(key, sign(key, garbage))


def test_empty_secret_and_bad_session_refused() -> None:
    with pytest.raises(ProtocolError, match="secret"):
        session_key("party", "")
    with pytest.raises(ProtocolError, match="session"):
        session_key("a/b", "x")


def test_key_depends_on_secret_and_session() -> None:
    keys = {session_key(s, k) for s in ("a", "b") for k in ("x", "y")}
    assert len(keys) == 4
