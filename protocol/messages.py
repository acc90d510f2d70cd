"""Versioned message types of a Have-a-Look session (frozen dataclasses, validated on construction).

Every message validates its fields in ``__post_init__`` and raises ProtocolError with the field's
name when one is wrong, so a malformed message can neither be built locally nor decoded from the
wire. Arrays are numpy arrays with a fixed dtype/shape per field; the codec carries them as a
msgpack ExtType.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from protocol.errors import ProtocolError
from protocol.keys import split_global_photo_id, validate_id
from protocol.limits import (
    MAX_FEATURES,
    MAX_GENERATION_PART_BYTES,
    MAX_GENERATION_PARTS,
    MAX_IMAGE_SIDE,
    MAX_JPEG_BYTES,
    MAX_LIST,
    MAX_OVERLAY_BYTES,
    MAX_SETUP_BYTES,
    MAX_STEPS,
    MAX_STRING,
)

PROTOCOL_VERSION = 4  # 2: PeerInfo.held; 3: Query (sealed gets); 4: PhotoFeatures.signer/signature (the
#                      publisher's content signature). Bump on any incompatible change; decoders refuse other versions
PUBLIC_KEY_BYTES = 32  # an Ed25519 public key (protocol.identity)
SIGNATURE_BYTES = 64  # an Ed25519 signature


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


def _str(v: Any, what: str, max_len: int = MAX_STRING) -> str:
    if not isinstance(v, str):
        raise ProtocolError(f"{what} must be a string, got {type(v).__name__}")
    if len(v) > max_len:
        raise ProtocolError(f"{what} is {len(v)} characters, limit {max_len}")
    return v


def _int(v: Any, what: str, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise ProtocolError(f"{what} must be an integer, got {type(v).__name__}")
    if not lo <= int(v) <= hi:
        raise ProtocolError(f"{what} = {v} outside [{lo}, {hi}]")
    return int(v)


def _float(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
        raise ProtocolError(f"{what} must be a number, got {type(v).__name__}")
    f = float(v)
    if not math.isfinite(f):
        raise ProtocolError(f"{what} must be finite, got {f}")
    return f


def _opt_float(v: Any, what: str) -> float | None:
    return None if v is None else _float(v, what)


def _bool(v: Any, what: str) -> bool:
    if not isinstance(v, bool | np.bool_):
        raise ProtocolError(f"{what} must be a boolean, got {type(v).__name__}")
    return bool(v)


def _bytes(v: Any, what: str, max_len: int) -> bytes:
    if not isinstance(v, bytes | bytearray | memoryview):
        raise ProtocolError(f"{what} must be bytes, got {type(v).__name__}")
    b = bytes(v)
    if len(b) > max_len:
        raise ProtocolError(f"{what} is {len(b)} bytes, limit {max_len}")
    return b


def _xy(v: Any, what: str) -> tuple[float, float] | None:
    if v is None:
        return None
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if not isinstance(v, list | tuple) or len(v) != 2:
        raise ProtocolError(f"{what} must be a pair (x, y), got {v!r:.80}")
    return (_float(v[0], f"{what}[0]"), _float(v[1], f"{what}[1]"))


def _array(v: Any, what: str, dtypes: tuple[str, ...], shape: tuple[int | None, ...]) -> np.ndarray:
    """Check a numpy array's dtype (one of ``dtypes``) and shape (None = any length)."""
    if not isinstance(v, np.ndarray):
        raise ProtocolError(f"{what} must be a numpy array, got {type(v).__name__}")
    if v.dtype.name not in dtypes:
        raise ProtocolError(f"{what} must have dtype {'/'.join(dtypes)}, got {v.dtype}")
    if v.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, v.shape, strict=True)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ProtocolError(f"{what} must have shape {want}, got {v.shape}")
    if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
        raise ProtocolError(f"{what} contains NaN or infinite values")
    return v


def _K(v: Any, what: str = "K") -> np.ndarray | None:
    if v is None:
        return None
    return _array(v, what, ("float64", "float32"), (3, 3)).astype(np.float64)


def _meta(v: Any) -> dict[str, Any]:
    """Small flat dict of scalars (str/int/float/bool) for free-form metadata."""
    if v is None:
        return {}
    if not isinstance(v, dict) or len(v) > 64:
        raise ProtocolError("meta must be a dict of at most 64 scalar entries")
    out: dict[str, Any] = {}
    for k, x in v.items():
        key = _str(k, "meta key", 64)
        if isinstance(x, bool | int | float | str) and not (isinstance(x, str) and len(x) > MAX_STRING):
            out[key] = x
        else:
            raise ProtocolError(f"meta[{key!r}] must be a short str/int/float/bool, got {type(x).__name__}")
    return out


