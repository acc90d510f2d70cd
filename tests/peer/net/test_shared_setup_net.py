"""Set up once, share it, over real Zenoh on 127.0.0.1 (peer.net.responder): three responders
holding the same store answer a look; the one the look elects computes the guidance setup and
puts it, the two others install it (their first step is the builder's own on the same view);
a setup the builder forges (signed by the member, but for another store, or naming photos out of
order) is refused with a log line, and each computes its own, with the same answer.

The peers are the scenario harness's in-process ones (Scenario.local), with fixed cameras on
lund-door photos (each shares 4; all show the 12th), and a bystander asking.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import pytest
from _net_util import SECRET, SESSION

from peer.config import NetworkConfig
from peer.net.launch import wait_until
from peer.net.node import ACCEPTED
from peer.net.responder import Responder
from peer.sources.base import ImageSource, SourcePhoto
from simulations.scenario import Scenario, ScenarioConfig
from simulations.scenario.data import real_photos

pytestmark = [pytest.mark.network, pytest.mark.realdata]

NET = dataclasses.replace(NetworkConfig(), keep_jpegs=False, rebuild_debounce_s=0.3)
NAMES = ("ra", "rb", "rc")


class StillSource(ImageSource):
    """Shares ``images``; its camera shows ``view`` and cannot turn (a guidance of one step)."""

    kind = "still"
    live = False

    def __init__(self, images, view, prefix: str) -> None:
        self.images, self.view, self.prefix = images, view, prefix

    def photos(self) -> list[SourcePhoto]:
        return [SourcePhoto(f"{self.prefix}{i:02d}", img) for i, img in enumerate(self.images)]

    def frame(self):
        return self.view


def _counts(p) -> dict[str, int]:
    c = p.status()["counters"]
    return {k: c.get(f"setup_{k}", 0) for k in ("computed", "installed", "published", "rejected", "waited_out")}


def _look(asker, peers, photo: str) -> tuple[dict, dict]:
    """Ask one look; (each responder's first step state, each responder's setup counters added by it)."""
    before = {p.peer_id: _counts(p) for p in peers}
    h = asker.look(photo)
    assert h.wait(120), h.summary()
    steps = {who: [(u.state, u.point) for u in ups] for who, ups in h.updates.items()}
    h.close()
    for who in NAMES:
        assert steps[who][0][0] == ACCEPTED and len(steps[who]) == 2, steps
    after = {p.peer_id: _counts(p) for p in peers}
    added = {w: {k: after[w][k] - before[w][k] for k in after[w]} for w in after}
    return {w: steps[w][1] for w in NAMES}, added


@pytest.fixture(scope="module")
def imgs(shared_data):
    return real_photos("lund-door", range(12), 0.4, shared_data)


def test_one_responder_sets_up_the_others_install_a_forged_one_is_refused(imgs, tmp_path, monkeypatch,
                                                                           caplog) -> None:
    caplog.set_level(logging.INFO, logger="havealook.peer")
    with Scenario(tmp_path, ScenarioConfig(observer=False), session=SESSION, secret=SECRET) as s:
        peers = [s.local(n, db=":memory:", source=StillSource(imgs[4 * i:4 * i + 4], imgs[11], n[1]),
                         net=NET) for i, n in enumerate(NAMES)]
        for p in peers:
            p.publish_source_photos()

        def settled() -> bool:
            st = [p.status()["store_state"] for p in peers]
            return all(x.get("photos") == 12 and x.get("unsettled") == 0 and not x.get("rebuilding")
                       for x in st) and len({x.get("fingerprint") for x in st}) == 1

        assert wait_until(settled, 150), [p.status()["store_state"] for p in peers]
        asker = s.local("asker", db=":memory:", replica=False)
        assert wait_until(lambda: asker.present() >= set(NAMES), 20)
        # every responder hears the others' photo sets (the election's candidates)
        assert wait_until(lambda: all(len(p.store_replica.shared.peers_with_set(
            p.store_replica.shared.photo_set)) == 2 for p in peers), 20)
        time.sleep(0.5)

        first, added = _look(asker, peers, "ra.a00")
        assert sum(a["published"] for a in added.values()) == 1, added
        assert sum(a["computed"] for a in added.values()) == 1, added  # one setup computed for three
        assert sum(a["installed"] for a in added.values()) == 2, added
        assert len(set(first.values())) == 1, first  # one view shown to all: the same first step (state, point)

        # the builder (whoever the look elects) signs a setup computed for another store
        real = Responder._publish_setup

        def other_store(self, req, sess, snapshot, setup_s):
            class Other:
                def fingerprint(self) -> str:
                    return "0123456789abcdef"
            return real(self, req, sess, Other(), setup_s)

        monkeypatch.setattr(Responder, "_publish_setup", other_store)
        second, added = _look(asker, peers, "rb.b01")
        assert sum(a["rejected"] for a in added.values()) == 2, added
        assert sum(a["computed"] for a in added.values()) == 3 and not any(a["installed"] for a in added.values())
        assert len(set(second.values())) == 1, second
        assert any("setup refused" in r.getMessage() and "another store" not in r.getMessage()
                   and "computed on the store 0123456789abcdef" in r.getMessage() for r in caplog.records)

        # ... and one whose photos are not those this store gives for I_d (a forged body)
        import peer.net.responder as responder_mod

        real_export = responder_mod.export_setup

        def reordered(sess):
            e = real_export(sess)
            return dataclasses.replace(e, ids=tuple(reversed(e.ids)))

        monkeypatch.setattr(Responder, "_publish_setup", real)
        monkeypatch.setattr(responder_mod, "export_setup", reordered)
        third, added = _look(asker, peers, "rc.c02")
        assert sum(a["rejected"] for a in added.values()) == 2, added
        assert sum(a["computed"] for a in added.values()) == 3 and not any(a["installed"] for a in added.values())
        assert len(set(third.values())) == 1, third
        # a sender's second rejection within the reject log's interval is only counted (peer.net.wire
        # RejectLog): when this look elects the same builder as the last, its reason is in the count line
        for p in peers:
            p.wire.rejects.flush()
        assert any("setup refused" in r.getMessage() and "first photos" in r.getMessage() for r in caplog.records)
