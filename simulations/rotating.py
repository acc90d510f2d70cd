"""Bob's phone in a synthetic world: a fixed centre that rotates, with a live preview.

    bob = RotatingCamera(world, world.bob_cameras(1, seed=0)[0], index=7)
    frames = bob.rotate(yaw_pitch(30, 5), steps=8)   # preview frames on the way, last one at the end
    img = bob.capture()                               # a new photo (JPEG round trip); bob.camera is its camera
    bob.point_towards(pixel)                          # turn so that `pixel` comes to the centre

Because the centre does not move, any two frames are related by the homography
K R_b R_a^T K^-1 (see ``frame_homography``), which is what the live tracker relies on.
"""

from __future__ import annotations

import numpy as np

from peer.geometry.camera import Camera
from simulations.world import jpeg_round_trip


def axis_angle_matrix(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotation matrix (3, 3) about a unit axis (3,) by angle_rad (Rodrigues)."""
    a = np.asarray(axis, float)
    n = np.linalg.norm(a)
    if n < 1e-12 or abs(angle_rad) < 1e-15:
        return np.eye(3)
    a = a / n
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1 - np.cos(angle_rad)) * (k @ k)


def rotation_log(R: np.ndarray) -> tuple[np.ndarray, float]:
    """(unit axis (3,), angle in radians) of rotation matrix R."""
    c = np.clip((np.trace(R) - 1) / 2, -1, 1)
    ang = float(np.arccos(c))
    if ang < 1e-12:
        return np.array([0.0, 0.0, 1.0]), 0.0
    if np.pi - ang < 1e-6:  # 180 degrees: axis from the symmetric part
        w, v = np.linalg.eigh((R + np.eye(3)) / 2)
        return v[:, -1], ang
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(ang))
    return axis, ang


def slerp_rotations(R0: np.ndarray, R1: np.ndarray, steps: int) -> list[np.ndarray]:
    """`steps` rotations from R0 (excluded) to R1 (included) at equal angular steps."""
    if steps <= 0:
        return []
    axis, ang = rotation_log(R1 @ R0.T)
    return [axis_angle_matrix(axis, ang * k / steps) @ R0 for k in range(1, steps + 1)]


def yaw_pitch(yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """Camera-frame rotation R_delta: turn right by yaw, up by pitch, then roll (degrees).

    Camera frame: x right, y down, z forward. Positive yaw turns the view to the right, positive
    pitch turns it up.
    """
    Ry = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), -np.radians(yaw_deg))
    Rx = axis_angle_matrix(np.array([1.0, 0.0, 0.0]), -np.radians(pitch_deg))
    Rz = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.radians(roll_deg))
    return Rz @ Rx @ Ry


def rotation_to_center(K: np.ndarray, pixel: np.ndarray) -> np.ndarray:
    """Camera-frame rotation that brings the direction of `pixel` (2,) onto the optical axis."""
    d = np.linalg.solve(K, np.r_[np.asarray(pixel, float), 1.0])
    d /= np.linalg.norm(d)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(d, z)
    s = np.linalg.norm(axis)
    ang = float(np.arctan2(s, d @ z))
    return axis_angle_matrix(axis, ang) if s > 1e-12 else np.eye(3)


def frame_homography(a: Camera, b: Camera) -> np.ndarray:
    """H (3, 3) mapping pixels of camera a to camera b when both share a centre: K_b R_b R_a^T K_a^-1."""
    return b.K @ b.R @ a.R.T @ np.linalg.inv(a.K)


class RotatingCamera:
    """A camera with a fixed centre in a World that rotates by any rotation.

    index: the moment (people's positions, photometric variation) of the preview frames;
    each capture advances it so that people move between Bob's photos.
    """

    def __init__(
        self,
        world,
        camera: Camera,
        index: int | None = None,
        people: bool = True,
        jpeg_quality: int = 88,
        seed: int | None = None,
    ) -> None:
        # seed (alternative to index): moments 10_000 + seed onwards, apart from the crowd's photos
        if index is None:
            index = 0 if seed is None else 10_000 + int(seed)
        self.world = world
        self.camera = camera
        self.index = int(index)
        self._last: tuple[bytes, int, np.ndarray] | None = None
        self.people = people
        self.jpeg_quality = int(jpeg_quality)
        self.captures = 0

    @property
    def center(self) -> np.ndarray:
        return self.camera.center

    def rotate(self, R_delta: np.ndarray, steps: int = 0) -> list[np.ndarray]:
        """Turn by R_delta (camera frame, applied after the current rotation).

        Returns `steps` preview frames rendered along the way (equal angular steps, the last one at
        the new orientation); steps=0 just turns.
        """
        start = self.camera
        end = start.rotated(R_delta)
        frames = [self._render(start.rotated(R @ start.R.T)) for R in slerp_rotations(start.R, end.R, steps)]
        self.camera = end
        return frames

    def point_towards(self, pixel: np.ndarray, steps: int = 0) -> list[np.ndarray]:
        """Turn so that the scene direction of `pixel` (current view) comes to the image centre."""
        return self.rotate(rotation_to_center(self.camera.K, pixel), steps)

    def frame(self) -> np.ndarray:
        """The live preview now, (H, W, 3) uint8 BGR (no JPEG)."""
        return self._render(self.camera)

    def capture(self) -> np.ndarray:
        """Take a photo: the image after a JPEG round trip (camera: ``self.camera``). People move
        between captures (the moment index advances)."""
        return self.capture_photo()[0]

    def capture_photo(self) -> tuple[np.ndarray, Camera]:
        """Take a photo: (image after a JPEG round trip, its camera)."""
        self.captures += 1
        cam = self.camera
        img = self._render(cam)
        self.index += 1
        return jpeg_round_trip(img, self.jpeg_quality), cam

    def _render(self, cam: Camera) -> np.ndarray:
        key = np.asarray(cam.R, float).tobytes() + np.asarray(cam.t, float).tobytes()
        if self._last is not None and self._last[0] == key and self._last[1] == self.index:
            return self._last[2].copy()  # the phone did not move: same preview frame
        img = self.world.render(cam, index=self.index, people=self.people).image
        self._last = (key, self.index, img)
        return img.copy()
