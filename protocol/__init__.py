"""Wire protocol: message dataclasses, msgpack codec, authentication, key expressions.

Pure: no zenoh, cv2 or sqlite here.
"""

from protocol import keys, limits
from protocol.auth import Envelope, ReplayGuard, Sealer, open_envelope, seal, session_key, sign, unseal, verify
from protocol.codec import decode, encode
from protocol.errors import ProtocolError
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
