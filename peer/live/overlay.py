"""The guidance overlay on the live preview (paper 3.4) and the project's one centre region.

The point p is a circle when it is inside the frame and an arrow from the centre towards it (ending
near the border) when it is outside or behind the camera; epipolar lines are drawn green (inliers)
and red (outliers); the centre region is a box, and once p lies in it the state reads
"centred - capture". A session that found the target near the centre but could not confirm it
(outcome "unconfirmed", peer.guidance.confirm) shows its own state: never "centred", the box and
the point in the unconfirmed colour and UNCONFIRMED_TEXT. The overlay is always drawn on a copy
of the frame.

OverlayState is moved from the captured view into a preview frame by the tracker's homography H
(state_in_frame): p_j = H p, l_j = H^-T l.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from peer.config import OverlayConfig
from peer.geometry.homography import transform_lines, transform_points_h

CENTRED_TEXT = "centred - capture"
UNCONFIRMED_TEXT = "not confirmed - the target is not found here"
_DEFAULT = OverlayConfig()  # frozen, shared default


def _lines(a: np.ndarray | None) -> np.ndarray:
    a = np.zeros((0, 3)) if a is None else np.asarray(a, float)
    if a.size == 0:
        return np.zeros((0, 3))
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"lines must be (K, 3), got shape {a.shape}")
    return a


@dataclass(frozen=True)
class OverlayState:
    """What the overlay shows on one frame; every coordinate is in that frame's pixels."""

    point: np.ndarray | None = None  # (2,) px of the guided point (may lie outside the frame), None: unknown
    inlier_lines: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (K, 3) a x + b y + c = 0
    outlier_lines: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (K, 3) drawn red
    centred: bool = False  # the point is inside the centre region: the user should capture
    status: str = ""  # text shown to the user (ASCII), e.g. "turn 20 deg right" or CENTRED_TEXT
    step: int = 0  # guidance step (0 = from the initial view I^0)
    behind: bool = False  # the point is behind the camera (> 90 deg away): point is its mirror image
    final: bool = True  # the point is the target P_T itself (False: an intermediate point)
    tracking: bool = True  # False when the tracker lost this frame (the state is the last known one)
    unconfirmed: bool = False  # the session ended "unconfirmed": the point is not confirmed, never centred

    def __post_init__(self) -> None:
        if self.point is not None:
            p = np.asarray(self.point, float).reshape(-1)
            if p.shape != (2,):
                raise ValueError(f"point must be (2,) px or None, got shape {np.shape(self.point)}")
            object.__setattr__(self, "point", p)
        object.__setattr__(self, "inlier_lines", _lines(self.inlier_lines))
        object.__setattr__(self, "outlier_lines", _lines(self.outlier_lines))

    def to_json(self) -> dict:
        """JSON-ready dict (lists of floats)."""
        return {
            "point": None if self.point is None else [float(v) for v in self.point],
            "inlier_lines": self.inlier_lines.tolist(),
            "outlier_lines": self.outlier_lines.tolist(),
            "centred": bool(self.centred),
            "status": self.status,
            "step": int(self.step),
            "behind": bool(self.behind),
            "final": bool(self.final),
            "tracking": bool(self.tracking),
            "unconfirmed": bool(self.unconfirmed),
        }


# --- the centre region (defined once: OverlayConfig.centre_fraction) --------------------------


def centre_region(width: int, height: int, config: OverlayConfig = _DEFAULT) -> tuple[float, ...]:
    """(x0, y0, x1, y1) px of the centre region: |x - W/2| <= f/2 W and |y - H/2| <= f/2 H."""
    hx, hy = config.centre_fraction / 2 * width, config.centre_fraction / 2 * height
    return (width / 2 - hx, height / 2 - hy, width / 2 + hx, height / 2 + hy)


def in_centre_region(
    point: np.ndarray | None, width: int, height: int, config: OverlayConfig = _DEFAULT
) -> bool:
    """Whether pixel point (2,) lies in the centre region of a width x height frame (None: False)."""
    if point is None:
        return False
    p = np.asarray(point, float).reshape(2)
    if not np.all(np.isfinite(p)):
        return False
    x0, y0, x1, y1 = centre_region(width, height, config)
    return bool(x0 <= p[0] <= x1 and y0 <= p[1] <= y1)


