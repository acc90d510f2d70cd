"""A simulated Bob who follows the live overlay (paper 3.4) in a synthetic world.

He holds a RotatingCamera (fixed centre), looks at each preview frame's overlay state and turns
towards what it shows: the circle when the point is in the frame, the arrow's direction when it is
not, the nearest point of the epipolar line when there is only a line. His turns are human-like:
limited speed per preview frame, a gain error (overshoot or undershoot), an error in the heading
of each turn and hand tremor; all drawn from a seeded generator. When the overlay says the point is
centred (for a few frames in a row) he captures and the session takes its next step. He stops on
the session's success or failure, or when a frame/capture budget runs out: never loops forever.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from peer.geometry.camera import Camera
from peer.geometry.rotation import pan_tilt_rotation

log = logging.getLogger(__name__)

# What building a view's overlay state or JSON diagnostics may raise on an odd step result (a
# missing field, a non-numeric value): the run goes on without that figure or diagnostic.
_FIGURE_ERRORS = (ValueError, TypeError, AttributeError, LookupError)


@dataclass(frozen=True)
class UserConfig:
    max_speed_deg: float = 4.0  # largest turn per preview frame, degrees (30 fps -> 120 deg/s)
    gain: float = 0.55  # share of the remaining angle turned per frame when the point is visible
    gain_noise: float = 0.25  # std of the multiplicative gain error (> 1: overshoot), per frame
    heading_noise_deg: float = 6.0  # std of the error in the direction of each turn, degrees
    tremor_deg: float = 0.08  # std of hand tremor per frame, degrees (each axis)
    settle_frames: int = 2  # frames in a row the overlay must say "centred" before he captures
    lost_frames: int = 6  # frames in a row without any guidance before he captures anyway
    max_frames_per_step: int = 180  # preview frames in one step before he gives up and captures
    max_captures: int = 8  # captures after I^0 (intermediate views + final) before he stops
    max_frames: int = 1200  # preview frames in the whole run before he stops
    # When guidance says his view overlaps no stored photo (or offers no supporting set), he looks
    # around: turns by look_step_deg (right, then left of where he started, then further right, ...)
    # and starts again from the new view, at most look_around times. A behaviour of the user, not of
    # the guidance (paper 5 counts such a run as a failure: the default 0 keeps that protocol).
    look_around: int = 0
    look_step_deg: float = 35.0
    look_reasons: tuple[str, ...] = ("no overlapping photo", "no supporting set")


@dataclass
class StepRecord:
    """One captured view I^k and what guidance said from it."""

    camera: Camera  # ground-truth camera of the captured view
    status: str  # StepResult.status from this view
    final: bool  # whether the point shown from this view is P_T itself
    point: tuple[float, float] | None  # guidance point in this view's pixels
    seconds: float  # guidance compute time of this step (features, F, transfer, planner)
    frames: int  # preview frames fed while turning from the previous view to this one
    detail: dict = field(default_factory=dict)  # the step's diagnostics (StepResult.to_json without lines)


@dataclass
class UserRun:
    """The whole closed loop of one pair."""

    outcome: str  # "success" (session said so), a failure reason, or "budget" / "stalled"
    steps: list[StepRecord] = field(default_factory=list)  # I^0 first, then each capture
    frames: int = 0  # preview frames fed in total
    guidance_seconds: float = 0.0  # sum of step times (session start + captures)
    feed_seconds: float = 0.0  # time in session.feed (tracker + overlay transfer)
    first_overlay: object = None  # the OverlayState on I^0 (for the figure strip)
    second_overlay: object = None  # the OverlayState on I^1 right after its capture
    images: dict = field(default_factory=dict)  # "I0", "I1", "Im": captured images (BGR)
    looks: int = 0  # times he looked around and started again (UserConfig.look_around)

    @property
    def final_camera(self) -> Camera:
        return self.steps[-1].camera

    @property
    def intermediate_views(self) -> int:
        """Views captured between I^0 and the final I^m (paper's '# iterations' counts these)."""
        return max(len(self.steps) - 2, 0)


# --- geometry of a turn ----------------------------------------------------------------------


def _axis_angle(R: np.ndarray) -> tuple[np.ndarray, float]:
    ang = np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))
    if ang < 1e-12:
        return np.array([0.0, 0.0, 1.0]), 0.0
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    n = np.linalg.norm(v)
    if n < 1e-12:
        return np.array([0.0, 0.0, 1.0]), float(ang)
    return v / n, float(ang)


