"""Rebuild once, share the result (peer.net.shared_rebuild) over real Zenoh on 127.0.0.1 with real
SQLite stores: in-process peers, synthetic features with ground truth (simulations.store_synth).

- one replica (the lowest id holding the set) computes each rebuild, the others install it; all
  store fingerprints equal, and equal to a store that computed its own from the same photos;
- a late joiner installs the current generation by fetching it;
- a forged generation (validly signed by a member, words that do not fit the tree) is rejected
  with a log line and the replica computes its own (still agrees);
- a builder that leaves before it shares: the next replica computes, all converge;
- the generation bytes round-trip and a tampered byte fails their digest / decoding.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest
from _net_util import SECRET

from peer.config import NetworkConfig
from peer.net.launch import wait_until
from peer.net.node import Peer
from peer.net.zenoh_config import free_port, make_config
from simulations.store_synth import make_scene
from sofa_store import Store
from sofa_store import generation_wire as gw

pytestmark = [pytest.mark.network]

NET = dataclasses.replace(NetworkConfig(), keep_jpegs=False, rebuild_debounce_s=0.3, shared_wait_s=20.0)
TIMEOUT = 150.0  # generous: 2 cores shared by many; the wait ends as soon as the replicas agree


@pytest.fixture(scope="module")
def scene():
    return make_scene(n_photos=12, n_points=1500, max_features=400, seed=3)


def _peer(name: str, seed_ep: str, wd, listen: bool = False, net: NetworkConfig = NET, session: str = "share") -> Peer:
    zc = make_config("peer", [seed_ep], []) if listen else make_config("peer", ["tcp/127.0.0.1:0"], [seed_ep])
    return Peer(session, SECRET, name, zconf=zc, db=wd / f"{name}.db", net=net)


def _publish(p: Peer, scene, idx: list[int]) -> None:
    for i in idx:
        p.publish_photo(f"s{i:02d}", np.zeros((scene.features[i].height, scene.features[i].width), np.uint8),
                        features=scene.features[i])


def _settled(peers: list[Peer], n: int) -> bool:
    sts = [p.status()["store_state"] for p in peers]
    return all(s.get("photos") == n and s.get("unsettled") == 0 and not s.get("rebuilding") for s in sts) and len(
        {s.get("fingerprint") for s in sts}) == 1


def _rebuilds(peers: list[Peer]) -> dict[str, int]:
    out = {"computed": 0, "installed_shared": 0, "published": 0, "built_inline": 0}
    for p in peers:
        for k, v in p.status()["rebuilds"].items():
            out[k] += v
    return out


def _own_fingerprint(scene, n: int) -> str:
    """The store a replica computes on its own from the same photos (another order)."""
    s = Store(":memory:")
    for i in reversed(range(n)):
        s.add_photos([(f"p{i // 4}.s{i:02d}", scene.features[i], None, None)], rebuild=False)
    s.rebuild()
    return s.fingerprint()


def test_one_replica_computes_the_others_install_and_a_late_joiner_fetches(tmp_path, scene) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    with _peer("p0", ep, tmp_path, listen=True) as a, _peer("p1", ep, tmp_path) as b, _peer("p2", ep, tmp_path) as c:
        peers = [a, b, c]
        assert wait_until(lambda: all(len(p.present()) == 2 for p in peers), 20)
        for k, p in enumerate(peers):
            _publish(p, scene, list(range(4 * k, 4 * k + 4)))
        assert wait_until(lambda: _settled(peers, 12), TIMEOUT), [p.status()["store_state"] for p in peers]
        r = _rebuilds(peers)
        # the settle rebuild of the 12 photos: computed once (by p0, the lowest id), installed twice
        assert a.status()["rebuilds"]["computed"] >= 1 and a.status()["rebuilds"]["published"] >= 1
        assert r["installed_shared"] >= 2 and r["computed"] * 2 <= r["installed_shared"] + 2, r
        assert b.status()["rebuilds"]["computed"] == 0 and c.status()["rebuilds"]["computed"] == 0, r
        fp = a.status()["store_state"]["fingerprint"]
        assert fp == _own_fingerprint(scene, 12)
        # the status tells when each phase of the latest rebuild ended (simulations.bench.rebuild_phases)
        ph = a.status()["store_state"]["rebuild_phases"]
        assert ph["planned"] <= ph["compute_start"] <= ph["computed"] <= ph["published"], ph
        for p in (b, c):
            ph = p.status()["store_state"]["rebuild_phases"]
            assert ph["planned"] <= ph["fetch_start"] <= ph["parts_received"] <= ph["checked"] <= ph["installed"], ph
        # a late joiner: catches up the photos, fetches the generation, computes nothing
        with _peer("p3", ep, tmp_path) as d:
            assert wait_until(lambda: _settled(peers + [d], 12), TIMEOUT), d.status()["store_state"]
            assert d.status()["rebuilds"]["installed_shared"] >= 1
            assert d.status()["rebuilds"]["computed"] == 0
            assert d.status()["store_state"]["fingerprint"] == fp


def test_a_forged_generation_is_rejected_and_the_replica_computes_its_own(tmp_path, scene, caplog) -> None:
    """"p0" is a member (its key signs every part) that shares words which do not fit its tree."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    caplog.set_level(logging.WARNING, logger="havealook.peer")
    with _peer("p0", ep, tmp_path, listen=True) as a, _peer("p1", ep, tmp_path) as b:
        real_publish = a.store_replica.shared.publish

        def forged(rb, config, photo_set):
            words = {p: (g, np.roll(leaf, 7), dist, ok) for p, (g, leaf, dist, ok) in rb.words.items()}
            return real_publish(dataclasses.replace(rb, words=words), config, photo_set)

        a.store_replica.shared.publish = forged  # type: ignore[method-assign]
        assert wait_until(lambda: len(a.present()) == 1 and len(b.present()) == 1, 20)
        _publish(a, scene, [0, 1, 2, 3])
        # b's own photos only once it holds a's and knows a holds photos: else b may get all 8 in one
        # ingest batch before a's set state, build its dictionary inline and never need a's generation
        rb = b.store_replica
        assert wait_until(lambda: len(rb.photo_ids()) == 4 and rb.shared.peers_hold_photos(), 30)
        _publish(b, scene, [4, 5, 6, 7])
        assert wait_until(lambda: _settled([a, b], 8), TIMEOUT), [p.status()["store_state"] for p in (a, b)]
        assert b.status()["rebuilds"]["installed_shared"] == 0
        assert b.status()["rebuilds"]["computed"] >= 1
        assert any("generation refused" in r.getMessage() and "spot check failed" in r.getMessage()
                   for r in caplog.records), [r.getMessage() for r in caplog.records]
        assert b.status()["store_state"]["fingerprint"] == _own_fingerprint(scene, 8)


