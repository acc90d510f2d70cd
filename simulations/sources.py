"""WorldSource: a peer's seat in a synthetic world's crowd (the `havealook.sources` plug-in "world").

Seat s of S shares the crowd photos i with i % S == s (at most photos_per_seat of them); its live
camera is Bob's rotating camera at bob_cameras(S, seed)[s] (a seat not among the crowd photos);
guide() runs the simulated user (simulations.user.SimulatedUser) who follows the overlay.
report() gives the ground truth of the final view so a demo can score success.

The camera is simulated: where $HAVEALOOK_RENDER_SOCKET names a render service
(simulations.render_service, shared by a crowd's seats) the seat asks it for its photos and frames
and holds no World; otherwise it builds the World in its own process (same images either way).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import numpy as np

from peer.geometry.camera import Camera
from peer.sources.base import ImageSource, SourcePhoto
from simulations.render_service import world_for_seat
from simulations.rotating import RotatingCamera
from simulations.scenes import SCENES
from simulations.user import SimulatedUser, UserConfig


def seat_indices(n_photos: int, seat: int, seats: int, per_seat: int | None = None) -> list[int]:
    """Crowd photo indices seat `seat` of `seats` shares: i % seats == seat, the first per_seat of them."""
    idx = [i for i in range(n_photos) if i % seats == seat]
    return idx if per_seat is None else idx[: int(per_seat)]


def seat_arguments(scene: str, seat: int, seats: int, seed: int, per_seat: int | None = None) -> list[str]:
    """The `havealook peer` source arguments of a WorldSource seat (its own process)."""
    args = ["--world", scene, "--seat", str(seat), "--seats", str(seats), "--seed", str(seed)]
    return args if per_seat is None else args + ["--photos-per-peer", str(per_seat)]


class _UserCamera:
    """What SimulatedUser holds: .camera (current Camera), rotate(R), frame() and capture() -> image."""

    def __init__(self, rotating: Any) -> None:
        self.rotating = rotating

    @property
    def camera(self) -> Camera:
        return self.rotating.camera

    def rotate(self, R_delta: np.ndarray) -> None:
        self.rotating.rotate(np.asarray(R_delta, float))

    def frame(self) -> np.ndarray:
        return self.rotating.frame()

    def capture(self) -> np.ndarray:
        out = self.rotating.capture()
        return out[0] if isinstance(out, tuple) else out  # RotatingCamera.capture -> (image, camera)


class WorldSource(ImageSource):
    kind = "world"
    can_rotate = True
    live = True

    def __init__(
        self,
        scene: str = "urban1",
        seat: int = 0,
        seats: int = 5,
        photos_per_seat: int | None = None,
        seed: int = 0,
        user_seed: int | None = None,
        look_around: int = 3,
    ) -> None:
        if scene not in SCENES:
            raise ValueError(f"unknown scene {scene!r} (known: {sorted(SCENES)})")
        if not 0 <= int(seat) < int(seats):
            raise ValueError(f"seat {seat} outside 0..{int(seats) - 1}")
        self.scene, self.seat, self.seats, self.seed = scene, int(seat), int(seats), int(seed)
        self.world = world_for_seat(scene, self.seed)  # a World, or a RemoteWorld of the render service
        self.indices = seat_indices(self.world.n_photos, self.seat, self.seats, photos_per_seat)
        bob = self.world.bob_cameras(self.seats, seed=self.seed)[self.seat]
        self.camera = _UserCamera(RotatingCamera(self.world, bob, index=10_000 + self.seat))
        self.user_seed = self.seat if user_seed is None else int(user_seed)
        self.look_around = int(look_around)  # UserConfig.look_around of the simulated user in guide()
        self.last_run: Any = None

    def photos(self) -> Iterator[SourcePhoto]:
        """Rendered one at a time, so the first is published while the others are still rendering."""
        for i in self.indices:
            img, cam = self.world.photo(i)
            yield SourcePhoto(f"c{i:03d}", img, cam.K, {"scene": self.scene, "crowd_index": i})

    @property
    def K(self) -> np.ndarray:
        return self.camera.camera.K

    def frame(self) -> np.ndarray:
        return self.camera.frame()

    def capture(self) -> np.ndarray:
        return self.camera.capture()

    def rotate(self, R_delta: np.ndarray) -> None:
        self.camera.rotate(R_delta)

    def guide(self, make_session, max_steps: int = 8) -> str:
        # A person whose view overlaps none of the crowd's photos looks around and asks again (the
        # guidance reports that failure; turning elsewhere is the user's move, not the guidance's).
        user = SimulatedUser(self.camera, replace(UserConfig(), max_captures=max_steps, look_around=self.look_around),
                             seed=self.user_seed)
        self.last_run = user.run(make_session)
        return str(self.last_run.outcome)

    def close(self) -> None:
        close = getattr(self.world, "close", None)  # a RemoteWorld's connection to the render service
        if callable(close):
            close()

    def report(self) -> dict[str, Any]:
        """Ground truth of the current (final) view: camera pose and intrinsics."""
        c = self.camera.camera
        return {
            "scene": self.scene,
            "seat": self.seat,
            "K": np.asarray(c.K).tolist(),
            "R": np.asarray(c.R).tolist(),
            "t": np.asarray(c.t).reshape(3).tolist(),
            "width": int(c.width),
            "height": int(c.height),
        }
