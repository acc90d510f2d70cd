"""Features on demand: a stored photo's descriptors stay in the SQLite file until someone reads them.

The descriptors are ~85% of a photo's features (2,000 x 128 bytes = 256 KB a photo; keypoints,
scales and angles 32 KB): a file-backed store keeps the small arrays in memory (the observation
table, intervals and every query need them) and reads a photo's descriptors when a rebuild, a
bridge or a caller (``Store.features(pid).descriptors``: guidance matches against a stored
photo) asks, through a cache bounded in bytes (least recently used photos leave first).

``StoredFeatures`` is a ``Features`` whose ``descriptors`` attribute is that read: every consumer
of ``Features`` works unchanged. A store in memory (":memory:") keeps its descriptors in memory.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np

from sofa_store.db import DescriptorReader
from sofa_store.features import Features


class DescriptorCache:
    """The descriptors of stored photos, read through ``reader`` and kept up to ``max_bytes``
    (at least the photo read last). Thread-safe."""

    def __init__(self, reader: DescriptorReader, max_bytes: int) -> None:
        self.reader = reader
        self.max_bytes = int(max_bytes)
        self._lock = threading.Lock()
        self._cache: OrderedDict[str, np.ndarray] = OrderedDict()
        self._bytes = 0
        self.reads = 0  # photos read from the file so far (a test and a bench look)

    def get(self, photo_id: str) -> np.ndarray:
        """(N, 128) uint8, read-only."""
        with self._lock:
            a = self._cache.get(photo_id)
            if a is not None:
                self._cache.move_to_end(photo_id)
                return a
        a = self.reader.descriptors(photo_id)  # outside the lock: the reader has its own
        a.setflags(write=False)
        with self._lock:
            self.reads += 1
            if photo_id not in self._cache:
                self._cache[photo_id] = a
                self._bytes += a.nbytes
            while self._bytes > self.max_bytes and len(self._cache) > 1:
                _, old = self._cache.popitem(last=False)
                self._bytes -= old.nbytes
        return a

    def cached_bytes(self) -> int:
        return self._bytes

    def close(self) -> None:
        with self._lock:
            self._cache.clear()
            self._bytes = 0
        self.reader.close()


class StoredFeatures(Features):
    """The features of a stored photo with its descriptors in the store file (module docstring).
    Same fields as Features; ``descriptors`` is read (and cached) at each access."""

    def __init__(
        self,
        photo_id: str,
        cache: DescriptorCache,
        keypoints: np.ndarray,
        scales: np.ndarray,
        angles: np.ndarray,
        width: int,
        height: int,
    ) -> None:
        # a frozen dataclass: set the fields as its own __init__ would (shapes were checked on ingest)
        for k, v in (("keypoints", keypoints), ("scales", scales), ("angles", angles),
                     ("width", int(width)), ("height", int(height)), ("_photo_id", photo_id), ("_cache", cache)):
            object.__setattr__(self, k, v)

    @property
    def descriptors(self) -> np.ndarray:
        """(N, 128) uint8, read-only: read from the store file (or its cache)."""
        return self._cache.get(self._photo_id)  # type: ignore[attr-defined]

    def __repr__(self) -> str:
        return f"StoredFeatures({self._photo_id!r}, n={len(self.keypoints)}, {self.width}x{self.height})"  # type: ignore[attr-defined]


def lean(photo_id: str, f: Features, cache: DescriptorCache) -> StoredFeatures:
    """``f`` (the features of a photo just committed to the file) without its descriptors in memory."""
    if isinstance(f, StoredFeatures):
        return f
    return StoredFeatures(photo_id, cache, f.keypoints, f.scales, f.angles, f.width, f.height)
