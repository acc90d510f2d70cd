"""Signatures inside the envelope and the binding of ids to keys (protocol.identity, protocol.auth)."""

from __future__ import annotations

import os
import time

import pytest
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

from protocol import Identity, Pins, ProtocolError, Sealer, check_signature, open_envelope, session_key, verify
from protocol.auth import HEADER, MAGIC, signed_data

KEY = session_key("s1", "secret")


def _reseal(key: bytes, origin: bytes, seq: int, ts: float, signer: bytes, sig: bytes, body: bytes) -> bytes:
    """What a member can build by hand: any plaintext, sealed with the session key."""
    nonce = os.urandom(12)
    plain = HEADER.pack(origin, seq, ts) + signer + sig + body
    return MAGIC + nonce + ChaCha20Poly1305(key).encrypt(nonce, plain, MAGIC)


def test_signed_message_verifies_and_names_its_signer() -> None:
    ident = Identity()
    data = Sealer(identity=ident).sign(KEY, b"body")
    env = open_envelope(KEY, data)
    assert env.signer == ident.public and len(env.signature) == 64
    check_signature(KEY, env)
    assert verify(KEY, data) == b"body"


def test_another_members_key_named_with_its_own_signature_fails() -> None:
    """A member names amy's public key but can only sign with its own: the signature fails."""
    amy, mal = Identity(), Identity()
    ts = time.time()
    sig = mal.sign(signed_data(KEY, b"o" * 8, 1, ts, amy.public, b"body"))
    with pytest.raises(ProtocolError, match="signature"):
        verify(KEY, _reseal(KEY, b"o" * 8, 1, ts, amy.public, sig, b"body"))


def test_changed_body_header_or_session_fails() -> None:
    """amy's signature does not cover another body, sequence or session (a member of two sessions
    re-sealing amy's message for the other one)."""
    amy = Identity()
    ts = time.time()
    sig = amy.sign(signed_data(KEY, b"o" * 8, 1, ts, amy.public, b"body"))
    assert verify(KEY, _reseal(KEY, b"o" * 8, 1, ts, amy.public, sig, b"body")) == b"body"
    other = session_key("s2", "secret")
    for data, key in (
        (_reseal(KEY, b"o" * 8, 1, ts, amy.public, sig, b"bodY"), KEY),
        (_reseal(KEY, b"o" * 8, 2, ts, amy.public, sig, b"body"), KEY),
        (_reseal(KEY, b"o" * 8, 1, ts + 1, amy.public, sig, b"body"), KEY),
        (_reseal(other, b"o" * 8, 1, ts, amy.public, sig, b"body"), other),
    ):
        with pytest.raises(ProtocolError, match="signature"):
            verify(key, data)


def test_pins_first_seen_then_fixed() -> None:
    a, b = Identity(), Identity()
    pins = Pins(max_pins=2)
    assert not pins.known(a.public)
    pins.pin("amy", a.public)
    pins.pin("amy", a.public)  # the same key again: fine
    assert pins.known(a.public) and pins.get("amy") == a.public
    with pytest.raises(ProtocolError, match="another member's id"):
        pins.pin("amy", b.public)
    with pytest.raises(ProtocolError, match="another member's id"):
        pins.check("amy", b.public)
    pins.pin("bo", b.public)
    pins.pin("cy", b.public)  # bounded: amy (least recently used) forgotten
    assert pins.get("amy") is None and not pins.known(a.public) and pins.known(b.public)


def test_an_older_envelope_says_so() -> None:
    """A peer of the previous version (envelope HAL2, unsigned) is told apart from junk."""
    with pytest.raises(ProtocolError, match="older havealook"):
        open_envelope(KEY, b"HAL2" + os.urandom(120))
