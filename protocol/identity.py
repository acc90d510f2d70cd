"""A member's identity: its own Ed25519 signing key, and the binding of peer ids to public keys.

Every sealed message carries its sender's 32-byte public key and an Ed25519 signature (inside
the AEAD envelope, see protocol.auth); a receiver binds each peer id to the first public key
whose signed message it accepted under that id, and from then on accepts that id from that key
only (``Pins``: first seen, then fixed for the receiver's run).

Why first-seen-then-fixed and not ids derived from the key: a peer's id is a name people type
(``--id alice``) and it is inside every key expression and every global photo id
("alice.p00") of every replica; an id derived from the key would change all of them. A peer keeps
its key beside its store (``<db>.key``, made on first run, 0600), so a peer restarted with its
store keeps its key and the others' pins still fit. What this does not stop: a member that speaks
first under an id nobody has heard yet owns that id for the receivers that heard it first (see
README, "A session across several machines").

Photos carry their publisher's own signature of their content (``sign_photo``; fields
PhotoFeatures.signer / .signature), stored with the photo and sent again with every copy a replica
serves: a relay's envelope says who relayed it, the content signature who published it. A receiver
takes a relayed photo only if that signature verifies under the key it has pinned for the publisher
id; a publisher it has never heard of is pinned from the signed content (trust on first use: the
first signed photo of an id a receiver sees, from the publisher or any relay, fixes its key there).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import stat
import struct
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from protocol.errors import ProtocolError

PUBLIC_BYTES = 32
SIGNATURE_BYTES = 64
PHOTO_CONTEXT = b"havealook photo content v1\x00"  # prefix of what a publisher signs (photo_statement)
MAX_PINS = 16384  # peer ids a receiver remembers the key of (least recently used dropped first)


class Identity:
    """An Ed25519 key pair (thread-safe: signing has no state)."""

    def __init__(self, private: Ed25519PrivateKey | None = None) -> None:
        self._private = private if private is not None else Ed25519PrivateKey.generate()
        pub = self._private.public_key()
        self.public = pub.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)

    def sign(self, data: bytes) -> bytes:
        """The 64-byte Ed25519 signature of ``data``."""
        return self._private.sign(data)

    def fingerprint(self) -> str:
        """Short hex of the public key, for logs and status (16 hex digits)."""
        return self.public[:8].hex()

    def private_pem(self) -> bytes:
        return self._private.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )


def verify_signature(public: bytes, signature: bytes, data: bytes) -> None:
    """ProtocolError unless ``signature`` is ``public``'s Ed25519 signature of ``data``."""
    try:
        Ed25519PublicKey.from_public_bytes(public).verify(signature, data)
    except (InvalidSignature, ValueError):
        raise ProtocolError("signature does not verify") from None


