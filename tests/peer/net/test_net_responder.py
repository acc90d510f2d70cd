"""The responder off the ingest path, and the network path using the peer's GuidanceConfig.

Real Zenoh on 127.0.0.1: an in-process responding Peer with a fixed camera (lund-door photos), a
bystander asking, and a raw session putting bursts of signed features (synthetic photos) at the
responder's replica. The peers are the scenario harness's in-process ones (Scenario.local), with
no other member in the session.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
import zenoh
from _net_util import SECRET, SESSION, raw_session

from peer.config import GuidanceConfig, NetworkConfig
from peer.guidance import TOO_MANY_STEPS
from peer.net.launch import wait_until
from peer.net.node import ACCEPTED, Peer
from peer.net.photos import features_message
from peer.sources.base import ImageSource, SourcePhoto
from protocol import keys, seal, session_key
from simulations.scenario import Scenario, ScenarioConfig
from simulations.scenario.data import real_photos
from simulations.store_synth import make_scene
from sofa_store import StoreConfig

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.realdata]

BURST = 100  # photos in one burst
ROUNDS = 3  # measurements at most (see test_a_look_does_not_block_ingest)
# no rebuild becomes due after the first build (a rebuild would compete with the measured ingest,
# and a look waits for a due one): the bursts and the look meet the same dictionary
QUIET_STORE = replace(StoreConfig(), rebuild_growth=1e9, rebuild_fit_drop=0.0)
QUIET_NET = replace(NetworkConfig(), settle_rebuild=False, keep_jpegs=False)


class StillSource(ImageSource):
    """Shares ``images``; its camera shows ``view`` and cannot turn (a guidance of one step)."""

    kind = "still"
    live = False

    def __init__(self, images: list[np.ndarray], view: np.ndarray, prefix: str) -> None:
        self.images, self.view, self.prefix = images, view, prefix

    def photos(self) -> list[SourcePhoto]:
        return [SourcePhoto(f"{self.prefix}{i:02d}", img) for i, img in enumerate(self.images)]

    def frame(self) -> np.ndarray:
        return self.view


ALONE = ScenarioConfig(observer=False)  # only the test's own peers in the session


def _ready(p: Peer, n: int) -> None:
    assert p.wait_for_photos(n, 120), p.status()
    assert wait_until(lambda: (p.status()["store_state"].get("words") or 0) > 0, 60), p.status()["store_state"]


def _burst(z, tag: str, scene) -> list[str]:
    """Put BURST signed features messages from peer "burst" (photos burst.<tag>NNN); their global ids."""
    key = session_key(SESSION, SECRET)
    ids = [f"{tag}{i:03d}" for i in range(BURST)]
    msgs = [
        (keys.features(SESSION, "burst", pid), seal(key, features_message("burst", pid, f, None, {})))
        for pid, f in zip(ids, scene.features[:BURST], strict=True)
    ]
    for k, sealed in msgs:
        z.put(k, sealed, congestion_control=zenoh.CongestionControl.BLOCK)  # never dropped
    return [keys.global_photo_id("burst", f"{tag}{i:03d}") for i in range(BURST)]


def _ingest_rate(p: Peer, gids: list[str], t0: float) -> float:
    """Photos per second the replica stored, from the first put (wall time t0) to the last ingest."""
    assert wait_until(lambda: all(g in p.ingest_times for g in gids), 120), len(p.photo_ids())
    return len(gids) / max(max(p.ingest_times[g] for g in gids) - t0, 1e-6)


def _round(resp: Peer, asker: Peer, z, scene, r: int) -> dict:
    """One measurement: a burst without a look, a burst during a look's guidance setup, a burst
    after it; ingest rates in photos/s."""
    before = _ingest_rate(resp, _burst(z, f"a{r}", scene), time.time())
    h = asker.look("resp.l00")
    assert wait_until(lambda: "resp" in h.updates, 30), h.summary()
    assert h.updates["resp"][0].state == ACCEPTED
    t0 = time.time()  # the guidance setup starts now (no rebuild to wait for)
    during = _ingest_rate(resp, _burst(z, f"b{r}", scene), t0)
    ingest_s = max(resp.ingest_times.values()) - t0
    arrived_s = (resp.last_receive_time or t0) - t0  # the last photo of the burst reached the replica
    assert h.wait(120), h.summary()
    done = h.done["resp"]
    setup_s = h.first_step_s["resp"] - h.first_update_s["resp"]
    h.close()
    assert done.steps == 0 and done.outcome.startswith("static source"), done  # guidance ran (one view)
    after = _ingest_rate(resp, _burst(z, f"c{r}", scene), time.time())
    out = {"before": before, "during": during, "after": after, "ingest_s": ingest_s, "arrived_s": arrived_s,
           "setup_s": setup_s}
    print(f"\nround {r}: ingest photos/s before {before:.1f}, during the look {during:.1f}, after {after:.1f}; "
          f"burst arrived in {arrived_s:.2f} s, stored in {ingest_s:.2f} s, "
          f"look accepted -> first step {setup_s:.2f} s")
    return out


def test_a_look_does_not_block_ingest(shared_data, tmp_path) -> None:
    """A look request whose guidance setup runs while a burst of 100 photos arrives: the replica
    stores the burst at least half as fast as the same burst without a look (the mean of one
    just before and one just after, in the same test).

    The machine is shared (2 cores, other processes' load comes and goes) and the guidance thread
    shares the GIL with ingest, so one round may be slowed by load that is not the look's: up to
    ROUNDS rounds are measured, the best counts (as timeit takes the best of its repeats). A look
    that blocked ingest during its setup would fail every round: the setup takes several times
    longer than the burst (asserted), so a blocked burst is stored at a small share of the rate.
    """
    imgs = real_photos("lund-door", range(12), 0.4, shared_data)
    scene = make_scene(n_photos=BURST, n_points=1500, max_features=300, seed=3)
    src = StillSource(imgs[:11], imgs[11], "l")
    rounds = []
    with Scenario(tmp_path, ALONE, session=SESSION, secret=SECRET) as s:
        resp = s.local("resp", db=":memory:", source=src, net=QUIET_NET, store_config=QUIET_STORE)
        resp.publish_source_photos()
        _ready(resp, 11)
        z = raw_session(s.seed_endpoint)
        try:
            asker = s.local("asker", db=":memory:", replica=False)
            assert wait_until(lambda: "resp" in asker.present(), 20)
            time.sleep(0.5)
            for r in range(ROUNDS):
                m = _round(resp, asker, z, scene, r)
                assert m["setup_s"] > m["ingest_s"], "the burst was not ingested during the guidance setup"
                m["ratio"] = m["during"] / (0.5 * (m["before"] + m["after"]))
                rounds.append(m)
                if m["ratio"] >= 0.5:
                    break
        finally:
            z.close()
    best = max(m["ratio"] for m in rounds)
    assert best >= 0.5, rounds


def test_responder_uses_the_peers_guidance_config(shared_data, tmp_path) -> None:
    """Two responders with the same camera answer the same look; the one whose GuidanceConfig
    allows no step beyond the first view ends with "too many steps", the other as a static camera."""
    imgs = real_photos("lund-door", range(5), 0.25, shared_data)
    tight = replace(GuidanceConfig(), max_steps=0)
    # the camera shows the destination itself; the target at its top-left: found, not centred
    target = (0.15 * imgs[0].shape[1], 0.15 * imgs[0].shape[0])
    with Scenario(tmp_path, ALONE, session=SESSION, secret=SECRET) as s:
        ref = s.local("ref", db=":memory:", source=StillSource(imgs[:2], imgs[0], "r"), net=QUIET_NET)
        tp = s.local("tight", db=":memory:", source=StillSource(imgs[2:], imgs[0], "t"), net=QUIET_NET,
                     guidance=tight)
        ref.publish_source_photos()
        tp.publish_source_photos()
        for p in (ref, tp):
            _ready(p, 5)
        asker = s.local("asker", db=":memory:", replica=False)
        assert wait_until(lambda: asker.present() >= {"ref", "tight"}, 20)
        time.sleep(0.5)
        h = asker.look("ref.r00", target=target)
        assert h.wait(120), h.summary()
        done = dict(h.done)
        steps = {who: [u.state for u in ups] for who, ups in h.updates.items()}
        h.close()
    print(f"\noutcomes: {({w: d.outcome for w, d in done.items()})}, updates: {steps}")
    for who in ("ref", "tight"):
        assert steps[who][0] == ACCEPTED and len(steps[who]) == 2, steps  # accepted, then the first step
        assert steps[who][1] == steps["ref"][1]  # the same first step on the same view
    assert done["tight"].outcome == TOO_MANY_STEPS
    assert done["ref"].outcome.startswith("static source")
