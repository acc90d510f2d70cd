"""Helpers shared by the network integration tests (tests/peer/net/): the session they use, a
store's fingerprint, a raw Zenoh session to inject messages. Peers, their photo folders and their
clean-up come from the scenario harness (simulations.scenario)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import zenoh

from peer.net.zenoh_config import make_config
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
