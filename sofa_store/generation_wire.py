"""A rebuilt dictionary generation as bytes and back, and its checks (shared rebuilds).

A rebuild is a deterministic function of the photo set (sofa_store.rebuild.prepare), so one
replica may compute it and the others install its result (peer.net.shared_rebuild). What
travels is what ``Store.install_rebuild`` writes: ``PreparedRebuild.words`` (photo id -> a tuple
of ints / floats / numpy arrays) and ``PreparedRebuild.db_state`` (state key -> bytes or None),
serialised generically (msgpack; arrays as [dtype, shape, raw little-endian bytes]) and zlib-
compressed: a change of what is inside them does not change this module. The receiver rebuilds
the in-memory state from them as a store reopened from its file does (sofa_store.persist).

Checks before a received generation is installed (``receive``): it decodes within limits; it
covers exactly the receiver's photo set (``photo_set_fingerprint``: ids and content digests);
a spot check re-quantises a few of the receiver's own photos with the shipped tree and compares
the words with the shipped words (``spot_check``); and the store it gives has the fingerprint the
builder announced. Any failure raises GenerationRejected (one line saying why).

What the spot check compares: the rebuild assigns each feature to a leaf with the float centroids
of its last k-means pass, while the tree keeps the leaves as uint8, so re-quantising with the
stored tree puts ~0.1% of features on a sibling leaf (measured: 38 of 40,724 worded features on
a 30-photo synthetic store); the choice of one representative feature per leaf may then fall on
another feature; bridges (sofa_store.bridge) re-word features with new word ids (231 of 2,335 on
an 8-photo store). So a shipped word that is a tree leaf must be the re-quantised leaf or its
sibling, and such words must cover most worded features. A forged tree or forged words fail
both on most features.
"""

from __future__ import annotations

import dataclasses
import hashlib
import zlib
from collections.abc import Iterable, Mapping
from typing import Any

import msgpack
import numpy as np

from sofa_store import persist
from sofa_store.config import StoreConfig
from sofa_store.rebuild import PreparedRebuild
from sofa_store.state import PhotoSet, StoreState
from sofa_store.view import StoreView
from sofa_store.vocabulary import VocabTree
from sofa_store.words import representatives

FORMAT = 1  # version of the layout below; a receiver refuses others
ARRAY_DTYPES = frozenset({"bool", "uint8", "int32", "int64", "float16", "float32", "float64"})
COMPRESS_LEVEL = 1  # zlib: the word rows shrink ~4x at level 1, higher levels gain little and cost seconds


class GenerationRejected(ValueError):
    """A received generation does not fit this replica (or is malformed); the message says why."""


def photo_set_fingerprint(photos: PhotoSet) -> str:
    """sha256 (hex, 32 characters) of the sorted (photo id, content digest) pairs: equal on two
    replicas holding the same photos with the same content, whatever the order they came in."""
    h = hashlib.sha256()
    for pid in sorted(photos.features):
        h.update(pid.encode())
        h.update(b"\0")
        h.update(str(photos.digests.get(pid, "")).encode())
        h.update(b"\n")
    return h.hexdigest()[:32]


def _pack(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        if value.dtype.name not in ARRAY_DTYPES:
            raise ValueError(f"array dtype {value.dtype} cannot be shared")
        a = np.ascontiguousarray(value, dtype=value.dtype.newbyteorder("<"))
        return {"__a": [value.dtype.name, list(value.shape), a.tobytes()]}
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, bool | int | float | bytes | str) or value is None:
        return value
    if isinstance(value, tuple | list):
        return [_pack(v) for v in value]
    raise ValueError(f"a {type(value).__name__} cannot be shared")