def _size(w: Any, h: Any) -> tuple[int, int]:
    return _int(w, "width", 1, MAX_IMAGE_SIDE), _int(h, "height", 1, MAX_IMAGE_SIDE)


@dataclass(frozen=True)
class PeerInfo:
    """Who a peer is; put once on joining (presence itself is a liveliness token)."""

    KIND: ClassVar[str] = "peer_info"
    peer_id: str  # the peer's id, [A-Za-z0-9_-]
    name: str = ""  # human-readable name
    photos: int = 0  # number of own photos it serves
    photo_ids: tuple[str, ...] = ()  # ids (within the peer) of the photos it serves: lets others catch up
    held: tuple[str, ...] = ()  # global ids ("<peer>.<photo>") of OTHER peers' photos its replica holds
    #                             and serves on copy/<it>/...: catch-up after their publisher has left
    source: str = ""  # kind of image source ("world", "folder", "video", "none")
    can_answer: bool = False  # has a live camera, so it can answer look requests
    timestamp: float = 0.0  # seconds since the epoch, sender's clock

    def __post_init__(self) -> None:
        validate_id(self.peer_id, "peer_id")
        _set(self, "name", _str(self.name, "name", 256))
        _set(self, "photos", _int(self.photos, "photos", 0, 10**9))
        ids = self.photo_ids
        if not isinstance(ids, list | tuple) or len(ids) > MAX_LIST:
            raise ProtocolError(f"photo_ids must be a list of at most {MAX_LIST} ids")
        _set(self, "photo_ids", tuple(validate_id(i, "photo_ids item") for i in ids))
        held = self.held
        if not isinstance(held, list | tuple) or len(held) > MAX_LIST:
            raise ProtocolError(f"held must be a list of at most {MAX_LIST} global photo ids")
        for g in held:
            split_global_photo_id(g)
        _set(self, "held", tuple(held))
        _set(self, "source", _str(self.source, "source", 64))
        _set(self, "can_answer", _bool(self.can_answer, "can_answer"))
        _set(self, "timestamp", _float(self.timestamp, "timestamp"))


@dataclass(frozen=True, eq=False)
class PhotoPublished:
    """One photo a peer shares: its JPEG and metadata (receivers ingest PhotoFeatures, not this)."""

    KIND: ClassVar[str] = "photo"
    peer_id: str  # publishing peer
    photo_id: str  # id of the photo within that peer
    width: int  # pixels
    height: int  # pixels
    jpeg: bytes  # the JPEG file
    K: np.ndarray | None = None  # (3, 3) float64 intrinsics, pixels, when known
    timestamp: float = 0.0  # capture time, seconds since the epoch

    def __post_init__(self) -> None:
        validate_id(self.peer_id, "peer_id")
        validate_id(self.photo_id, "photo_id")
        w, h = _size(self.width, self.height)
        _set(self, "width", w)
        _set(self, "height", h)
        jpeg = _bytes(self.jpeg, "jpeg", MAX_JPEG_BYTES)
        if not jpeg.startswith(b"\xff\xd8"):
            raise ProtocolError("jpeg does not start with a JPEG SOI marker")
        _set(self, "jpeg", jpeg)
        _set(self, "K", _K(self.K))
        _set(self, "timestamp", _float(self.timestamp, "timestamp"))


