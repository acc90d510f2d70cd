"""Helpers shared by the network integration tests (tests/peer/net/): real photos for the peers'
folders, features messages built like a peer builds them, a raw Zenoh session to inject messages."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import zenoh

from peer.net.zenoh_config import make_config
from sofa_store import Store

SESSION = "itest"
SECRET = "correct horse battery staple"
SCALE = 0.4  # lund-door photos are 1296x1936; 0.4 keeps SIFT and the store quick on 2 cores


def lund_photos(shared_data: Path, indices: list[int], scale: float = SCALE) -> list[np.ndarray]:
    """Downscaled lund-door photos (every view overlaps, so the store has multi-view words)."""
    paths = sorted((shared_data / "lund-door" / "images").glob("*.JPG"))
    out = []
    for i in indices:
        img = cv2.imread(str(paths[i]))
        out.append(cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    return out


def write_folder(folder: Path, images: list[np.ndarray], prefix: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(images):
        cv2.imwrite(str(folder / f"{prefix}{i}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 92])
    return folder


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