def in_frame(point: np.ndarray | None, width: int, height: int) -> bool:
    """Whether pixel point (2,) lies inside a width x height frame."""
    if point is None:
        return False
    p = np.asarray(point, float).reshape(2)
    return bool(np.all(np.isfinite(p)) and 0 <= p[0] < width and 0 <= p[1] < height)


def direction_in_frame(state: OverlayState, width: int, height: int) -> np.ndarray | None:
    """Unit image direction (dx, dy) from the frame centre towards the point (y down), or None.

    For a point behind the camera the pixel is the mirror image, so the direction is reversed.
    """
    if state.point is None:
        return None
    v = state.point - np.array([width / 2, height / 2])
    if state.behind:
        v = -v
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-9:
        return None
    return v / n


def _turn_text(d: np.ndarray | None) -> str:
    if d is None:
        return ""
    parts = []
    # say both components only when the smaller one matters (over ~22 degrees of image direction)
    if abs(d[0]) > 0.38:
        parts.append("right" if d[0] > 0 else "left")
    if abs(d[1]) > 0.38:
        parts.append("down" if d[1] > 0 else "up")
    return "turn " + " and ".join(parts)


def with_frame_status(
    state: OverlayState, width: int, height: int, config: OverlayConfig = _DEFAULT
) -> OverlayState:
    """The state with `centred` and a default `status` for a width x height frame.

    Status: UNCONFIRMED_TEXT (never centred) when the session could not confirm the target;
    CENTRED_TEXT when centred; "rotate to centre the circle" when the point is in the
    frame; "turn left/right/up/down" when outside; "tracking lost - point back at the last view"
    when the tracker lost the frame; "no point" without a point.
    """
    centred = (not state.behind) and in_centre_region(state.point, width, height, config)
    if state.unconfirmed:
        status = UNCONFIRMED_TEXT
        centred = False
    elif not state.tracking:
        status = "tracking lost - point back at the last view"
        centred = False
    elif state.point is None:
        status = "no point"
    elif centred:
        status = CENTRED_TEXT if state.final else "centred - capture (intermediate view)"
    elif not state.behind and in_frame(state.point, width, height):
        status = "rotate to centre the circle"
    else:
        status = _turn_text(direction_in_frame(state, width, height))
    return replace(state, centred=centred, status=status)


def state_in_frame(
    state: OverlayState,
    H: np.ndarray | None,
    size: tuple[int, int] | None = None,
    config: OverlayConfig = _DEFAULT,
) -> OverlayState:
    """The state of the captured view moved into a preview frame by H (3, 3) (captured px -> frame px).

    p_j = H p (the sign of w marks points behind the camera), l_j = H^-T l. H None (tracker lost):
    the state is returned with tracking=False and centred=False. size (width, height) of the frame:
    when given, `centred` and `status` are recomputed for it (with_frame_status).
    """
    if H is None:
        out = replace(state, tracking=False, centred=False)
        return with_frame_status(out, *size, config) if size is not None else out
    H = np.asarray(H, float)
    if H.shape != (3, 3):
        raise ValueError(f"H must be (3, 3), got {H.shape}")
    point, behind = None, state.behind
    if state.point is not None:
        q = transform_points_h(H, state.point[None])[0]
        if state.behind:
            q = -q
        w = q[2]
        behind = bool(w < 0)
        if abs(w) < 1e-12:  # at 90 degrees: far away, in the direction of q[:2]
            w = -1e-12 if behind else 1e-12
        point = q[:2] / w  # behind: the mirror pixel, direction_in_frame turns it back
    out = replace(
        state,
        point=point,
        behind=behind,
        inlier_lines=transform_lines(H, state.inlier_lines),
        outlier_lines=transform_lines(H, state.outlier_lines),
        tracking=True,
    )
    return with_frame_status(out, *size, config) if size is not None else out


# --- drawing --------------------------------------------------------------------------------


def _clip_line(line: np.ndarray, width: int, height: int) -> tuple[tuple[int, int], tuple[int, int]] | None:
    a, b, c = (float(v) for v in line)
    pts = []
    if abs(b) > 1e-12:
        for x in (0.0, width - 1.0):
            y = -(a * x + c) / b
            if 0 <= y <= height - 1:
                pts.append((x, y))
    if abs(a) > 1e-12:
        for y in (0.0, height - 1.0):
            x = -(b * y + c) / a
            if 0 <= x <= width - 1:
                pts.append((x, y))
    if len(pts) < 2:
        return None
    pts.sort()
    p, q = pts[0], pts[-1]
    return (round(p[0]), round(p[1])), (round(q[0]), round(q[1]))


