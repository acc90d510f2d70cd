"""The simulated user follows an overlay to ground truth, within his speed, and always stops."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from peer.geometry.camera import Camera
from simulations.evaluate import target_centred
from simulations.user import (
    SimulatedUser,
    UserConfig,
    overlay_goal,
    turn_along_direction,
    turn_towards_pixel,
)


def _cam(w: int = 640, h: int = 360) -> Camera:
    K = np.array([[520.0, 0, (w - 1) / 2], [0, 520.0, (h - 1) / 2], [0, 0, 1]])
    return Camera(K, np.eye(3), np.zeros(3), w, h)


class HeldCamera:
    """Bob's phone reduced to its geometry: fixed centre, turns; frames are tiny blank images."""

    def __init__(self, camera: Camera) -> None:
        self.camera = camera
        self.turns: list[float] = []

    def rotate(self, R_delta: np.ndarray) -> None:
        ang = np.degrees(np.arccos(np.clip((np.trace(R_delta) - 1) / 2, -1, 1)))
        self.turns.append(float(ang))
        self.camera = self.camera.rotated(R_delta)

    def frame(self) -> np.ndarray:
        return np.zeros((4, 4, 3), np.uint8)

    def capture(self) -> np.ndarray:
        return self.frame()


@dataclass
class State:
    point: np.ndarray | None
    in_view: bool
    centred: bool


@dataclass
class Result:
    status: str
    point: np.ndarray | None
    final: bool


class TruthSession:
    """A guidance session that knows the truth: shows P_T's true projection in Bob's current view."""

    def __init__(self, holder: HeldCamera, X: np.ndarray, lie: bool = False) -> None:
        self.holder, self.X, self.lie = holder, X, lie
        self.done = False
        self.outcome = None
        self.step_result = Result("ok", self._point(), True)

    def _point(self):
        px, z = self.holder.camera.project(self.X[None])
        return px[0] if z[0] > 0 else None

    def feed(self, frame):
        p = self._point()
        cam = self.holder.camera
        if self.lie:  # always points the other way and never centres: the user must still stop
            return State(np.array([-1e4, cam.height / 2]), False, False)
        if p is None:  # behind: the arrow points along the x direction of the target
            xc = (cam.R @ (self.X - cam.center))[0]
            return State(np.array([cam.width * (3 if xc > 0 else -2), cam.height / 2]), False, False)
        inside = 0 <= p[0] < cam.width and 0 <= p[1] < cam.height
        return State(p, inside, target_centred(cam, self.X))

    def capture(self, frame):
        if not self.lie and target_centred(self.holder.camera, self.X):
            self.done, self.outcome = True, "success"
        self.step_result = Result("ok", self._point(), True)
        return self.step_result


def test_turn_helpers_bring_the_point_to_the_centre():
    cam = _cam()
    p = np.array([600.0, 40.0])
    axis, ang = turn_towards_pixel(cam.K, cam.width, cam.height, p)
    X = cam.center + 7.0 * cam.rays(p[None])[0]
    from simulations.user import rodrigues

    turned = cam.rotated(rodrigues(axis, ang))
    px, z = turned.project(X[None])
    assert z[0] > 0 and np.allclose(px[0], [(cam.width - 1) / 2, (cam.height - 1) / 2], atol=1e-6)
    # Turning along +x moves content from the right towards the centre.
    axis = turn_along_direction(np.array([1.0, 0.0]))
    before = cam.project(np.array([[1.0, 0.0, 5.0]]))[0][0, 0]
    after = cam.rotated(rodrigues(axis, np.radians(3))).project(np.array([[1.0, 0.0, 5.0]]))[0][0, 0]
    assert after < before


