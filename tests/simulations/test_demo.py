"""`havealook demo` end to end, small: Alice (this process) + 1 peer process on loopback Zenoh
(started by the scenario harness).

Checks the summary against a recomputation from the world's ground truth: every peer answered,
and the success count equals the number of final views whose true projection of P_T (the 3D
point behind the centre of Alice's photo) lies in the centre region.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from peer.geometry.camera import Camera
from peer.live.overlay import in_centre_region
from simulations.demo import DemoConfig, peer_line, run_demo, total_line
from simulations.world import make_world

pytestmark = pytest.mark.slow


def test_small_demo_summary_matches_ground_truth(tmp_path):
    cfg = DemoConfig(
        scene="park1",
        peers=1,
        seed=0,
        out=str(tmp_path / "demo"),
        photos_per_peer=8,
        max_features=1500,
        converge_timeout_s=240.0,
        look_timeout_s=300.0,
        session="demotest",
    )
    s = run_demo(cfg, say=lambda m: None)
    assert s["photos"] == 16
    assert s["answers"] == 1
    (a,) = s["per_peer"]
    assert a["peer"] == "bob1" and a["answered"] and a["outcome"] is not None
    # ground truth, recomputed here: Alice is the last seat (seat 1 of 2: crowd photos 1, 3, 5, ...)
    world = make_world("park1", seed=0)
    assert s["destination"].startswith("alice.c")
    i_d = int(s["destination"][len("alice.c"):])
    assert i_d % 2 == 1
    _, cam_d = world.photo(i_d)
    X = world.point_at(cam_d, np.array([cam_d.width / 2, cam_d.height / 2]))
    assert np.all(np.isfinite(X)) and np.allclose(X, s["target_X"])
    successes = 0
    for p in s["per_peer"]:
        cam = Camera.from_json(p["final_camera"])
        px, z = cam.project(X[None])
        ok = bool(z[0] > 0 and in_centre_region(px[0], cam.width, cam.height))
        assert ok == p["success"]
        successes += ok
    assert s["successes"] == successes
    # claimed successes (the system's word) and false claims are counted apart from the ground truth
    assert s["claimed"] == sum(p["outcome"] == "success" for p in s["per_peer"])
    assert s["false_claims"] == sum(p["outcome"] == "success" and not p["success"] for p in s["per_peer"])
    assert sum(s["outcomes"].values()) == 1
    # the output: one line per peer and the total
    assert peer_line(a).startswith(f"bob1: {a['outcome']} after {a['steps']} step(s), ")
    assert total_line(s, cfg.out).startswith(f"demo: 1/1 answers, {s['claimed']} claimed success, "
                                             f"{successes} on target by ground truth, {s['false_claims']} false claims")
    # the files the demo promises; the stores are deleted (no --keep), logs and status stay
    out = tmp_path / "demo"
    assert json.loads((out / "summary.json").read_text())["successes"] == successes
    strip = cv2.imread(str(out / "strips" / "bob1.png"))
    assert strip is not None and strip.shape[1] > 4 * 320  # I0, a view per step (at least one), Im, Id
    assert "bob1" in (out / "summary.md").read_text()
    assert not list((out / "peers").glob("*.sqlite")) and (out / "peers" / "bob1.log").is_file()
    assert (out / "peers" / "bob1.status.json").is_file()
