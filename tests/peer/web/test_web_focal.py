"""Focal length from the preview's rotation (peer.web.focal), against ground truth: exact
homographies of known K, and homographies tracked from frames rendered in a synthetic world."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from peer.config import TrackerConfig
from peer.geometry.camera import Camera
from peer.live.tracker import FrameTracker
from peer.web.focal import focal_from_rotations
from peer.web.phone import default_K
from simulations.rotating import RotatingCamera, frame_homography, yaw_pitch
from simulations.world import make_world

W, H = 640, 480


def _R(yaw: float, pitch: float, roll: float = 0.0) -> np.ndarray:
    return yaw_pitch(yaw, pitch, roll)


def test_exact_homographies_give_the_focal_whatever_the_guess() -> None:
    K = default_K(W, H, 55.0)  # the truth; the guess is the default 63 deg or far off
    Hs = [K @ _R(y, p, r) @ np.linalg.inv(K) for y, p, r in [(6, 1, 2), (-3, 5, 0), (10, -4, 5)]]
    for guess in (default_K(W, H, 63.0)[0, 0], 200.0, 3000.0):
        est = focal_from_rotations(Hs, W, H, guess)
        assert est.f == pytest.approx(K[0, 0], rel=1e-6)
        assert est.used == 3


def test_turns_about_the_optical_axis_only_give_no_focal() -> None:
    K = default_K(W, H, 55.0)
    Hs = [K @ _R(0, 0, r) @ np.linalg.inv(K) for r in (5, 20)]
    assert focal_from_rotations(Hs, W, H, 500.0).f is None
    assert focal_from_rotations(np.zeros((0, 3, 3)), W, H, 500.0).f is None
    with pytest.raises(ValueError):
        focal_from_rotations(Hs, W, H, 0.0)


def test_focal_from_tracked_frames_of_a_synthetic_world_within_two_percent() -> None:
    """Frames of a camera turning in park1 (true K at 55 deg, the gateway assumes 63 deg): the
    homographies of a free tracker (no K, no self-calibration) give f within 2% of the truth."""
    world = make_world("park1", seed=0)
    case = world.look_cases(5, seed=3)[0]
    K = default_K(W, H, 55.0)
    f_default = default_K(W, H, 63.0)[0, 0]
    bob = RotatingCamera(world, Camera(K, case.bob.R, case.bob.t, W, H), index=7)
    cfg = replace(TrackerConfig(), self_calibrate=False)
    ref, cam0 = bob.frame(), bob.camera
    tracker = FrameTracker(ref, cfg)
    Hs, truth = [], []
    for i in range(30):
        bob.rotate(yaw_pitch(0.6, 0.35 * np.cos(i / 4)))
        Ht = tracker.update(bob.frame())
        if Ht is not None and i % 5 == 4:
            Hs.append(Ht)
            truth.append(frame_homography(cam0, bob.camera))
    assert len(Hs) >= 4
    est = focal_from_rotations(Hs, W, H, f_default)
    err = abs(est.f - K[0, 0]) / K[0, 0]
    print(f"focal from {len(Hs)} tracked homographies: {est.f:.1f} px, truth {K[0, 0]:.1f} px "
          f"(default FOV {f_default:.1f} px, {abs(f_default - K[0, 0]) / K[0, 0]:.1%} off): error {err:.2%}")
    assert err < 0.02
    assert abs(focal_from_rotations(truth, W, H, f_default).f - K[0, 0]) < 1e-6 * K[0, 0]
