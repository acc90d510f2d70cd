"""msgpack codec for the messages: numpy arrays as an ExtType, a version field, limits, no pickle.

Wire form (before authentication, see protocol.auth):
    msgpack map {"v": PROTOCOL_VERSION, "k": <message KIND>, "m": {field: value, ...}}
A numpy array is ExtType(ARRAY_EXT, msgpack [dtype name, shape, little-endian raw bytes]);
only the dtypes in ARRAY_DTYPES, at most MAX_ARRAY_DIMS dimensions and MAX_ARRAY_BYTES bytes.
Everything malformed, unknown, of another version or too large raises ProtocolError.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import msgpack
import numpy as np

from protocol.errors import ProtocolError
from protocol.limits import MAX_ARRAY_BYTES, MAX_ARRAY_DIMS, MAX_LIST, MAX_MESSAGE_BYTES
from protocol.messages import MESSAGE_TYPES, PROTOCOL_VERSION, Message

ARRAY_EXT = 1  # msgpack ExtType code of a numpy array
ARRAY_DTYPES = frozenset({"float16", "float32", "float64", "uint8", "int32", "int64"})


def _pack_array(a: np.ndarray) -> msgpack.ExtType:
    if a.dtype.name not in ARRAY_DTYPES:
        raise ProtocolError(f"array dtype {a.dtype} cannot be sent (allowed: {sorted(ARRAY_DTYPES)})")
    if a.ndim > MAX_ARRAY_DIMS or a.nbytes > MAX_ARRAY_BYTES:
        raise ProtocolError(f"array of shape {a.shape} ({a.nbytes} bytes) exceeds the limits")
    le = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))
    body = msgpack.packb([a.dtype.name, list(a.shape), le.tobytes()], use_bin_type=True)
    return msgpack.ExtType(ARRAY_EXT, body)


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return _pack_array(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    raise ProtocolError(f"cannot encode a value of type {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> np.ndarray:
    if code != ARRAY_EXT:
        raise ProtocolError(f"unknown msgpack extension type {code}")
    try:
        dtype_name, shape, raw = msgpack.unpackb(data, raw=False, use_list=True, max_bin_len=MAX_ARRAY_BYTES)
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise ProtocolError(f"malformed array extension: {exc}") from None
    if not isinstance(dtype_name, str) or dtype_name not in ARRAY_DTYPES:
        raise ProtocolError(f"array dtype {dtype_name!r} not allowed")
    if (
        not isinstance(shape, list)
        or len(shape) > MAX_ARRAY_DIMS
        or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s for s in shape)
    ):
        raise ProtocolError(f"array shape {shape!r:.80} invalid (at most {MAX_ARRAY_DIMS} non-negative ints)")
    if not isinstance(raw, bytes):
        raise ProtocolError("array data must be bytes")
    dtype = np.dtype(dtype_name).newbyteorder("<")
    count = int(np.prod(shape, dtype=np.int64)) if shape else 1
    if count * dtype.itemsize > MAX_ARRAY_BYTES:
        raise ProtocolError(f"array of shape {shape} exceeds {MAX_ARRAY_BYTES} bytes")
    if len(raw) != count * dtype.itemsize:
        need = count * dtype.itemsize
        raise ProtocolError(f"array data is {len(raw)} bytes, shape {shape} {dtype_name} needs {need}")
    return np.frombuffer(raw, dtype=dtype).astype(dtype.newbyteorder("="), copy=True).reshape(shape)


def encode(msg: Message) -> bytes:
    """Serialise one message (without authentication tag)."""
    kind = getattr(type(msg), "KIND", None)
    if kind not in MESSAGE_TYPES or not isinstance(msg, MESSAGE_TYPES[kind]):
        raise ProtocolError(f"not a protocol message: {type(msg).__name__}")
    fields = {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg)}
    data = msgpack.packb({"v": PROTOCOL_VERSION, "k": kind, "m": fields}, default=_default, use_bin_type=True)
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"{kind} message is {len(data)} bytes, limit {MAX_MESSAGE_BYTES}")
    return data


def decode(data: bytes) -> Message:
    """Parse and validate one message; ProtocolError with the reason if anything is wrong."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ProtocolError(f"message must be bytes, got {type(data).__name__}")
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message is {len(data)} bytes, limit {MAX_MESSAGE_BYTES}")
    if len(data) == 0:
        raise ProtocolError("empty message")
    try:
        obj = msgpack.unpackb(
            bytes(data),
            raw=False,
            strict_map_key=True,
            ext_hook=_ext_hook,
            use_list=True,
            max_bin_len=MAX_MESSAGE_BYTES,
            max_str_len=MAX_MESSAGE_BYTES,
            max_array_len=MAX_LIST,
            max_map_len=MAX_LIST,
            max_ext_len=MAX_MESSAGE_BYTES,
        )
    except ProtocolError:
        raise
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise ProtocolError(f"malformed msgpack: {exc}") from None
    if not isinstance(obj, dict) or set(obj) != {"v", "k", "m"}:
        raise ProtocolError("message must be a map with exactly the keys v, k, m")
    if obj["v"] != PROTOCOL_VERSION:
        raise ProtocolError(f"protocol version {obj['v']!r:.20} unsupported (this peer: {PROTOCOL_VERSION})")
    cls = MESSAGE_TYPES.get(obj["k"]) if isinstance(obj["k"], str) else None
    if cls is None:
        raise ProtocolError(f"unknown message kind {obj['k']!r:.40}")
    body = obj["m"]
    if not isinstance(body, dict):
        raise ProtocolError(f"{obj['k']} body must be a map")
    names = {f.name for f in dataclasses.fields(cls)}
    required = {
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    }
    extra, missing = set(body) - names, required - set(body)
    if extra or missing:
        raise ProtocolError(
            f"{obj['k']} message: unknown fields {sorted(map(str, extra))}, missing fields {sorted(missing)}"
        )
    try:
        return cls(**body)
    except ProtocolError as exc:
        raise ProtocolError(f"{obj['k']} message: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"{obj['k']} message: {exc}") from None
