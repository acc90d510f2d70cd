"""Wire protocol: message dataclasses, msgpack codec, authentication, key expressions.

Pure: no zenoh, cv2 or sqlite here.
"""

from protocol import keys, limits
from protocol.auth import (
    Envelope,
    ReplayGuard,
    Sealer,
    check_signature,
    open_envelope,
    seal,
    session_key,
    sign,
    unseal,
    verify,
)
from protocol.codec import decode, encode
from protocol.errors import ProtocolError
from protocol.identity import Identity, Pins, load_or_create
from protocol.messages import (
    MESSAGE_TYPES,
    PROTOCOL_VERSION,
    Cancelled,
    GuidanceDone,
    GuidanceUpdate,
    LookRequest,
    Message,
    PeerInfo,
    PhotoFeatures,
    PhotoPublished,
    Query,
)

__all__ = [
    "Envelope",
    "Identity",
    "Pins",
    "check_signature",
    "load_or_create",
    "Query",
    "ReplayGuard",
    "Sealer",
    "open_envelope",
    "MESSAGE_TYPES",
    "PROTOCOL_VERSION",
    "Cancelled",
    "GuidanceDone",
    "GuidanceUpdate",
    "LookRequest",
    "Message",
    "PeerInfo",
    "PhotoFeatures",
    "PhotoPublished",
    "ProtocolError",
    "decode",
    "encode",
    "keys",
    "limits",
    "seal",
    "session_key",
    "sign",
    "unseal",
    "verify",
]
