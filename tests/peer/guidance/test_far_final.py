"""A far final answer from nearly parallel lines (GuidanceConfig.final_line_angle_err, planner._well_determined).

Two lines crossing at 3 deg meet ~19,000 px off a 1280-wide view (about 86 deg from its axis). Their
crossing's std from the line fits alone (80 px) is small against that distance, so it passes as a
final answer; with each line's direction uncertain by 0.01 rad, the crossing slides
dist x 0.01 / sin(3 deg) ~ 3,600 px along them: no longer final. Lines crossing at 60 deg stay final.
"""

from __future__ import annotations

import numpy as np

from peer.config import GuidanceConfig
from peer.geometry.ept import Transfer
from peer.guidance.planner import _well_determined
from peer.guidance.support import SupportedPoint


def _crossing(angle_deg: float, at: np.ndarray) -> SupportedPoint:
    lines = []
    for a in (0.0, angle_deg):
        n = np.array([-np.sin(np.radians(a)), np.cos(np.radians(a))])
        lines.append([n[0], n[1], -float(n @ at)])
    t = Transfer(at, np.ones(2, bool), np.zeros(2), 0.05, 80.0, np.array([1.0, 0.0]), "ok")
    return SupportedPoint(t, ["a", "b"], np.array(lines), np.zeros((0, 3)), ["a", "b"])


def test_nearly_parallel_lines_far_off_are_no_final_answer_with_a_line_direction_error():
    size = (1280, 720)
    far = np.array([640.0 + 19_000.0, 360.0])
    off, on = GuidanceConfig(), GuidanceConfig(final_line_angle_err=0.01)
    assert _well_determined(_crossing(3.0, far), size, off, angular=True)  # the default: as before
    assert not _well_determined(_crossing(3.0, far), size, on, angular=True)
    assert _well_determined(_crossing(60.0, far), size, on, angular=True)
    assert _well_determined(_crossing(3.0, far), size, on)  # intermediate points: unchanged