@dataclass(frozen=True, eq=False)
class PhotoFeatures:
    """A photo's features in compact form: what every replica's store ingests.

    Keypoints stay float32 (float16 would quantise pixels above 1024 to whole pixels); scales and
    angles may be float16 (0.06 px / 0.25 degree steps are far below SIFT's own noise).
    """

    KIND: ClassVar[str] = "features"
    peer_id: str  # publishing peer
    photo_id: str  # id of the photo within that peer
    width: int  # photo width, pixels
    height: int  # photo height, pixels
    keypoints: np.ndarray  # (N, 2) float32 pixel x, y
    descriptors: np.ndarray  # (N, 128) uint8 RootSIFT (see sofa_store.features)
    scales: np.ndarray  # (N,) float16 or float32, keypoint size, pixels
    angles: np.ndarray  # (N,) float16 or float32, orientation, degrees
    K: np.ndarray | None = None  # (3, 3) float64 intrinsics, pixels, when known
    timestamp: float = 0.0  # capture time, seconds since the epoch
    meta: dict[str, Any] = field(default_factory=dict)  # small flat scalar metadata for the store
    # the publisher's signature of the content above (protocol.identity.photo_statement): it travels
    # with every copy, so a relay cannot vouch for a photo the publisher did not sign; b"" both: unsigned
    signer: bytes = b""  # the publisher's Ed25519 public key (PUBLIC_KEY_BYTES)
    signature: bytes = b""  # its signature (SIGNATURE_BYTES)

    def __post_init__(self) -> None:
        validate_id(self.peer_id, "peer_id")
        validate_id(self.photo_id, "photo_id")
        w, h = _size(self.width, self.height)
        _set(self, "width", w)
        _set(self, "height", h)
        signer = _bytes(self.signer, "signer", PUBLIC_KEY_BYTES)
        signature = _bytes(self.signature, "signature", SIGNATURE_BYTES)
        if (len(signer), len(signature)) not in ((0, 0), (PUBLIC_KEY_BYTES, SIGNATURE_BYTES)):
            raise ProtocolError(f"signer and signature must be {PUBLIC_KEY_BYTES} and {SIGNATURE_BYTES} bytes "
                                f"(or both empty), got {len(signer)} and {len(signature)}")
        _set(self, "signer", signer)
        _set(self, "signature", signature)
        kp = _array(self.keypoints, "keypoints", ("float32",), (None, 2))
        n = len(kp)
        if n > MAX_FEATURES:
            raise ProtocolError(f"{n} features, limit {MAX_FEATURES}")
        _array(self.descriptors, "descriptors", ("uint8",), (n, 128))
        _array(self.scales, "scales", ("float16", "float32"), (n,))
        _array(self.angles, "angles", ("float16", "float32"), (n,))
        _set(self, "K", _K(self.K))
        _set(self, "timestamp", _float(self.timestamp, "timestamp"))
        _set(self, "meta", _meta(self.meta))

    def __len__(self) -> int:
        return len(self.keypoints)


@dataclass(frozen=True)
class LookRequest:
    """ "Have a look at what I see": guide everyone to the target pixel of one photo."""

    KIND: ClassVar[str] = "look"
    request_id: str  # unique per request, [A-Za-z0-9_-]
    requester: str  # peer id of the asker
    photo_id: str  # global photo id "<peer>.<photo>" of the destination photo
    target: tuple[float, float] | None = None  # pixel (x, y) in that photo; None = its centre
    timestamp: float = 0.0  # seconds since the epoch

    def __post_init__(self) -> None:
        validate_id(self.request_id, "request_id")
        validate_id(self.requester, "requester")
        try:
            split_global_photo_id(self.photo_id)
        except ProtocolError as exc:
            raise ProtocolError(f"photo_id: {exc}") from None
        _set(self, "target", _xy(self.target, "target"))
        _set(self, "timestamp", _float(self.timestamp, "timestamp"))


@dataclass(frozen=True, eq=False)
class GuidanceUpdate:
    """One step of a responder's guidance session, streamed back to the requester."""

    KIND: ClassVar[str] = "update"
    request_id: str  # the LookRequest answered
    responder: str  # peer id of the guided peer
    state: str  # "ok" | "intermediate" | a failure reason (StepResult.status)
    step: int  # 0 = first view, then one per captured view
    direction: tuple[float, float] | None = None  # unit (dx, dy) to turn towards, image axes
    rotation_deg: float | None = None  # rotation still needed, degrees
    centred: bool = False  # the target is in the centre region of the current view
    point: tuple[float, float] | None = None  # target estimate in the current view, pixels
    confidence: float | None = None  # guidance's own confidence, 0..1
    overlay_jpeg: bytes | None = None  # small JPEG of the overlay on the responder's preview
    timestamp: float = 0.0  # seconds since the epoch

    def __post_init__(self) -> None:
        validate_id(self.request_id, "request_id")
        validate_id(self.responder, "responder")
        _set(self, "state", _str(self.state, "state", 512))
        _set(self, "step", _int(self.step, "step", 0, MAX_STEPS))
        _set(self, "direction", _xy(self.direction, "direction"))
        _set(self, "rotation_deg", _opt_float(self.rotation_deg, "rotation_deg"))
        _set(self, "centred", _bool(self.centred, "centred"))
        _set(self, "point", _xy(self.point, "point"))
        _set(self, "confidence", _opt_float(self.confidence, "confidence"))
        if self.overlay_jpeg is not None:
            _set(self, "overlay_jpeg", _bytes(self.overlay_jpeg, "overlay_jpeg", MAX_OVERLAY_BYTES))
        _set(self, "timestamp", _float(self.timestamp, "timestamp"))


