"""Session membership, confidentiality and identity: every message is sealed with ChaCha20-Poly1305
(an AEAD) keyed from the session's join secret and name, and signed inside by its sender's own
Ed25519 key (protocol.identity).

Wire form of a sealed message (envelope version 3):

    MAGIC (4 bytes "HAL3") + nonce (12 random bytes) + AEAD ciphertext (+ 16-byte Poly1305 tag)

The plaintext is HEADER + signer (32-byte Ed25519 public key) + signature (64 bytes) + body:
HEADER = origin (8 bytes: random per sender instance, i.e. per peer run) + sequence (uint64, +1 per
message of that origin) + timestamp (float64, seconds since the epoch, sender's clock); body = the
codec's msgpack bytes. The signature is over SIG_CONTEXT + the session key's tag + HEADER + signer
+ SHA-256(body), so a signed message is bound to its session, sender run, sequence and time. AAD =
MAGIC. An outsider sees key names and sizes only. Checks, cheapest first (a flood dies early):
``open_envelope`` (AEAD: wrong-secret junk ends here), ``check_fresh``, then the receiver's
per-sender rate limit (peer.net.wire), then ``check_signature``, then decoding. The key is
HKDF-SHA256(secret, info="havealook/session/<session>"), so a message
sealed for one session never opens in another with the same secret. Authentication comes first:
unauthenticated bytes are never parsed. Freshness: ``verify`` refuses a timestamp outside
+-MAX_CLOCK_SKEW_S of the receiver's clock; replay of a fresh message (same origin and sequence)
is refused by a ``ReplayGuard`` (stateful, one per receiver).
"""

from __future__ import annotations

import hashlib
import os
import struct
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from protocol.codec import decode, encode
from protocol.errors import ProtocolError
from protocol.identity import PUBLIC_BYTES, SIGNATURE_BYTES, Identity, verify_signature
from protocol.keys import validate_id
from protocol.limits import MAX_CLOCK_SKEW_S, MAX_MESSAGE_BYTES, MAX_ORIGINS, REPLAY_WINDOW
from protocol.messages import Message

MAGIC = b"HAL3"  # marks a sealed Have-a-Look message, version 3 of the envelope (AEAD + Ed25519 inside)
NONCE_BYTES = 12
TAG_BYTES = 16  # Poly1305
HEADER = struct.Struct("<8sQd")  # origin, sequence, timestamp
SIG_CONTEXT = b"havealook/sig/v3"
OVERHEAD = len(MAGIC) + NONCE_BYTES + TAG_BYTES + HEADER.size + PUBLIC_BYTES + SIGNATURE_BYTES
_KEY_TAGS: dict[bytes, bytes] = {}  # session key -> its 16-byte tag in signed data (few keys per process)


@dataclass(frozen=True)
class Envelope:
    """What a sealed message says about itself (authenticated): who sealed it, when, which one."""

    origin: bytes  # 8 random bytes, fixed per Sealer (a peer's run)
    seq: int  # per-origin sequence, starts at 1
    timestamp: float  # seconds since the epoch, sender's clock
    body: bytes  # the codec's bytes (or anything signed with ``sign``)
    signer: bytes = b""  # the sender's 32-byte Ed25519 public key (claimed until check_signature)
    signature: bytes = b""  # 64 bytes


def _key_tag(key: bytes) -> bytes:
    t = _KEY_TAGS.get(key)
    if t is None:
        t = hashlib.sha256(b"havealook/keytag" + key).digest()[:16]
        if len(_KEY_TAGS) < 64:
            _KEY_TAGS[key] = t
    return t


def signed_data(key: bytes, origin: bytes, seq: int, ts: float, signer: bytes, body: bytes) -> bytes:
    """What the sender signs: SIG_CONTEXT + key tag + HEADER + signer + SHA-256(body)."""
    return SIG_CONTEXT + _key_tag(key) + HEADER.pack(origin, seq, ts) + signer + hashlib.sha256(body).digest()


def check_signature(key: bytes, env: Envelope) -> None:
    """ProtocolError unless the envelope is signed by the key it names (``env.signer``)."""
    verify_signature(env.signer, env.signature,
                     signed_data(key, env.origin, env.seq, env.timestamp, env.signer, env.body))


def session_key(session: str, secret: str | bytes) -> bytes:
    """The 32-byte AEAD key of a session: HKDF-SHA256(secret, info="havealook/session/<session>")."""
    validate_id(session, "session")
    if isinstance(secret, str):
        secret = secret.encode("utf-8")
    if not secret:
        raise ProtocolError("the session secret must not be empty")
    info = b"havealook/session/" + session.encode()
    return HKDF(algorithm=hashes.SHA256(), length=32, salt=b"havealook-v2", info=info).derive(secret)


