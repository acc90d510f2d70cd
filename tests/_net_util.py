"""Helpers shared by the network integration tests (tests/peer/net/): the session they use, a
store's fingerprint, a raw Zenoh session to inject messages. Peers, their photo folders and their
clean-up come from the scenario harness (simulations.scenario)."""

from __future__ import annotations

import hashlib
import threading
from pathlib import Path

import cv2
import numpy as np
import zenoh

from peer.net.zenoh_config import make_config
from peer.sources.base import ImageSource, SourcePhoto
from sofa_store import Store

SESSION = "itest"
SECRET = "correct horse battery staple"
def store_fingerprint(db: Path) -> dict:
    """Photo set, word count and a hash of the ranks after a from-scratch rebuild of a replica."""
    store = Store(str(db))
    try:
        store.rebuild()
        words, rx, ry = store.ranks()
        h = hashlib.sha256()
        h.update(np.asarray(words, np.int64).tobytes())
        h.update(np.round(np.asarray(rx, float), 9).tobytes())
        h.update(np.round(np.asarray(ry, float), 9).tobytes())
        return {"photos": store.photo_ids(), "words": len(words), "ranks": h.hexdigest()}
    finally:
        store.close()


def raw_session(connect: str):
    """A plain Zenoh session (no Peer) connected to the seed, for injecting messages."""
    return zenoh.open(make_config("peer", ["tcp/127.0.0.1:0"], [connect]))


def noise_image(seed: int) -> np.ndarray:
    """A (240, 320, 3) uint8 BGR photo of smooth random texture (many SIFT features, seed-determined)."""
    rng = np.random.default_rng(seed)
    small = (rng.random((30, 40, 3)) * 255).astype(np.uint8)
    return cv2.GaussianBlur(cv2.resize(small, (320, 240), interpolation=cv2.INTER_CUBIC), (3, 3), 0)


class StillSource(ImageSource):
    """A camera that cannot turn: its photos are the given images ("p00", "p01", ...), its view the first."""

    kind = "still"
    live = False

    def __init__(self, images: list[np.ndarray]) -> None:
        self.images = images

    def photos(self) -> list[SourcePhoto]:
        return [SourcePhoto(f"p{i:02d}", img) for i, img in enumerate(self.images)]

    def frame(self) -> np.ndarray:
        return self.images[0]


class SampleTap:
    """Every sample a raw subscriber receives, as (key, payload bytes)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[str, bytes]] = []

    def __call__(self, s: zenoh.Sample) -> None:
        with self.lock:
            self.samples.append((str(s.key_expr), s.payload.to_bytes()))

    def on(self, key: str) -> list[bytes]:
        with self.lock:
            return [p for k, p in self.samples if k == key]

    def all(self) -> list[tuple[str, bytes]]:
        with self.lock:
            return list(self.samples)