def _unpack(value: Any) -> Any:
    if isinstance(value, dict):
        spec = value.get("__a")
        if len(value) != 1 or not isinstance(spec, list) or len(spec) != 3:
            raise GenerationRejected("malformed array in the generation")
        name, shape, raw = spec
        if name not in ARRAY_DTYPES or not isinstance(shape, list) or not isinstance(raw, bytes):
            raise GenerationRejected(f"array of dtype {name!r:.20} not allowed")
        if len(shape) > 3 or not all(isinstance(s, int) and s >= 0 for s in shape):
            raise GenerationRejected(f"array shape {shape!r:.60} invalid")
        dt = np.dtype(name).newbyteorder("<")
        if len(raw) != int(np.prod(shape, dtype=np.int64)) * dt.itemsize:
            raise GenerationRejected(f"array data is {len(raw)} bytes, shape {shape} {name} needs another size")
        a = np.frombuffer(raw, dtype=dt).reshape(shape)  # no copy: a view of the message's bytes (read-only)
        return a if dt.isnative else a.astype(dt.newbyteorder("="))
    if isinstance(value, list):
        return tuple(_unpack(v) for v in value)
    return value


def encode_generation(rb: PreparedRebuild, level: int = COMPRESS_LEVEL) -> bytes:
    """The bytes of a prepared rebuild's content (its words and db_state), zlib ``level`` (0: stored)."""
    body = {
        "format": FORMAT,
        "base_generation": int(rb.base_generation),
        "seconds": float(rb.seconds),
        "words": {str(p): _pack(tuple(row)) for p, row in sorted(rb.words.items())},
        "state": {str(k): v for k, v in sorted(rb.db_state.items())},
    }
    return zlib.compress(msgpack.packb(body, use_bin_type=True), level)


@dataclasses.dataclass(frozen=True)
class Generation:
    """A decoded shared generation: what PreparedRebuild.words / .db_state held on the builder."""

    base_generation: int
    seconds: float
    words: dict[str, tuple]
    db_state: dict[str, bytes | bytearray | None]


def decode_generation(data: bytes, max_bytes: int) -> Generation:
    """Parse ``encode_generation``'s bytes; at most ``max_bytes`` once decompressed.
    GenerationRejected when anything is malformed or too large."""
    d = zlib.decompressobj()
    try:
        raw = d.decompress(data, max_bytes)
    except zlib.error as exc:
        raise GenerationRejected(f"generation does not decompress: {exc}") from None
    if d.unconsumed_tail or not d.eof:
        raise GenerationRejected(f"generation larger than {max_bytes} bytes once decompressed (or truncated)")
    try:
        body = msgpack.unpackb(raw, raw=False, strict_map_key=True, max_bin_len=max_bytes)
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise GenerationRejected(f"generation is not msgpack: {exc}") from None
    del raw  # the decompressed bytes: the arrays below are views of ``body``'s bytes, not copies of them
    if not isinstance(body, dict) or body.get("format") != FORMAT:
        raise GenerationRejected(f"generation format {body.get('format') if isinstance(body, dict) else '?'!r:.20} "
                                 f"unsupported (this replica: {FORMAT})")
    words, state = body.get("words"), body.get("state")
    if not isinstance(words, dict) or not isinstance(state, dict):
        raise GenerationRejected("generation lacks its words or state")
    if not all(isinstance(v, bytes) or v is None for v in state.values()):
        raise GenerationRejected("generation state values must be bytes")
    base, seconds = body.get("base_generation"), body.get("seconds")
    if not isinstance(base, int) or not isinstance(seconds, float | int):
        raise GenerationRejected("generation lacks its base generation or build time")
    return Generation(base, float(seconds), {str(p): _unpack(r) for p, r in words.items()}, dict(state))


