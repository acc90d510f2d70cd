"""Set up once, share it: a guidance session's setup as bytes, and installed from them.

A GuidanceSession's setup (the target located in I_d's best-overlapping store photos and carried
on along shared words: ``session._locate_target``, peer.guidance.target) depends on the store
generation, I_d, the target pixel and the GuidanceConfig, not on Bob's camera. Every responder
of a look computes the same one, so one peer computes it and the others install it
(peer.net.responder decides who, and when a shared one is refused). Pure: Python values and
numpy arrays in, bytes out, and back; nothing here touches the network or the store's files.

What is shared is what the setup leaves for the steps, exactly (the steps of a session built on
an installed setup are those of one that computed it, bit for bit; tests check it):
- ``ids``: the photos the target was tried in, in the order the session took them (its first
  ``len(head)`` are the photos the receiver's own store gives for I_d: a store that differs
  from the builder's gives others, and the setup is refused);
- ``direct``: photo id -> Located (peer.guidance.target.Located), the target found from I_d
  (hop 0), in the builder's order;
- ``located``: photo id -> (Located, hops), every photo holding it, in the builder's order (the
  carrier's ties are broken by that order);
- ``carried_on``: the photos reached only by the sparse carry-on (not chained to).
The receiver loads those photos' features from its own store; the F's between store photos
that the setup computed are not shipped (the steps compute again the few they need).

Wire form (``encode``/``decode``): msgpack of {"v", "photo_id", "target", "ids", "direct",
"located", "carried_on"}, a Located as {field: value} by its dataclass fields (arrays as
[dtype, shape, values]; a field set other than this build's Located is refused). Bounds:
``max_bytes`` of encoded form, MAX_SETUP_PHOTOS photos, finite numbers, known dtypes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from peer.config import GuidanceConfig
from peer.guidance.target import Located, TargetCarrier
from sofa_store.features import Features

SETUP_VERSION = 1  # the wire form above; another is refused
MAX_SETUP_PHOTOS = 4096  # photos one setup may name (GuidanceConfig.target_sparse_photos is 256)
_DTYPES = frozenset({"float64", "float32"})
_LOCATED_FIELDS = tuple(f.name for f in dataclasses.fields(Located))


class SetupRejected(ValueError):
    """A shared setup that does not decode, does not fit its bounds, or does not fit this store."""


@dataclass(frozen=True)
class SessionSetup:
    """What a session's setup leaves for its steps (module docstring); target (2,) px in I_d."""

    photo_id: str
    target: tuple[float, float]
    ids: tuple[str, ...]
    direct: tuple[tuple[str, Located], ...]
    located: tuple[tuple[str, Located, int], ...]
    carried_on: tuple[str, ...]

    @property
    def photos(self) -> int:
        return len(self.ids)


def config_digest(config: GuidanceConfig) -> str:
    """Short hex digest of every GuidanceConfig field: a setup is installed only by a responder
    whose guidance parameters are the builder's."""
    blob = json.dumps(dataclasses.asdict(config), sort_keys=True, default=repr)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def export_setup(session: Any) -> SessionSetup:
    """The setup of a GuidanceSession that computed it, taken before its first capture (the steps
    carry the target on and change the carrier). I_d must be a store photo."""
    if session.destination_id is None:
        raise ValueError("only a setup for a store photo I_d is shared")
    if session.steps:
        raise ValueError("export the setup before the session's first step")
    c: TargetCarrier = session._carrier  # the session's own part (peer.guidance.session)
    t = np.asarray(session.target, float).reshape(2)
    return SessionSetup(
        photo_id=str(session.destination_id),
        target=(float(t[0]), float(t[1])),
        ids=tuple(c.photos),  # the order the session took the photos in
        direct=tuple(c.direct.items()),
        located=tuple((p, loc, int(h)) for p, (loc, h) in c.located.items()),
        carried_on=tuple(sorted(session.planner.carried_on)),
    )


# --- wire form ---------------------------------------------------------------------------------------