def load_or_create(path: str | os.PathLike) -> Identity:
    """The identity kept in ``path`` (PEM, PKCS8); created (mode 0600) when the file does not exist.
    ValueError (one line) when it is readable by others or is not an Ed25519 key."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        mode = p.stat().st_mode
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise ValueError(f"the key file {p} is readable by others (mode {mode & 0o777:o}); "
                             f"chmod 600 {p}") from None
        try:
            key = serialization.load_pem_private_key(p.read_bytes(), password=None)
        except ValueError as exc:
            raise ValueError(f"the key file {p} is not a usable key: {exc}") from None
        if not isinstance(key, Ed25519PrivateKey):
            raise ValueError(f"the key file {p} does not hold an Ed25519 key") from None
        return Identity(key)
    ident = Identity()
    with os.fdopen(fd, "wb") as f:
        f.write(ident.private_pem())
    return ident


def photo_statement(session: str, msg: Any) -> bytes:
    """What the publisher of a PhotoFeatures signs: PHOTO_CONTEXT + SHA-256 over the session, peer
    and photo ids, the size, the arrays as stored and sent (keypoints float32, descriptors uint8,
    scales and angles float16, K float64; little-endian), the timestamp and the meta (sorted JSON);
    each part length-prefixed. A copy rebuilt from a store gives the same statement."""
    h = hashlib.sha256()

    def part(b: bytes) -> None:
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)

    for text in (session, msg.peer_id, msg.photo_id, f"{int(msg.width)}x{int(msg.height)}"):
        part(text.encode())
    for a, dtype in ((msg.keypoints, "<f4"), (msg.descriptors, "u1"), (msg.scales, "<f2"), (msg.angles, "<f2")):
        part(np.ascontiguousarray(a, dtype=dtype).tobytes())
    part(b"" if msg.K is None else np.ascontiguousarray(msg.K, dtype="<f8").tobytes())
    part(struct.pack("<d", float(msg.timestamp)))
    part(json.dumps(msg.meta, sort_keys=True, separators=(",", ":")).encode())
    return PHOTO_CONTEXT + h.digest()


def sign_photo(identity: Identity, session: str, msg: Any) -> Any:
    """The PhotoFeatures ``msg`` with ``identity``'s signature of its content (signer, signature)."""
    return dataclasses.replace(msg, signer=identity.public, signature=identity.sign(photo_statement(session, msg)))


def check_photo(session: str, msg: Any, pins: Pins) -> None:
    """Accept a photo's content signature (ProtocolError saying why not): it must be signed, verify
    under its signer key, and that key must be the one pinned for its publisher id; an id with no
    pin yet is pinned to it here (trust on first use)."""
    gid = f"{msg.peer_id}.{msg.photo_id}"
    if not msg.signature:
        raise ProtocolError(f"photo {gid} is not signed by its publisher")
    pins.check(msg.peer_id, msg.signer)  # before the signature: a known forgery costs no verify
    try:
        verify_signature(msg.signer, msg.signature, photo_statement(session, msg))
    except ProtocolError:
        raise ProtocolError(f"photo {gid}: its content signature (key {msg.signer[:8].hex()}) "
                            f"does not verify") from None
    pins.pin(msg.peer_id, msg.signer)


class Pins:
    """Peer id -> the public key first accepted under it (bounded, thread-safe)."""

    def __init__(self, max_pins: int = MAX_PINS) -> None:
        self.max_pins = max_pins
        self._pins: OrderedDict[str, bytes] = OrderedDict()
        self._keys: dict[bytes, int] = {}  # public key -> ids pinned to it (known members)
        self._lock = threading.Lock()

    def check(self, peer_id: str, public: bytes) -> None:
        """ProtocolError if ``peer_id`` is bound to another key (nothing is pinned here)."""
        with self._lock:
            pinned = self._pins.get(peer_id)
        if pinned is not None and pinned != public:
            raise ProtocolError(f"{peer_id} is another member's id (signed by key {public[:8].hex()}, "
                                f"{peer_id} is {pinned[:8].hex()})")

    def pin(self, peer_id: str, public: bytes) -> None:
        """Bind ``peer_id`` to ``public`` unless it is bound already (then ProtocolError if another key)."""
        with self._lock:
            pinned = self._pins.get(peer_id)
            if pinned is None:
                self._pins[peer_id] = public
                self._keys[public] = self._keys.get(public, 0) + 1
                while len(self._pins) > self.max_pins:
                    _, old = self._pins.popitem(last=False)
                    n = self._keys.pop(old, 1) - 1
                    if n > 0:
                        self._keys[old] = n
                return
            self._pins.move_to_end(peer_id)
        if pinned != public:
            raise ProtocolError(f"{peer_id} is another member's id (signed by key {public[:8].hex()}, "
                                f"{peer_id} is {pinned[:8].hex()})")

    def known(self, public: bytes) -> bool:
        """Whether some id is pinned to ``public`` (a member already heard from)."""
        with self._lock:
            return public in self._keys

    def get(self, peer_id: str) -> bytes | None:
        with self._lock:
            return self._pins.get(peer_id)