class Sealer:
    """Seals messages as one origin: a random 8-byte id and a sequence (thread-safe), signed by
    ``identity`` (default: a new key of its own, as a process without a key file has)."""

    def __init__(self, origin: bytes | None = None, identity: Identity | None = None) -> None:
        self.origin = origin if origin is not None else os.urandom(8)
        self.identity = identity if identity is not None else Identity()
        self._seq = 0
        self._lock = threading.Lock()
        self._aeads: dict[bytes, ChaCha20Poly1305] = {}

    def _aead(self, key: bytes) -> ChaCha20Poly1305:
        a = self._aeads.get(key)
        if a is None:
            a = self._aeads[key] = ChaCha20Poly1305(key)
        return a

    def sign(self, key: bytes, body: bytes, timestamp: float | None = None) -> bytes:
        """MAGIC + nonce + AEAD(HEADER + signer + signature + body)."""
        with self._lock:
            self._seq += 1
            seq = self._seq
        ts = time.time() if timestamp is None else float(timestamp)
        body = bytes(body)
        pub = self.identity.public
        sig = self.identity.sign(signed_data(key, self.origin, seq, ts, pub, body))
        nonce = os.urandom(NONCE_BYTES)
        plain = HEADER.pack(self.origin, seq, ts) + pub + sig + body
        return MAGIC + nonce + self._aead(key).encrypt(nonce, plain, MAGIC)

    def seal(self, key: bytes, msg: Message) -> bytes:
        return self.sign(key, encode(msg))


_DEFAULT = Sealer()  # the process's origin for the module-level sign / seal


def open_envelope(key: bytes, data: bytes) -> Envelope:
    """Decrypt and authenticate (a member of the session sealed it); ProtocolError if the envelope
    is missing, short or wrong. No freshness or signature check (see ``verify``)."""
    data = bytes(data)
    if len(data) > MAX_MESSAGE_BYTES + OVERHEAD:
        raise ProtocolError(f"sealed message is {len(data)} bytes, limit {MAX_MESSAGE_BYTES}")
    if data.startswith(b"HAL2"):
        raise ProtocolError("sealed by an older havealook (envelope version 2, unsigned): upgrade every peer")
    if len(data) < OVERHEAD or not data.startswith(MAGIC):
        raise ProtocolError("message has no authentication tag")
    nonce, ct = data[len(MAGIC) : len(MAGIC) + NONCE_BYTES], data[len(MAGIC) + NONCE_BYTES :]
    try:
        plain = ChaCha20Poly1305(key).decrypt(nonce, ct, MAGIC)
    except InvalidTag:
        raise ProtocolError("authentication failed: wrong session secret or tampered message") from None
    origin, seq, ts = HEADER.unpack_from(plain)
    i = HEADER.size
    signer, sig = plain[i : i + PUBLIC_BYTES], plain[i + PUBLIC_BYTES : i + PUBLIC_BYTES + SIGNATURE_BYTES]
    return Envelope(origin, seq, ts, plain[i + PUBLIC_BYTES + SIGNATURE_BYTES :], signer, sig)


def check_fresh(env: Envelope, now: float | None = None, max_skew_s: float = MAX_CLOCK_SKEW_S) -> None:
    """ProtocolError unless the envelope's timestamp is within max_skew_s of ``now``."""
    now = time.time() if now is None else now
    if not abs(env.timestamp - now) <= max_skew_s:  # also NaN
        raise ProtocolError(f"stale message: sealed at {env.timestamp!r:.20}, {now - env.timestamp:.0f} s from now "
                            f"(window +-{max_skew_s:.0f} s)")


def sign(key: bytes, payload: bytes) -> bytes:
    """Seal raw bytes as this process's origin."""
    return _DEFAULT.sign(key, payload)


def verify(key: bytes, data: bytes, now: float | None = None) -> bytes:
    """The body of a sealed message that is authentic, fresh and signed by the key it names, else
    ProtocolError."""
    env = open_envelope(key, data)
    check_fresh(env, now)
    check_signature(key, env)
    return env.body


def seal(key: bytes, msg: Message) -> bytes:
    """Encode and seal a message as this process's origin."""
    return _DEFAULT.seal(key, msg)


def unseal(key: bytes, data: bytes) -> Message:
    """Verify (authentic, fresh) then decode a message; no replay check (see ReplayGuard)."""
    return decode(verify(key, data))


class ReplayGuard:
    """Refuses a second sighting of (origin, sequence) within the freshness window.

    Per origin: the highest sequence seen and a bitmask of the REPLAY_WINDOW below it; a sequence
    older than that window is refused as stale. At most MAX_ORIGINS origins are remembered (least
    recently seen dropped first). Call ``check`` only after the envelope authenticated: nothing is
    remembered for unauthenticated bytes.
    """

    def __init__(self, window: int = REPLAY_WINDOW, max_origins: int = MAX_ORIGINS) -> None:
        self.window, self.max_origins = window, max_origins
        self._seen: OrderedDict[bytes, tuple[int, int]] = OrderedDict()  # origin -> (highest, mask)
        self._lock = threading.Lock()

    def check(self, env: Envelope) -> None:
        with self._lock:
            top, mask = self._seen.get(env.origin, (0, 0))
            s = env.seq
            if s > top:
                shift = s - top
                mask = ((mask << shift) | 1) & ((1 << self.window) - 1) if shift < self.window else 1
                top = s
            else:
                back = top - s
                if back >= self.window:
                    raise ProtocolError(f"stale message: sequence {s} is {back} behind its sender's latest")
                if mask >> back & 1:
                    raise ProtocolError(f"replayed message (sequence {s} seen already)")
                mask |= 1 << back
            self._seen[env.origin] = (top, mask)
            self._seen.move_to_end(env.origin)
            while len(self._seen) > self.max_origins:
                self._seen.popitem(last=False)