def _value(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        if v.dtype.name not in _DTYPES:
            raise ValueError(f"array of dtype {v.dtype} in a Located")
        return ["nd", v.dtype.name, list(v.shape), [float(x) for x in v.ravel()]]
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        return float(v)
    if v is None:
        return None
    raise ValueError(f"a Located field of type {type(v).__name__}")


def _located_out(loc: Located) -> dict[str, Any]:
    return {name: _value(getattr(loc, name)) for name in _LOCATED_FIELDS}


def encode_setup(s: SessionSetup) -> bytes:
    """The wire form of a setup (module docstring)."""
    return msgpack.packb({
        "v": SETUP_VERSION,
        "photo_id": s.photo_id,
        "target": [float(s.target[0]), float(s.target[1])],
        "ids": list(s.ids),
        "direct": [[p, _located_out(loc)] for p, loc in s.direct],
        "located": [[p, _located_out(loc), int(h)] for p, loc, h in s.located],
        "carried_on": list(s.carried_on),
    }, use_bin_type=True)


def _finite(x: Any, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not np.isfinite(x):
        raise SetupRejected(f"{what} must be a finite number, got {x!r:.40}")
    return float(x)


def _field_in(name: str, v: Any) -> Any:
    if isinstance(v, list) and len(v) == 4 and v[0] == "nd":
        _, dtype, shape, vals = v
        if dtype not in _DTYPES or not isinstance(shape, list) or len(shape) > 2:
            raise SetupRejected(f"Located.{name}: array {dtype!r:.20} of shape {shape!r:.40}")
        if not all(isinstance(n, int) and 0 <= n <= 16 for n in shape) or not isinstance(vals, list):
            raise SetupRejected(f"Located.{name}: array shape {shape!r:.40}")
        if len(vals) != int(np.prod(shape, dtype=np.int64)):
            raise SetupRejected(f"Located.{name}: {len(vals)} values for shape {shape}")
        return np.array([_finite(x, f"Located.{name}") for x in vals], dtype=dtype).reshape(shape)
    if v is None or isinstance(v, bool):
        return v
    if isinstance(v, int):
        if abs(v) > 2**62:
            raise SetupRejected(f"Located.{name} = {v} out of range")
        return v
    if isinstance(v, float):
        return _finite(v, f"Located.{name}")
    raise SetupRejected(f"Located.{name} of type {type(v).__name__}")


def _located_in(d: Any) -> Located:
    if not isinstance(d, dict) or set(d) != set(_LOCATED_FIELDS):
        got = sorted(d) if isinstance(d, dict) else type(d).__name__
        raise SetupRejected(f"a Located with fields {got!s:.200}, this peer's are {list(_LOCATED_FIELDS)}")
    loc = Located(**{k: _field_in(k, v) for k, v in d.items()})
    p = np.asarray(loc.point)
    if p.shape != (2,):
        raise SetupRejected(f"Located.point of shape {p.shape}")
    return loc


def _pid(v: Any) -> str:
    if not isinstance(v, str) or not 0 < len(v) <= 200:
        raise SetupRejected(f"photo id {v!r:.40}")
    return v


def decode_setup(data: bytes, max_bytes: int) -> SessionSetup:
    """A setup from its wire form; SetupRejected when malformed or over the bounds (module doc)."""
    if not isinstance(data, bytes | bytearray) or not 0 < len(data) <= max_bytes:
        raise SetupRejected(f"setup of {len(data) if isinstance(data, bytes | bytearray) else '?'} bytes "
                            f"(limit {max_bytes})")
    try:
        obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, use_list=True,
                              max_array_len=MAX_SETUP_PHOTOS, max_map_len=64, max_str_len=4096, max_bin_len=0,
                              max_ext_len=0)
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise SetupRejected(f"malformed setup: {exc}") from None
    want = {"v", "photo_id", "target", "ids", "direct", "located", "carried_on"}
    if not isinstance(obj, dict) or set(obj) != want:
        raise SetupRejected("a setup is a map of exactly " + ", ".join(sorted(want)))
    if obj["v"] != SETUP_VERSION:
        raise SetupRejected(f"setup version {obj['v']!r:.20} (this peer: {SETUP_VERSION})")
    tgt = obj["target"]
    if not isinstance(tgt, list) or len(tgt) != 2:
        raise SetupRejected("target must be [x, y]")
    lists = [obj[k] for k in ("ids", "direct", "located", "carried_on")]
    if not all(isinstance(x, list) for x in lists):
        raise SetupRejected("ids, direct, located and carried_on must be lists")
    ids = tuple(_pid(p) for p in obj["ids"])
    if len(set(ids)) != len(ids):
        raise SetupRejected("a photo named twice in ids")
    known = set(ids)
    direct, located = [], []
    for e in obj["direct"]:
        if not isinstance(e, list) or len(e) != 2:
            raise SetupRejected("a direct entry is [photo id, Located]")
        direct.append((_pid(e[0]), _located_in(e[1])))
    for e in obj["located"]:
        if not isinstance(e, list) or len(e) != 3 or isinstance(e[2], bool) or not isinstance(e[2], int):
            raise SetupRejected("a located entry is [photo id, Located, hops]")
        if not 0 <= e[2] <= 1000:
            raise SetupRejected(f"hops {e[2]} out of range")
        located.append((_pid(e[0]), _located_in(e[1]), int(e[2])))
    carried = tuple(_pid(p) for p in obj["carried_on"])
    for what, names in (("direct", [p for p, _ in direct]), ("located", [p for p, _, _ in located]),
                        ("carried_on", list(carried))):
        if len(set(names)) != len(names) or not set(names) <= known:
            raise SetupRejected(f"{what} names a photo twice or one not in ids")
    return SessionSetup(_pid(obj["photo_id"]), (_finite(tgt[0], "target x"), _finite(tgt[1], "target y")),
                        ids, tuple(direct), tuple(located), carried)


# --- installing (called by the session, peer.guidance.session._locate_target) -------------------------

def install_setup(s: SessionSetup, photos: dict[str, Features], head: list[str],
                  load: Callable[[str], Features], config: GuidanceConfig,
                  affinity: Callable[[str, str], float] | None, check: Any,
                  target: np.ndarray, store_ids: Mapping[str, Any] | set[str]) -> tuple[TargetCarrier, list[str]]:
    """The TargetCarrier and the carried-on photos of a session, from a shared setup instead of
    ``carry_targets``: what that call and the sparse carry-on leave, exactly.

    photos: the session's dict of the photos it tries the target in (already holding ``head``,
    the photos its own store gives for I_d; the epipolar ``check`` looks photos up in it); load:
    the session's cached store read; target (2,) px: the session's own. store_ids: the photo
    ids of this store. SetupRejected when the setup does not fit: another target, another head
    (another store), photos this store lacks."""
    if not np.array_equal(np.asarray(s.target, float), np.asarray(target, float).reshape(2)):
        raise SetupRejected(f"setup for target {s.target}, this look's is {tuple(np.asarray(target).tolist())}")
    if list(s.ids[: len(head)]) != list(head):
        raise SetupRejected("the setup's first photos are not those this store gives for I_d (another store?)")
    missing = [p for p in s.ids if p not in store_ids]
    if missing:
        raise SetupRejected(f"{len(missing)} photos of the setup are not in this store, e.g. {missing[0]}")
    for p in s.ids:
        if p not in photos:
            photos[p] = load(p)
    carrier = TargetCarrier(dict(s.direct), photos, config, affinity, check)
    # what carry_targets' extend(ids) and the sparse carry-on leave in the carrier (its own state:
    # the photos tried, the target's locations in order, and the matching arrays of every photo
    # tried, made on demand here: the steps read them only for photos holding the target)
    carrier.located = {p: (loc, h) for p, loc, h in s.located}
    carrier.tried = set(s.ids)
    carrier._feats = _CarrierFeatures(photos, s.ids)
    return carrier, list(s.carried_on)


class _CarrierFeatures(dict):
    """TargetCarrier's (keypoints float64, descriptors float, scales, angles) per photo tried,
    each made on first use from the session's photos (as TargetCarrier.extend makes them)."""

    def __init__(self, photos: Mapping[str, Features], ids: tuple[str, ...]) -> None:
        super().__init__()
        self._photos, self._ids = photos, set(ids)

    def __contains__(self, key: object) -> bool:
        return dict.__contains__(self, key) or key in self._ids

    def __missing__(self, key: str) -> tuple:
        if key not in self._ids:
            raise KeyError(key)
        f = self._photos[key]
        v = (f.keypoints.astype(np.float64), f.descriptors_float(), f.scales, f.angles)
        self[key] = v
        return v