def test_overlay_goal_kinds():
    assert overlay_goal(None, 640, 360) == ("none", None)
    kind, v = overlay_goal(State(np.array([10.0, 20.0]), True, False), 640, 360)
    assert kind == "point" and np.allclose(v, [10, 20])
    kind, v = overlay_goal(State(np.array([5000.0, 180.0]), False, False), 640, 360)
    assert kind == "arrow" and v[0] > 0.99
    kind, v = overlay_goal({"point": None, "direction": (0.0, -1.0)}, 640, 360)
    assert kind == "arrow" and np.allclose(v, [0, -1])
    kind, v = overlay_goal({"inlier_lines": np.array([[1.0, 0.0, -100.0]])}, 640, 360)
    assert kind == "line" and np.allclose(v, [100, 179.5])


def _target_at(cam: Camera, yaw_deg: float, pitch_deg: float = 5.0, dist: float = 20.0) -> np.ndarray:
    a, b = np.radians(yaw_deg), np.radians(pitch_deg)
    d_cam = np.array([np.sin(a) * np.cos(b), -np.sin(b), np.cos(a) * np.cos(b)])
    return cam.center + dist * (cam.R.T @ d_cam)


def test_user_reaches_a_far_target_within_speed_and_deterministically():
    finals = []
    for _ in range(2):
        holder = HeldCamera(_cam())
        X = _target_at(holder.camera, 120.0)  # out of view, more than 100 degrees away
        cfg = UserConfig(max_speed_deg=4.0)
        user = SimulatedUser(holder, cfg, seed=3)
        run = user.run(lambda frame, h=holder, X=X: TruthSession(h, X))
        assert run.outcome == "success"
        assert target_centred(run.final_camera, X)
        assert run.frames >= 120 / 4.0 * 0.9  # limited speed: a 120-degree turn takes many frames
        assert max(holder.turns) <= 4.0 + 1.0  # speed limit, plus a little tremor
        finals.append(run.final_camera.R)
    assert np.allclose(finals[0], finals[1])  # seeded


def test_user_stops_on_budget_when_guidance_never_centres():
    holder = HeldCamera(_cam())
    X = _target_at(holder.camera, 40.0)
    cfg = UserConfig(max_frames=60, max_frames_per_step=20, max_captures=50)
    run = SimulatedUser(holder, cfg, seed=1).run(lambda f: TruthSession(holder, X, lie=True))
    assert run.outcome == "budget"
    assert run.frames <= 60
    assert not target_centred(run.final_camera, X)


class BlindSession(TruthSession):
    """Guidance that finds no overlapping photo while Bob faces away from the photographed side (a
    view within 50 degrees of the target's direction sees it), then shows the truth."""

    def __init__(self, holder: HeldCamera, X: np.ndarray) -> None:
        super().__init__(holder, X)
        cam = holder.camera
        d = (X - cam.center) / np.linalg.norm(X - cam.center)
        axis = cam.R.T @ np.array([0.0, 0.0, 1.0])
        if np.degrees(np.arccos(np.clip(d @ axis, -1, 1))) > 50.0:
            self.done, self.outcome = True, "no overlapping photo"
            self.step_result = Result("no overlapping photo", None, False)


def test_user_looks_around_when_no_photo_overlaps():
    holder = HeldCamera(_cam())
    X = _target_at(holder.camera, -75.0)  # to his left, beyond what he can be guided from here
    run = SimulatedUser(holder, UserConfig(look_around=0), seed=2).run(lambda f: BlindSession(holder, X))
    assert run.outcome == "no overlapping photo" and run.looks == 0  # the paper's protocol: a failure
    holder = HeldCamera(_cam())
    run = SimulatedUser(holder, UserConfig(look_around=3, look_step_deg=35.0), seed=2).run(
        lambda f: BlindSession(holder, X))
    # +35 (further away), then -35 (40 deg from the target: guidance works again) -> guided to success
    assert run.looks == 2 and run.outcome == "success" and target_centred(run.final_camera, X)
    assert [s.status for s in run.steps][:2] == ["no overlapping photo", "no overlapping photo"]
