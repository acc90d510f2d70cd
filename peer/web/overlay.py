"""The guidance overlay as vector primitives the page draws on a canvas, and its data-state.

Everything is in the pixels of the frame the phone sent (width x height). The page scales the
primitives to its canvas. The rule for "centred" is the project's one (peer.live.overlay): the
state's point is the session's final answer (not an intermediate view's point), not behind the
camera, and inside the centre region.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from peer.config import OverlayConfig
from peer.geometry.rotation import axis_angle_to_center
from peer.live.overlay import OverlayState, centre_region, direction_in_frame, in_centre_region, in_frame

SEARCHING, TURN, CENTRED, NO_OVERLAP, DONE = "searching", "turn", "centred", "no-overlap", "done"
UNCONFIRMED = "unconfirmed"  # the session ended "unconfirmed" (peer.guidance.confirm): never centred
STATES = (SEARCHING, TURN, CENTRED, NO_OVERLAP, DONE, UNCONFIRMED)
_DEFAULT = OverlayConfig()


def data_state(state: OverlayState | None, width: int, height: int, outcome: str | None) -> str:
    """searching | turn | centred | no-overlap | done | unconfirmed for the overlay element.

    done: the session ended with success; no-overlap: it ended without a point (no photo of the
    store overlaps the view) or holds none; centred: final point in the centre region; turn: a
    point to turn to; searching: no state yet or tracking lost."""
    if outcome == "success":
        return DONE
    if outcome == UNCONFIRMED or (state is not None and state.unconfirmed):
        return UNCONFIRMED
    if state is None:
        return NO_OVERLAP if outcome is not None else SEARCHING
    if state.point is None:
        return NO_OVERLAP
    if not state.tracking:
        return SEARCHING
    if state.final and not state.behind and in_centre_region(state.point, width, height):
        return CENTRED
    return TURN


def rotation_to_go(state: OverlayState | None, K: np.ndarray | None, width: int, height: int) -> float | None:
    """Degrees the camera still has to turn to bring the point to the centre (None: unknown)."""
    if state is None or state.point is None or K is None or not state.tracking:
        return None
    p = np.asarray(state.point, float)
    if not np.all(np.isfinite(p)):
        return None
    angle = float(axis_angle_to_center(np.asarray(K, float), p, np.array([width / 2.0, height / 2.0]))[1])
    return 180.0 - angle if state.behind else angle


def primitives(
    state: OverlayState | None,
    K: np.ndarray | None,
    width: int,
    height: int,
    outcome: str | None = None,
    config: OverlayConfig = _DEFAULT,
) -> dict[str, Any]:
    """JSON-ready overlay: state, rotation_deg, box (x0, y0, x1, y1), circle (x, y) or arrow
    (unit dx, dy from the centre), inliers / outliers (K, 3) lines a x + b y + c = 0, text."""
    st = data_state(state, width, height, outcome)
    out: dict[str, Any] = {
        "state": st,
        "w": int(width),
        "h": int(height),
        "box": [float(v) for v in centre_region(width, height, config)],
        "circle": None,
        "arrow": None,
        "inliers": [],
        "outliers": [],
        "rotation_deg": rotation_to_go(state, K, width, height),
        "text": "",
        "final": bool(state.final) if state is not None else False,
    }
    if state is None:
        out["text"] = "no overlapping photo" if st == NO_OVERLAP else "searching"
        return out
    if st == DONE:
        out["text"] = "success: you see it"
    elif st == NO_OVERLAP:
        out["text"] = "no overlapping photo"
    else:
        out["text"] = state.status
    if state.tracking:
        out["inliers"] = [[float(v) for v in ln] for ln in state.inlier_lines[:64]]
        out["outliers"] = [[float(v) for v in ln] for ln in state.outlier_lines[:64]]
        if state.point is not None and not state.behind and in_frame(state.point, width, height):
            out["circle"] = [float(state.point[0]), float(state.point[1])]
        else:
            d = direction_in_frame(state, width, height)
            if d is not None:
                out["arrow"] = [float(d[0]), float(d[1])]
    return out