def prepared_for(view: StoreView, gen: Generation) -> PreparedRebuild:
    """The PreparedRebuild a shared generation stands for on the store whose current view is
    ``view`` (its photo set must be the one the generation was built from; its own generation
    number counts on from its own: only the number written with the words and in the SOFA blob
    differs from the builder's). GenerationRejected if it does not fit."""
    st: StoreState = view.state
    photos = st.photos
    if set(gen.words) != set(photos.features):
        raise GenerationRejected(
            f"generation covers {len(gen.words)} photos, this replica holds {len(photos.features)}"
        )
    tree_b, sofa_b = gen.db_state.get("tree"), gen.db_state.get("sofa")
    if tree_b is None or sofa_b is None:
        raise GenerationRejected("generation has no dictionary")
    new_gen = int(st.generation) + 1
    try:
        tree = VocabTree.from_bytes(tree_b)
        saved0 = persist.decode_sofa(bytes(sofa_b))  # (bytes from the wire: no copy)
        words: persist.WordRows = {}
        for p, row in gen.words.items():
            n = len(photos.features[p])
            if len(row) < 1 or any(isinstance(a, np.ndarray) and len(a) != n for a in row[1:]):
                raise GenerationRejected(f"word row of {p} does not fit its {n} features")
            words[p] = (new_gen, *row[1:])
        saved = dataclasses.replace(saved0, generation=new_gen)
        if set(saved.ids) != set(photos.features):
            raise GenerationRejected("generation ranks cover another photo set")
        d = persist.restore(photos, tree, saved, words, view.config)
    except GenerationRejected:
        raise
    except (ValueError, KeyError, IndexError, TypeError, OSError, EOFError) as exc:
        raise GenerationRejected(f"generation does not decode into a store: {type(exc).__name__}: {exc}") from None
    d.last_build_s = gen.seconds
    state = dict(gen.db_state)
    state["sofa"] = sofa_b if saved0.generation == new_gen else persist.sofa_bytes(d)
    return PreparedRebuild(int(st.generation), frozenset(photos.features), d.freeze(0), words, state, gen.seconds)


def spot_check(rb: PreparedRebuild, photo_ids: Iterable[str], photos: PhotoSet, config: StoreConfig,
               tolerance: float, min_coverage: float = 0.5) -> tuple[int, int]:
    """Re-quantise the photos ``photo_ids`` (this replica's own copies of their features) with the
    shipped tree and compare with the shipped words (module docstring). A shipped word that is a
    leaf of the tree must be the feature's re-quantised leaf or a sibling of it (same parent) on
    all but ``tolerance`` (share) of them; and such words must cover at least ``min_coverage`` of
    the features the re-quantisation words (bridges re-word some, a forgery cannot blank them
    out). Returns (differing, compared); GenerationRejected when the check fails."""
    tree = rb.state.tree
    if tree is None:
        raise GenerationRejected("generation has no dictionary")
    base = int(tree.K**tree.depth)  # bridge words lie at and above it (sofa_store.rebuild.bridge_word_base)
    differ = compared = worded = 0
    for pid in photo_ids:
        leaf, dist = tree.quantize(photos.features[pid].descriptors)
        rep = representatives(leaf, dist, config.word_radius_d2())
        shipped = np.asarray(rb.words[pid][1], np.int64)
        if shipped.shape != leaf.shape:
            raise GenerationRejected(f"spot check failed: {pid} has {len(leaf)} features, words for {len(shipped)}")
        in_tree = (shipped >= 0) & (shipped < base)
        near = (shipped == leaf) | (shipped // tree.K == leaf // tree.K)
        worded += int((rep >= 0).sum())
        compared += int(in_tree.sum())
        differ += int((in_tree & ~near).sum())
    if compared < min_coverage * worded or differ > tolerance * compared:
        raise GenerationRejected(f"spot check failed: {differ} of {compared} shipped words are not the re-quantised "
                                 f"leaf (tolerance {tolerance:.1%}); they cover {compared} of {worded} worded features")
    return differ, compared


def spot_photos(photos: Mapping[str, Any], k: int, salt: str) -> list[str]:
    """``k`` photo ids picked by a hash of ``salt`` (each replica checks others)."""
    ids = sorted(photos)
    ids.sort(key=lambda p: hashlib.sha256((salt + "\0" + p).encode()).digest())
    return ids[:k]


def receive(view: StoreView, data: bytes, *, max_bytes: int, fingerprint: str, spot: int, salt: str,
            tolerance: float) -> PreparedRebuild:
    """The checked PreparedRebuild of a shared generation's bytes for the store of ``view``
    (module docstring); GenerationRejected (one line) when any check fails."""
    rb = prepared_for(view, decode_generation(data, max_bytes))
    spot_check(rb, spot_photos(view.state.photos.features, spot, salt), view.state.photos, view.config, tolerance)
    got = StoreView(rb.state, view.config).fingerprint()
    if fingerprint and got != fingerprint:
        raise GenerationRejected(f"generation gives store fingerprint {got}, announced {fingerprint}")
    return rb