def _border_point(d: np.ndarray, width: int, height: int, margin: float) -> np.ndarray:
    """Where the ray from the centre along unit d leaves the frame shrunk by margin."""
    c = np.array([width / 2, height / 2])
    hx, hy = max(width / 2 - margin, 1.0), max(height / 2 - margin, 1.0)
    s = min(hx / abs(d[0]) if abs(d[0]) > 1e-12 else np.inf, hy / abs(d[1]) if abs(d[1]) > 1e-12 else np.inf)
    return c + s * d


def draw_overlay(
    frame: np.ndarray, state: OverlayState, config: OverlayConfig = _DEFAULT
) -> np.ndarray:
    """A copy of frame (H, W, 3) or (H, W) uint8 with the overlay drawn; the input is not modified.

    Lines first (inliers green, outliers red), then the centre region box, then the circle (point
    inside the frame) or the arrow (outside / behind: from the centre towards the point, its tip at
    the border), then the status text. Green box and circle when state.centred, orange
    (OverlayConfig.unconfirmed_colour) box, circle and text when state.unconfirmed. A state with
    tracking=False (tracker lost) shows only the box and its status.
    """
    frame = np.asarray(frame)
    if frame.dtype != np.uint8 or frame.ndim not in (2, 3) or (frame.ndim == 3 and frame.shape[2] != 3):
        raise ValueError(f"frame must be (H, W) or (H, W, 3) uint8, got {frame.shape} {frame.dtype}")
    out = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR) if frame.ndim == 2 else frame.copy()
    h, w = out.shape[:2]
    s = max(w / 1280.0, 0.25)  # sizes in the config are for a 1280-wide frame
    thick = max(2, round(config.line_thickness * s))  # 1-px anti-aliased lines vanish on a phone
    layers = ((state.inlier_lines, config.inlier_colour), (state.outlier_lines, config.outlier_colour))
    if not state.tracking:  # the coordinates are those of another frame: show only box and status
        layers = ()
    for lines, colour in layers:
        for line in lines:
            seg = _clip_line(line, w, h)
            if seg is not None:
                cv2.line(out, seg[0], seg[1], colour, thick, cv2.LINE_AA)
    x0, y0, x1, y1 = centre_region(w, h, config)
    box_colour = config.centred_colour if state.centred else config.box_colour
    colour = config.centred_colour if state.centred else config.point_colour
    if state.unconfirmed:
        box_colour = colour = config.unconfirmed_colour
    cv2.rectangle(out, (round(x0), round(y0)), (round(x1), round(y1)), box_colour, thick, cv2.LINE_AA)
    if not state.tracking:
        pass
    elif state.point is not None and not state.behind and in_frame(state.point, w, h):
        c = (round(state.point[0]), round(state.point[1]))
        r = max(3, round(config.circle_radius * s))
        cv2.circle(out, c, r, colour, max(2, thick + 1), cv2.LINE_AA)
        cv2.circle(out, c, 2, colour, -1, cv2.LINE_AA)
    else:
        d = direction_in_frame(state, w, h)
        if d is not None:
            tip = _border_point(d, w, h, config.arrow_margin * s)
            tail = tip - d * min(config.arrow_length * s, np.linalg.norm(tip - np.array([w / 2, h / 2])))
            cv2.arrowedLine(out, (round(tail[0]), round(tail[1])), (round(tip[0]), round(tip[1])), colour,
                            max(2, thick + 2), cv2.LINE_AA, tipLength=0.3)
    if state.status:
        text = state.status.encode("ascii", "replace").decode("ascii")  # Hershey fonts are ASCII only
        scale, tt = 0.8 * s * 1.2, max(1, round(2 * s))
        org = (round(12 * s), round(36 * s))
        cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), tt + 2, cv2.LINE_AA)
        fg = colour if state.centred or state.unconfirmed else (255, 255, 255)
        cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, fg, tt, cv2.LINE_AA)
    return out