@dataclass(frozen=True)
class GuidanceDone:
    """A responder's final result (also sent, with the reason, by a peer that cannot help)."""

    KIND: ClassVar[str] = "done"
    request_id: str  # the LookRequest answered
    responder: str  # peer id of the guided peer
    outcome: str  # "success" | the reason it stopped or could not help
    steps: int = 0  # captured views used
    centred: bool = False  # the target ended in the centre region
    support: tuple[str, ...] = ()  # store photo ids used as support in the last step
    detail: str = ""  # free text for humans
    timestamp: float = 0.0  # seconds since the epoch

    def __post_init__(self) -> None:
        validate_id(self.request_id, "request_id")
        validate_id(self.responder, "responder")
        _set(self, "outcome", _str(self.outcome, "outcome", 512))
        _set(self, "steps", _int(self.steps, "steps", 0, MAX_STEPS))
        _set(self, "centred", _bool(self.centred, "centred"))
        sup = self.support
        if not isinstance(sup, list | tuple) or len(sup) > MAX_LIST:
            raise ProtocolError(f"support must be a list of at most {MAX_LIST} photo ids")
        _set(self, "support", tuple(_str(s, "support item", 256) for s in sup))
        _set(self, "detail", _str(self.detail, "detail"))
        _set(self, "timestamp", _float(self.timestamp, "timestamp"))

    @property
    def success(self) -> bool:
        return self.outcome == "success"


@dataclass(frozen=True)
class Cancelled:
    """The requester withdraws a LookRequest; responders stop their sessions."""

    KIND: ClassVar[str] = "cancel"
    request_id: str  # the LookRequest withdrawn
    requester: str  # must be the peer that asked
    reason: str = ""  # free text
    timestamp: float = 0.0  # seconds since the epoch

    def __post_init__(self) -> None:
        validate_id(self.request_id, "request_id")
        validate_id(self.requester, "requester")
        _set(self, "reason", _str(self.reason, "reason"))
        _set(self, "timestamp", _float(self.timestamp, "timestamp"))


@dataclass(frozen=True)
class Query:
    """The payload of every get: a queryable answers only a sealed, fresh Query for its selector."""

    KIND: ClassVar[str] = "query"
    selector: str  # the key expression asked for
    querier: str = ""  # peer id of the asker (free: not an identity)

    def __post_init__(self) -> None:
        _set(self, "selector", _str(self.selector, "selector", 1024))
        _set(self, "querier", _str(self.querier, "querier", 64))


def _hex(v: Any, what: str, max_len: int = 64) -> str:
    """A lowercase hex digest ("" allowed: none)."""
    v = _str(v, what, max_len)
    if any(ch not in "0123456789abcdef" for ch in v):
        raise ProtocolError(f"{what} must be lowercase hex, got {v!r:.80}")
    return v


@dataclass(frozen=True)
class SetState:
    """What a replica holds and can share (put with the heartbeat and when its photo set changes):
    the builder of a shared rebuild is elected from these (peer.net.shared_rebuild)."""

    KIND: ClassVar[str] = "set_state"
    peer_id: str  # the replica's peer id
    photo_set: str = ""  # fingerprint of the photo set it holds (sofa_store.generation_wire.photo_set_fingerprint)
    photos: int = 0  # photos in that set
    built_set: str = ""  # photo set of the generation it serves on gen/<it>/<part> ("" none)
    parts: int = 0  # ... in this many parts
    digest: str = ""  # ... sha256 of their concatenation
    building: bool = False  # it is computing a rebuild now (the others wait for it)
    timestamp: float = 0.0  # seconds since the epoch, sender's clock

    def __post_init__(self) -> None:
        validate_id(self.peer_id, "peer_id")
        _set(self, "photo_set", _hex(self.photo_set, "photo_set"))
        _set(self, "photos", _int(self.photos, "photos", 0, 10**9))
        _set(self, "built_set", _hex(self.built_set, "built_set"))
        _set(self, "parts", _int(self.parts, "parts", 0, MAX_GENERATION_PARTS))
        _set(self, "digest", _hex(self.digest, "digest"))
        if bool(self.built_set) != (self.parts > 0) or bool(self.built_set) != bool(self.digest):
            raise ProtocolError("built_set, parts and digest go together (all set or none)")
        _set(self, "building", _bool(self.building, "building"))
        _set(self, "timestamp", _float(self.timestamp, "timestamp"))


