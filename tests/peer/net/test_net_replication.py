"""Replication over real Zenoh sessions on 127.0.0.1, three `havealook peer` processes:

stores converge (same photo set; same word count and rank fingerprint after a rebuild, equal to a
store built in-process from the same features in another order); forged (wrong secret) and
malformed messages are rejected with a log line and nothing is stored; duplicate and
out-of-order photos change nothing.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import zenoh
from _net_util import SECRET, SESSION, raw_session, store_fingerprint

from peer.features import extract_features
from peer.net.launch import wait_until
from peer.net.node import features_message
from protocol import PeerInfo, keys, seal, session_key, sign
from simulations.scenario import Scenario, ScenarioConfig
from simulations.scenario.data import real_photos

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.realdata]

N_PER_PEER = 2
TIMEOUT = 120.0  # generous bound for 2 busy cores; the processes are killed after it


def _put(z, key: str, data: bytes) -> None:
    z.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)


@pytest.fixture(scope="module")
def mesh(tmp_path_factory, shared_data):
    wd = tmp_path_factory.mktemp("replication")
    extra = real_photos("lund-door", [3 * N_PER_PEER, 3 * N_PER_PEER + 1], 0.3, shared_data)
    # three folder peers of the harness and nobody else (no observer): the raw session below is the
    # only other member
    with Scenario(wd, ScenarioConfig(max_features=None, real_scale=0.3, observer=False), session=SESSION,
                  secret=SECRET) as s:
        for i, pid in enumerate(["ann", "ben", "cat"]):
            s.add(s.real_spec(pid, "lund-door", range(i * N_PER_PEER, (i + 1) * N_PER_PEER), "img", shared_data))
        yield s, extra, wd


def test_replicas_converge_and_bad_messages_are_dropped(mesh) -> None:
    s, extra, wd = mesh
    procs = list(s.procs.values())
    own = {f"{p}.img{i}" for p in ("ann", "ben", "cat") for i in range(N_PER_PEER)}
    ok = wait_until(lambda: all(p.photos() == own for p in procs), TIMEOUT)
    assert ok, [sorted(p.photos()) for p in procs] + [procs[0].log()[-3000:]]

    key = session_key(SESSION, SECRET)
    # Two photos of a peer that is not running ("eve"), built exactly as a peer builds them.
    eve = [features_message("eve", f"e{i}", extract_features(img), None, {}) for i, img in enumerate(extra)]
    good = [seal(key, m) for m in eve]
    mal = features_message("mal", "x", extract_features(extra[0]), None, {})
    forged = seal(session_key(SESSION, "wrong secret"), mal)
    with raw_session(procs[0].endpoint) as z:
        time.sleep(1.0)  # let the declarations of the peers reach this session
        _put(z, keys.features(SESSION, "mal", "x"), forged)  # wrong secret
        _put(z, keys.features(SESSION, "mal", "y"), sign(key, b"\x93\x01\x02"))  # signed garbage
        _put(z, keys.features(SESSION, "mal", "z"), good[0][:-100])  # truncated: tag fails
        _put(z, keys.features(SESSION, "mal", "w"), b"not even signed")
        _put(z, keys.features(SESSION, "mal", "v"), good[0])  # valid message on another photo's key
        _put(z, keys.features(SESSION, "mal", "u"), seal(key, PeerInfo("mal")))  # wrong message kind
        # out of order, then duplicates
        _put(z, keys.features(SESSION, "eve", "e1"), good[1])
        _put(z, keys.features(SESSION, "eve", "e0"), good[0])
        for _ in range(3):
            _put(z, keys.features(SESSION, "eve", "e1"), good[1])
            _put(z, keys.features(SESSION, "eve", "e0"), good[0])
        want = own | {"eve.e0", "eve.e1"}
        ok = wait_until(lambda: all(p.photos() == want for p in procs), TIMEOUT)
        assert ok, [sorted(p.photos()) for p in procs]
        # every bad message logged as rejected, on every peer
        assert wait_until(lambda: all(p.status()["counters"]["rejected"] >= 6 for p in procs), 20)
        assert wait_until(lambda: all(p.status()["counters"]["duplicates"] >= 6 for p in procs), 20)
        _put(z, keys.features(SESSION, "eve", "e0"), good[0])  # a late duplicate changes nothing
        time.sleep(1.0)
    s.close()  # every peer leaves (SIGTERM); the count lines come when a peer leaves
    assert all(p.proc.returncode == 0 for p in procs), [(p.proc.returncode, p.log()[-2000:]) for p in procs]
    for p in procs:
        log = p.log()
        # issue 18: once per sender per minute with a count: the first rejection whole, the others
        # counted by reason (the count line comes at the minute or, here, when the peer leaves)
        assert "rejected message from mal on havealook/itest/features/mal/x: authentication failed" in log
        counts = [ln for ln in log.splitlines() if "rejected 5 more messages from mal in the last" in ln]
        assert len(counts) == 1, log[-3000:]
        for why in ("authentication failed x1", "malformed msgpack x1", "message has no authentication tag x1",
                    "features message for eve.e0 on key of mal.v x1", "a PeerInfo on a features key x1"):
            assert why in counts[0], counts[0]
        assert not any(g.startswith("mal.") for g in p.photos())

    prints = [store_fingerprint(p.db) for p in procs]
    assert prints[0]["photos"] == sorted(want)
    assert prints[0]["words"] > 0
    assert all(fp == prints[0] for fp in prints), prints

    # The same features added in reverse order into a fresh store give the same SOFA after a rebuild.
    from sofa_store import Store

    src = Store(str(procs[0].db))
    ref = Store(str(wd / "reference.sqlite"))
    try:
        for gid in reversed(src.photo_ids()):
            ref.add_photo(gid, src.features(gid), K=src.photo_K(gid))
            assert ref.add_photo(gid, src.features(gid), K=src.photo_K(gid)) is False  # idempotent
    finally:
        src.close()
        ref.close()
    assert store_fingerprint(wd / "reference.sqlite") == prints[0]


def test_replica_features_identical_to_publisher(mesh) -> None:
    """Every replica holds bit-identical features for a photo (the publisher ingests the wire form too)."""
    s, _, _ = mesh
    s.close()
    procs = list(s.procs.values())
    from sofa_store import Store

    stores = [Store(str(p.db)) for p in procs]
    try:
        for gid in stores[0].photo_ids():
            f0 = stores[0].features(gid)
            for s in stores[1:]:
                f = s.features(gid)
                for name in ("keypoints", "descriptors", "scales", "angles"):
                    np.testing.assert_array_equal(getattr(f0, name), getattr(f, name))
    finally:
        for s in stores:
            s.close()
