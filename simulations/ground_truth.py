"""Judging guidance against a synthetic world's ground truth (pure geometry, no rendering).

One success rule for every runner (paper 5): a run succeeds when the true projection of P_T lies,
in front of the camera, in the centre region of the final view (peer.live.overlay.in_centre_region:
the central 20% of width and height). The evaluation judges its closed loop with target_centred,
the baselines judge a transferred point by letting a perfect user centre it (judge_transfer), and
the demo and the crowd judge a responder's reported final camera (score_final_view). look_target
chooses the photo a look request asks about, the same way for the demo and the crowd.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from peer.geometry.camera import Camera
from peer.live.overlay import in_centre_region
from simulations.pairs import face_point, static_centre


def target_centred(camera: Camera, X: np.ndarray) -> bool:
    """Whether world point X (3,) projects, in front of the camera, into the centre region of its view.

    The region is the project's one definition (peer.live.overlay.in_centre_region, from
    peer.config.OverlayConfig.centre_fraction): the central 20% of width and height by default.
    """
    px, z = camera.project(np.asarray(X, float).reshape(1, 3))
    if not z[0] > 0:
        return False
    return in_centre_region(px[0], camera.width, camera.height)


def target_offset(camera: Camera, X: np.ndarray) -> float:
    """Distance of P_T's true projection from the image centre, as a share of the width (inf if behind)."""
    px, z = camera.project(np.asarray(X, float).reshape(1, 3))
    if not z[0] > 0:
        return float("inf")
    c = np.array([camera.width / 2.0, camera.height / 2.0])
    return float(np.linalg.norm(px[0] - c) / camera.width)


def score_final_view(target_X: np.ndarray, report: dict[str, Any]) -> tuple[bool, float | None]:
    """(P_T in the centre region of a responder's final view, its offset from the centre / width).

    report: the responder's final camera as WorldSource.report gives it (Camera.to_json keys); no
    camera, or P_T behind it or off to infinity, scores (False, None).
    """
    if not report or "K" not in report:
        return False, None
    cam = Camera.from_json(report)
    px, z = cam.project(target_X[None])
    if not np.isfinite(px).all() or z[0] <= 0:
        return False, None
    off = float(np.hypot(px[0, 0] - cam.width / 2, px[0, 1] - cam.height / 2) / cam.width)
    return bool(in_centre_region(px[0], cam.width, cam.height)), off


def look_target(world: Any, indices: list[int]) -> tuple[int, np.ndarray]:
    """(crowd photo index, P_T (3,) world) for a look request about one of `indices` (in that order).

    The first photo whose centre sees one static surface (simulations.pairs.static_centre, the rule of
    the evaluation's pairs: not the sky, no passer-by in front, no depth edge; P_T and its
    neighbourhood must be there for the responders too), else the first; P_T is the 3D point behind
    its centre pixel.
    """
    chosen = indices[0]
    for i in indices:
        if static_centre(world, world.crowd_cameras()[i], i):
            chosen = i
            break
    cam = world.crowd_cameras()[chosen]
    return chosen, world.point_at(cam, np.array([cam.width / 2, cam.height / 2]))


def ray_of_homogeneous(camera: Camera, p_h: np.ndarray) -> np.ndarray:
    """World unit ray (3,) of homogeneous pixel p_h (3,) (w < 0: the point lies behind the camera)."""
    d_cam = np.linalg.solve(np.asarray(camera.K, float), np.asarray(p_h, float).reshape(3))
    d = np.asarray(camera.R, float).T @ d_cam
    return d / np.linalg.norm(d)


def judge_transfer(camera: Camera, p_h: np.ndarray | None, X: np.ndarray) -> tuple[bool, float]:
    """(success, angle error in degrees) of a transferred homogeneous point p_h (3,) in camera's image.

    Success: turning the camera to centre the transferred direction (perfect user) puts the true
    P_T in the centre region.
    """
    if p_h is None or not np.all(np.isfinite(p_h)):
        return False, float("inf")
    d = ray_of_homogeneous(camera, p_h)
    true = np.asarray(X, float) - camera.center
    true /= np.linalg.norm(true)
    err = float(np.degrees(np.arccos(np.clip(d @ true, -1, 1))))
    faced = face_point(camera, camera.center + d)
    return target_centred(faced, X), err


def judge_direction(initial: Camera, d_cam: np.ndarray | None, X: np.ndarray) -> tuple[bool, float]:
    """(success, angle error deg) when Bob (true camera `initial`) turns to centre camera-frame direction d_cam (3,)."""
    if d_cam is None:
        return False, float("inf")
    return judge_transfer(initial, np.asarray(initial.K, float) @ np.asarray(d_cam, float), X)