@dataclass(frozen=True, eq=False)
class GenerationPart:
    """One part of a rebuilt dictionary generation shared by its builder (the bytes of
    sofa_store.generation_wire, split in parts of at most MAX_GENERATION_PART_BYTES)."""

    KIND: ClassVar[str] = "generation_part"
    builder: str  # peer id of the replica that computed it
    photo_set: str  # fingerprint of the photo set it was built from
    digest: str  # sha256 of all the parts' chunks concatenated
    index: int  # 0-based part number
    parts: int  # number of parts
    chunk: bytes  # this part's bytes
    base_generation: int = 0  # the builder's store generation it was prepared from
    fingerprint: str = ""  # the store fingerprint once installed (Store.fingerprint)
    photos: int = 0  # photos in the set
    timestamp: float = 0.0  # seconds since the epoch, sender's clock

    def __post_init__(self) -> None:
        validate_id(self.builder, "builder")
        _set(self, "photo_set", _hex(self.photo_set, "photo_set"))
        _set(self, "digest", _hex(self.digest, "digest"))
        _set(self, "parts", _int(self.parts, "parts", 1, MAX_GENERATION_PARTS))
        _set(self, "index", _int(self.index, "index", 0, self.parts - 1))
        _set(self, "chunk", _bytes(self.chunk, "chunk", MAX_GENERATION_PART_BYTES))
        _set(self, "base_generation", _int(self.base_generation, "base_generation", 0, 2**62))
        _set(self, "fingerprint", _hex(self.fingerprint, "fingerprint"))
        _set(self, "photos", _int(self.photos, "photos", 0, 10**9))
        _set(self, "timestamp", _float(self.timestamp, "timestamp"))


@dataclass(frozen=True, eq=False)
class GuidanceSetup:
    """A look's guidance setup, computed once by one responder for the others (the target located
    in the store photos: peer.guidance.shared_setup's bytes), bound to the look, the store it was
    computed on and the guidance parameters; put on setup/<request>/<builder> and served there."""

    KIND: ClassVar[str] = "setup"
    request_id: str  # the LookRequest it is for
    builder: str  # peer id of the responder that computed it
    photo_id: str  # global id of I_d (the look's photo)
    fingerprint: str  # the builder's store fingerprint (StoreView.fingerprint) it was computed on
    config: str  # digest of the builder's GuidanceConfig (peer.guidance.shared_setup.config_digest)
    body: bytes  # the setup (peer.guidance.shared_setup.encode_setup)
    target: tuple[float, float] | None = None  # the look's target pixel (None: I_d's centre)
    setup_s: float = 0.0  # how long the builder took, seconds
    timestamp: float = 0.0  # seconds since the epoch, sender's clock

    def __post_init__(self) -> None:
        validate_id(self.request_id, "request_id")
        validate_id(self.builder, "builder")
        try:
            split_global_photo_id(self.photo_id)
        except ProtocolError as exc:
            raise ProtocolError(f"photo_id: {exc}") from None
        _set(self, "fingerprint", _hex(self.fingerprint, "fingerprint"))
        _set(self, "config", _hex(self.config, "config"))
        _set(self, "body", _bytes(self.body, "body", MAX_SETUP_BYTES))
        _set(self, "target", _xy(self.target, "target"))
        _set(self, "setup_s", _float(self.setup_s, "setup_s"))
        _set(self, "timestamp", _float(self.timestamp, "timestamp"))


Message = (Query | PeerInfo | PhotoPublished | PhotoFeatures | LookRequest | GuidanceUpdate | GuidanceDone | Cancelled
           | SetState | GenerationPart | GuidanceSetup)

MESSAGE_TYPES: dict[str, type] = {
    t.KIND: t
    for t in (Query, PeerInfo, PhotoPublished, PhotoFeatures, LookRequest, GuidanceUpdate, GuidanceDone, Cancelled,
              SetState, GenerationPart, GuidanceSetup)
}