def test_the_builder_leaving_midway_the_next_replica_computes(tmp_path, scene) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    seed = _peer("p9", ep, tmp_path, listen=True)  # the seed, highest id: never the builder here
    with seed:
        a = _peer("p0", ep, tmp_path)
        a.open()
        with _peer("p1", ep, tmp_path) as b:
            assert wait_until(lambda: len(b.present()) == 2 and len(seed.present()) == 2, 20)
            a.store_replica.shared.publish = lambda *args: 0  # type: ignore[method-assign]  # never shares
            _publish(a, scene, [0, 1, 2, 3])
            _publish(b, scene, [4, 5, 6, 7])
            assert wait_until(lambda: b.status()["n_photos"] == 8 and seed.status()["n_photos"] == 8, TIMEOUT)
            assert wait_until(lambda: a.status()["rebuilds"]["computed"] >= 1, TIMEOUT)
            a.close()  # computed, never shared, gone
            assert wait_until(lambda: _settled([b, seed], 8), TIMEOUT), [p.status()["store_state"] for p in (b, seed)]
            # p1 is now the lowest id present: it computes, p9 installs its generation
            assert b.status()["rebuilds"]["computed"] >= 1
            assert seed.status()["rebuilds"]["installed_shared"] >= 1
            assert seed.status()["store_state"]["fingerprint"] == _own_fingerprint(scene, 8)


def test_generation_bytes_round_trip_and_tampering_is_refused(scene) -> None:
    a, b = Store(":memory:"), Store(":memory:")
    items = [(f"x.s{i:02d}", scene.features[i], None, None) for i in range(6)]
    a.add_photos(items, rebuild=False)
    b.add_photos(items[::-1], rebuild=False)
    b.rebuild()  # b is a generation ahead: the installed one counts on from b's own
    rb = a.prepare_rebuild()
    a.install_rebuild(rb)
    data = gw.encode_generation(rb)
    assert gw.photo_set_fingerprint(a.snapshot().state.photos) == gw.photo_set_fingerprint(b.snapshot().state.photos)
    got = gw.receive(b.snapshot(), data, max_bytes=1 << 28, fingerprint=a.fingerprint(), spot=3, salt="b",
                     tolerance=0.02)
    assert b.install_rebuild(got)
    assert b.fingerprint() == a.fingerprint() and b.generation == 3
    bad = bytearray(data)
    bad[len(bad) // 2] ^= 0xFF
    with pytest.raises(gw.GenerationRejected):
        gw.receive(b.snapshot(), bytes(bad), max_bytes=1 << 28, fingerprint=a.fingerprint(), spot=3, salt="b",
                   tolerance=0.02)
    with pytest.raises(gw.GenerationRejected, match="decompressed"):
        gw.decode_generation(data, max_bytes=1000)
