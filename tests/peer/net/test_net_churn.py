"""Peers joining late, dying and coming back, over real Zenoh sessions on 127.0.0.1 (separate processes).

- a late joiner catches up with every photo published before it joined;
- a peer killed with SIGKILL mid-session does not stop the others, and its photos they already
  received are kept (in the running replicas and in their SQLite files);
- a peer joining after another died still gets the dead peer's photos (every replica serves the
  photos it holds), bit-identical to the publisher's;
- a peer that comes back with its old store file catches up with what it missed.
"""

from __future__ import annotations

import numpy as np
import pytest

from peer.net.launch import wait_until
from simulations.scenario import Scenario, ScenarioConfig

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.realdata]

TIMEOUT = 120.0


def test_late_joiner_sigkill_and_comeback(tmp_path, shared_data) -> None:
    # the scripted-scenario harness: peers as processes (folder sources, --no-jpegs), stopped on any exit
    with Scenario(tmp_path, ScenarioConfig(max_features=None)) as s:
        src = {pid: s.real_spec(pid, "lund-door", range(a, b), pid[0], shared_data)
               for pid, a, b in (("amy", 0, 2), ("bo", 2, 4), ("cy", 4, 6), ("di", 6, 7))}
        procs = [s.add(src["amy"]), s.add(src["bo"])]
        first = {"amy.a0", "amy.a1", "bo.b0", "bo.b1"}
        assert wait_until(lambda: all(p.photos() == first for p in procs), TIMEOUT), [
            p.photos() for p in procs
        ]

        # A late joiner: everything published before it joined reaches it (catch-up), and its photos reach us.
        cy = s.join("cy", spec=src["cy"])
        procs.append(cy)
        second = first | {"cy.c0", "cy.c1"}
        assert wait_until(lambda: all(p.photos() == second for p in procs), TIMEOUT), [
            p.photos() for p in procs
        ]
        assert cy.status()["counters"]["rejected"] == 0

        # SIGKILL bo: the others go on; they keep bo's photos and see it leave.
        bo = procs[1]
        s.kill("bo")
        assert bo.proc.returncode == -9
        amy = procs[0]
        assert wait_until(
            lambda: "bo" not in amy.status()["present"] and "bo" not in cy.status()["present"], 20
        )
        di = s.join("di", spec=src["di"])
        procs.append(di)
        third = second | {"di.d0"}
        assert wait_until(lambda: amy.photos() == third and cy.photos() == third, TIMEOUT), [
            amy.photos(),
            cy.photos(),
        ]
        # di joined after bo died: it gets every photo, bo's too, from the replicas that hold them
        # (copy/<amy|cy>/bo/..., listed in their PeerInfo.held), while bo is still gone.
        assert wait_until(lambda: di.photos() == third, TIMEOUT), di.photos()
        assert not bo.alive() and "bo" not in di.status()["present"]
        assert di.status()["counters"]["rejected"] == 0
        assert amy.alive() and cy.alive() and di.alive()

        # bo comes back with its old store: it catches up with cy's and di's photos.
        bo2 = s.restart("bo")
        procs[1] = bo2
        assert wait_until(lambda: bo2.photos() == third, TIMEOUT), bo2.photos()
        assert wait_until(lambda: di.photos() == third, TIMEOUT), di.photos()  # and di now gets bo's
    wd = s.peers_dir
    for p in procs:
        assert p.proc.returncode == 0, p.log()[-3000:]

    from sofa_store import Store

    s = Store(str(wd / "amy.sqlite"))
    d = Store(str(wd / "di.sqlite"))
    try:
        assert {"bo.b0", "bo.b1"} <= set(s.photo_ids())  # kept on disk after bo was killed
        assert set(s.photo_ids()) == third == set(d.photo_ids())
        for gid in ("bo.b0", "bo.b1"):  # the copy di got from a replica is the publisher's content
            fa, fd = s.features(gid), d.features(gid)
            for name in ("keypoints", "descriptors", "scales", "angles"):
                np.testing.assert_array_equal(getattr(fa, name), getattr(fd, name))
            assert d.photo_meta(gid) == s.photo_meta(gid)
    finally:
        s.close()
        d.close()
