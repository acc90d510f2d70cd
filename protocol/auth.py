"""Session membership: every message carries an HMAC-SHA256 tag keyed by the session's join secret.

Wire form of a signed message: MAGIC (4 bytes) + tag (32 bytes) + payload. The key is derived from
the secret AND the session name, so a message of one session never verifies in another. Tags are
compared in constant time. A missing, short or wrong tag raises ProtocolError (the peer logs it and
drops the message; nothing is stored). No replay protection: a recorded message can be re-sent,
which is harmless here because ingesting is idempotent.
"""

from __future__ import annotations

import hashlib
import hmac

from protocol.codec import decode, encode
from protocol.errors import ProtocolError
from protocol.keys import validate_id
from protocol.limits import MAX_MESSAGE_BYTES
from protocol.messages import Message

MAGIC = b"HAL1"  # marks a signed Have-a-Look message, version 1 of the envelope
TAG_BYTES = 32  # HMAC-SHA256


def session_key(session: str, secret: str | bytes) -> bytes:
    """The HMAC key of a session: HMAC-SHA256(secret, "havealook/session/<session>")."""
    validate_id(session, "session")
    if isinstance(secret, str):
        secret = secret.encode("utf-8")
    if not secret:
        raise ProtocolError("the session secret must not be empty")
    return hmac.new(secret, b"havealook/session/" + session.encode(), hashlib.sha256).digest()


def sign(key: bytes, payload: bytes) -> bytes:
    """MAGIC + HMAC tag + payload."""
    return MAGIC + hmac.new(key, payload, hashlib.sha256).digest() + payload


def verify(key: bytes, data: bytes) -> bytes:
    """The payload of a signed message, or ProtocolError if the tag is missing or wrong."""
    data = bytes(data)
    if len(data) > MAX_MESSAGE_BYTES + len(MAGIC) + TAG_BYTES:
        raise ProtocolError(f"signed message is {len(data)} bytes, limit {MAX_MESSAGE_BYTES}")
    if len(data) < len(MAGIC) + TAG_BYTES or not data.startswith(MAGIC):
        raise ProtocolError("message has no authentication tag")
    tag, payload = data[len(MAGIC) : len(MAGIC) + TAG_BYTES], data[len(MAGIC) + TAG_BYTES :]
    expected = hmac.new(key, payload, hashlib.sha256).digest()
    if not hmac.compare_digest(tag, expected):
        raise ProtocolError("authentication failed: wrong session secret or tampered message")
    return payload


def seal(key: bytes, msg: Message) -> bytes:
    """Encode and sign a message."""
    return sign(key, encode(msg))


def unseal(key: bytes, data: bytes) -> Message:
    """Verify then decode a message (authentication first: unauthenticated bytes are never parsed)."""
    return decode(verify(key, data))