def rodrigues(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotation matrix (3, 3) of angle_rad about unit axis (3,)."""
    a = np.asarray(axis, float)
    a = a / max(np.linalg.norm(a), 1e-12)
    ax = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * ax + (1 - np.cos(angle_rad)) * ax @ ax


def turn_towards_pixel(K: np.ndarray, width: int, height: int, p: np.ndarray) -> tuple[np.ndarray, float]:
    """Camera-frame axis (3,) and angle (rad) that bring pixel p (2,) to the image centre.

    The camera-frame rotation R_delta with new R = R_delta @ R maps ray d(p) onto d(centre):
    rotating the scene by R_delta moves the content at p to the centre.
    """
    Kinv = np.linalg.inv(K)
    c = np.array([(width - 1) / 2.0, (height - 1) / 2.0, 1.0])
    dp = Kinv @ np.array([p[0], p[1], 1.0])
    dc = Kinv @ c
    dp /= np.linalg.norm(dp)
    dc /= np.linalg.norm(dc)
    axis = np.cross(dp, dc)
    s = np.linalg.norm(axis)
    ang = float(np.arctan2(s, dp @ dc))
    if s < 1e-12:
        return np.array([0.0, 1.0, 0.0]), 0.0
    return axis / s, ang


def turn_along_direction(direction: np.ndarray) -> np.ndarray:
    """Camera-frame rotation axis (3,) that moves the view towards image direction (dx, dy).

    Turning the view right (+x) is a rotation about the camera's -y axis in R_delta terms... we
    derive it from turn_towards_pixel's convention: content at +x comes to the centre when the axis
    is cross(d(+x), d(0)) = (0, -1, 0) scaled; same for y.
    """
    dx, dy = float(direction[0]), float(direction[1])
    axis = np.array([dy, -dx, 0.0])
    n = np.linalg.norm(axis)
    return axis / n if n > 1e-12 else np.array([0.0, 1.0, 0.0])


def nearest_on_line(line: np.ndarray, c: np.ndarray) -> np.ndarray | None:
    """The point of homogeneous line (3,) nearest to pixel c (2,), or None for a degenerate line."""
    a, b, d = (float(v) for v in line)
    n2 = a * a + b * b
    if n2 < 1e-18:
        return None
    k = (a * c[0] + b * c[1] + d) / n2
    return np.array([c[0] - k * a, c[1] - k * b])


# --- reading the overlay ---------------------------------------------------------------------


def _get(obj, *names, default=None):
    for n in names:
        if obj is not None and hasattr(obj, n):
            v = getattr(obj, n)
            if v is not None:
                return v
        if isinstance(obj, dict) and obj.get(n) is not None:
            return obj[n]
    return default


def overlay_goal(state, width: int, height: int) -> tuple[str, np.ndarray | None]:
    """What the user aims at: ("point", p) / ("arrow", dir) / ("line", p) / ("none", None).

    In the frame a circle is drawn at the point; outside it only an arrow: the user sees the
    direction, not the distance, so he turns at full speed along it.
    """
    if state is None or _get(state, "tracking", default=True) is False:
        return "none", None  # tracker lost: the overlay shows nothing reliable, he holds still
    p = _get(state, "point")
    in_view = _get(state, "in_view", default=None)
    behind = bool(_get(state, "behind", default=False))  # p is then the mirror pixel of the point
    if p is not None:
        p = np.asarray(p, float).reshape(2)
        if not np.all(np.isfinite(p)):
            p = None
    if p is not None:
        inside = (0 <= p[0] < width and 0 <= p[1] < height) if in_view is None else bool(in_view)
        if inside and not behind:
            return "point", p
        c = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
        d = c - p if behind else p - c
        n = np.linalg.norm(d)
        if n > 1e-9:
            return "arrow", d / n
    direction = _get(state, "direction")
    if direction is not None:
        d = np.asarray(direction, float).reshape(2)
        if np.all(np.isfinite(d)) and np.linalg.norm(d) > 1e-9:
            return "arrow", d / np.linalg.norm(d)
    lines = _get(state, "inlier_lines", "lines")
    if lines is not None and len(lines):
        c = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
        q = nearest_on_line(np.asarray(lines, float).reshape(-1, 3)[0], c)
        if q is not None:
            return "line", q
    return "none", None


def overlay_centred(state) -> bool:
    v = _get(state, "centred", "centered", "is_centred", default=False)
    return bool(v() if callable(v) else v)


# --- the simulated user ----------------------------------------------------------------------


class SimulatedUser:
    """Bob with his RotatingCamera, following a GuidanceSession's overlay."""

    def __init__(self, camera, config: UserConfig = UserConfig(), seed: int = 0) -> None:
        self.camera = camera  # simulations.rotating.RotatingCamera
        self.config = config
        self.rng = np.random.default_rng(seed)

    def _cam(self) -> Camera:
        return self.camera.camera

    def _turn(self, axis: np.ndarray, angle: float) -> None:
        """Apply a camera-frame turn with heading error, gain error and tremor, limited in speed."""
        cfg, rng = self.config, self.rng
        angle = angle * max(0.0, 1.0 + rng.normal(0.0, cfg.gain_noise))
        angle = min(angle, np.radians(cfg.max_speed_deg))
        # Heading error: rotate the turn axis about the optical axis (z) by a random angle.
        h = np.radians(rng.normal(0.0, cfg.heading_noise_deg))
        axis = rodrigues(np.array([0.0, 0.0, 1.0]), h) @ axis
        R = rodrigues(axis, angle)
        tremor = np.radians(rng.normal(0.0, cfg.tremor_deg, size=3))
        tremor[2] *= 0.3  # little roll: people keep the horizon level
        R = rodrigues(tremor, float(np.linalg.norm(tremor))) @ R if np.linalg.norm(tremor) > 0 else R
        self.camera.rotate(R)

    def act(self, state) -> bool:
        """One preview frame's reaction to the overlay; returns whether there was anything to follow."""
        cam = self._cam()
        kind, v = overlay_goal(state, cam.width, cam.height)
        if kind in ("point", "line"):
            axis, ang = turn_towards_pixel(cam.K, cam.width, cam.height, v)
            self._turn(axis, self.config.gain * ang)
            return True
        if kind == "arrow":
            self._turn(turn_along_direction(v), np.radians(self.config.max_speed_deg))
            return True
        return False

    def run(self, make_session) -> UserRun:
        """Run the closed loop; when it ends on a look_reasons failure, look around and start again
        (config.look_around times at most). The returned run holds every attempt's views in order.

        make_session(frame) -> GuidanceSession started from Bob's first captured view I^0.
        """
        cfg = self.config
        run = self._run_once(make_session)
        looks = 0
        pans = _look_pans(cfg.look_around, cfg.look_step_deg)
        while run.outcome in cfg.look_reasons and looks < len(pans) and run.frames < cfg.max_frames:
            self.camera.rotate(pan_tilt_rotation(pans[looks], 0.0))
            looks += 1
            again = self._run_once(make_session)
            again.steps = run.steps + again.steps
            again.frames += run.frames
            again.guidance_seconds += run.guidance_seconds
            again.feed_seconds += run.feed_seconds
            again.looks = looks
            run = again
        return run

    def _run_once(self, make_session) -> UserRun:
        cfg = self.config
        frame0 = self.camera.capture()
        t0 = time.perf_counter()
        session = make_session(frame0)
        first = session.step_result
        t_step = time.perf_counter() - t0
        run = UserRun(outcome="running")
        run.images["I0"] = frame0
        run.steps.append(
            StepRecord(self._cam(), str(first.status), bool(getattr(first, "final", False)),
                       _pt(first), t_step, 0, _detail(first))
        )
        run.guidance_seconds += t_step
        run.first_overlay = (frame0, _captured_state(session))  # the interface on I^0 itself
        if session.done:
            run.outcome = str(session.outcome)
            run.images["Im"] = frame0
            return run

        centred_run = 0
        lost_run = 0
        step_frames = 0
        captures = 0
        while True:
            if run.frames >= cfg.max_frames:
                run.outcome = "budget"
                break
            frame = self.camera.frame()
            t0 = time.perf_counter()
            state = session.feed(frame)
            run.feed_seconds += time.perf_counter() - t0
            run.frames += 1
            step_frames += 1
            if run.first_overlay[1] is None:
                run.first_overlay = (frame, state)
            centred_run = centred_run + 1 if overlay_centred(state) else 0
            should_capture = centred_run >= cfg.settle_frames
            if not should_capture:
                followed = self.act(state)
                lost_run = 0 if followed else lost_run + 1
                should_capture = lost_run >= cfg.lost_frames or step_frames >= cfg.max_frames_per_step
            if not should_capture:
                continue
            # Capture: the next view I^k, and guidance's next step from it.
            img = self.camera.capture()
            captures += 1
            t0 = time.perf_counter()
            res = session.capture(img)
            dt = time.perf_counter() - t0
            run.guidance_seconds += dt
            run.steps.append(
                StepRecord(self._cam(), str(res.status), bool(getattr(res, "final", False)),
                           _pt(res), dt, step_frames, _detail(res))
            )
            if captures == 1:
                run.images["I1"] = img
                run.second_overlay = (img, _captured_state(session))  # the interface on I^1
            run.images["Im"] = img
            centred_run = lost_run = step_frames = 0
            if session.done:
                run.outcome = str(session.outcome)
                break
            if captures >= cfg.max_captures:
                run.outcome = "budget"
                break
        return run


def _look_pans(n: int, step: float) -> list[float]:
    """Relative pans (degrees) that visit +step, -step, +2 step, -2 step, ... from the start heading."""
    out, pos = [], 0.0
    for k in range(n):
        target = step * (k // 2 + 1) * (1 if k % 2 == 0 else -1)
        out.append(target - pos)
        pos = target
    return out


def _captured_state(session):
    """The overlay state of the session's last captured view, when the session offers one."""
    f = getattr(session, "overlay_state", None)
    try:
        return f() if callable(f) else None
    except _FIGURE_ERRORS as exc:  # the figure must not break the run
        log.warning("overlay state of the captured view failed: %r", exc)
        return None


def _detail(res) -> dict:
    """The step's JSON diagnostics without its line arrays (they are large and drawn elsewhere)."""
    f = getattr(res, "to_json", None)
    if not callable(f):
        return {}
    try:
        d = f()
    except _FIGURE_ERRORS as exc:  # diagnostics must not break the run
        log.warning("step diagnostics failed: %r", exc)
        return {}
    return {k: v for k, v in d.items() if k not in ("inlier_lines", "outlier_lines")}


def _pt(res) -> tuple[float, float] | None:
    p = getattr(res, "point", None)
    if p is None:
        return None
    p = np.asarray(p, float).reshape(2)
    return (float(p[0]), float(p[1]))
