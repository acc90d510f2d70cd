"""The overlay as primitives: data-state follows the project's one centre rule (peer.live.overlay)."""

from __future__ import annotations

import numpy as np

from peer.live.overlay import OverlayState, centre_region
from peer.web.overlay import primitives
from peer.web.phone import default_K

W, H = 640, 360
K = default_K(W, H, 63.0)


def test_centred_only_for_a_final_point_in_the_centre_region() -> None:
    x0, y0, x1, y1 = centre_region(W, H)
    inside, edge_out = np.array([W / 2 + 10, H / 2 - 5]), np.array([x1 + 1, H / 2])
    assert primitives(OverlayState(point=inside, final=True), K, W, H)["state"] == "centred"
    assert primitives(OverlayState(point=inside, final=False), K, W, H)["state"] == "turn"  # intermediate view
    assert primitives(OverlayState(point=inside, final=True, behind=True), K, W, H)["state"] == "turn"
    assert primitives(OverlayState(point=edge_out, final=True), K, W, H)["state"] == "turn"
    assert primitives(OverlayState(point=inside, final=True, tracking=False), K, W, H)["state"] == "searching"
    assert primitives(OverlayState(point=None), K, W, H)["state"] == "no-overlap"
    assert primitives(None, K, W, H)["state"] == "searching"
    assert primitives(None, K, W, H, outcome="no overlapping photo")["state"] == "no-overlap"
    assert primitives(OverlayState(point=inside), K, W, H, outcome="success")["state"] == "done"


def test_circle_arrow_and_rotation_to_go() -> None:
    p = primitives(OverlayState(point=np.array([W / 2 + 100.0, H / 2])), K, W, H)
    assert p["circle"] == [W / 2 + 100.0, H / 2] and p["arrow"] is None
    assert abs(p["rotation_deg"] - np.degrees(np.arctan(100.0 / K[0, 0]))) < 1e-6
    q = primitives(OverlayState(point=np.array([-400.0, H / 2])), K, W, H)  # left, outside the frame
    assert q["circle"] is None and q["arrow"][0] < -0.99
    b = primitives(OverlayState(point=np.array([W / 2 + 100.0, H / 2]), behind=True), K, W, H)
    assert b["arrow"][0] < -0.99 and b["rotation_deg"] > 90  # behind: turn the other way, far
    lines = primitives(OverlayState(point=None, inlier_lines=np.array([[1.0, 0, -5]])), K, W, H)
    assert lines["inliers"] == [[1.0, 0.0, -5.0]]
