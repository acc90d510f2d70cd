"""The rotation that centres an image point (paper 3.4, PTZ / robot cameras) and its user-facing form.

d(p) = K^-1 p / |K^-1 p| is the viewing direction of pixel p in camera coordinates (x right, y down,
z forward). The paper's axis and angle for centring p are

    axis = d(0) x d(p) (normalised here),   angle = acos(d(0) . d(p)),

with 0 the image centre: turning the camera BODY by `angle` about `axis` (expressed in the camera's
own frame) brings its optical axis onto the scene point seen at p. The world-to-camera rotation
change for Camera.rotated is the inverse: R_delta = rotation_to_center(K, p), with R_delta d(p) = d(0).

Points may be given homogeneous (3,) so that a direction behind the camera (w < 0, more than 90
degrees away) keeps its sign. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _as_h(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, float).reshape(-1)
    if p.shape == (2,):
        return np.r_[p, 1.0]
    if p.shape == (3,):
        return p
    raise ValueError(f"a point must be (2,) pixels or (3,) homogeneous, got shape {p.shape}")


def _check_K(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or abs(np.linalg.det(K)) < 1e-12:
        raise ValueError("K must be a finite invertible (3, 3) intrinsics matrix")
    return K


def direction(K: np.ndarray, p: np.ndarray) -> np.ndarray:
    """d(p) (3,): unit viewing direction in camera coordinates of pixel p (2,) or homogeneous p (3,)."""
    d = np.linalg.solve(_check_K(K), _as_h(p))
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n < 1e-300:
        raise ValueError("the point has no direction (zero homogeneous vector)")
    return d / n


def _centre_of(K: np.ndarray, center: np.ndarray | None) -> np.ndarray:
    # The paper's "0": the image centre. Without one given we use the principal point, which is the
    # image centre of an uncropped phone camera; pass (W/2, H/2) for crops.
    K = _check_K(K)
    return np.array([K[0, 2], K[1, 2]]) if center is None else np.asarray(center, float).reshape(2)


def axis_angle_to_center(
    K: np.ndarray, p: np.ndarray, center: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """Paper 3.4: (axis (3,) unit, angle in degrees) to turn the camera so that p comes to the centre.

    axis = d(0) x d(p) / |.| in the camera frame (x right, y down, z forward); angle in [0, 180].
    The axis is the zero vector when p is already at the centre (angle 0). center: pixel (2,) that
    plays the role of 0, default the principal point of K.
    """
    d0 = direction(K, _centre_of(K, center))
    dp = direction(K, p)
    angle = float(np.degrees(np.arccos(np.clip(d0 @ dp, -1.0, 1.0))))
    a = np.cross(d0, dp)
    n = np.linalg.norm(a)
    if n < 1e-12:
        if angle > 90.0:  # exactly behind: any axis perpendicular to d0 works; take the camera's y
            a = np.cross(d0, np.cross(np.array([0.0, 1.0, 0.0]), d0))
            return a / np.linalg.norm(a), angle
        return np.zeros(3), 0.0
    return a / n, angle


def axis_angle_matrix(axis: np.ndarray, angle_deg: float) -> np.ndarray:
    """Rotation matrix (3, 3) of angle_deg about the unit axis (3,) (Rodrigues, right hand)."""
    a = np.asarray(axis, float).reshape(3)
    n = np.linalg.norm(a)
    if n < 1e-12:
        return np.eye(3)
    a = a / n
    t = np.radians(angle_deg)
    A = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * A + (1 - np.cos(t)) * (A @ A)


def rotation_to_center(K: np.ndarray, p: np.ndarray, center: np.ndarray | None = None) -> np.ndarray:
    """R_delta (3, 3) for Camera.rotated: after it, the scene point seen at p is seen at the centre.

    R_delta d(p) = d(0); it is the inverse of the body rotation given by axis_angle_to_center.
    """
    axis, angle = axis_angle_to_center(K, p, center)
    return axis_angle_matrix(axis, -angle)


def pan_tilt_rotation(pan_deg: float, tilt_deg: float) -> np.ndarray:
    """R_delta (3, 3) for Camera.rotated: turn right by pan_deg, then up by tilt_deg (camera frame).

    Negative pan turns left, negative tilt turns down.
    """
    a, b = np.radians(pan_deg), np.radians(tilt_deg)
    Ry = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])  # Ry(-pan)
    Rx = np.array([[1, 0, 0], [0, np.cos(b), np.sin(b)], [0, -np.sin(b), np.cos(b)]])  # Rx(-tilt)
    return Rx @ Ry


def _pan_tilt_of(d: np.ndarray) -> tuple[float, float]:
    pan = np.degrees(np.arctan2(d[0], d[2]))
    tilt = np.degrees(np.arctan2(-d[1], np.hypot(d[0], d[2])))
    return float(pan), float(tilt)


@dataclass(frozen=True)
class RotationHint:
    """How a user should turn the camera to centre a point."""

    pan_deg: float  # turn right by this many degrees (negative: left)
    tilt_deg: float  # then up by this many degrees (negative: down)
    angle_deg: float  # total rotation angle (paper 3.4), degrees
    text: str  # e.g. "turn 12 deg right, 5 deg up" (ASCII, fit for cv2.putText)


def _words(pan: float, tilt: float, tol: float) -> str:
    parts = []
    if abs(pan) >= tol:
        parts.append(f"{abs(pan):.0f} deg {'right' if pan > 0 else 'left'}")
    if abs(tilt) >= tol:
        parts.append(f"{abs(tilt):.0f} deg {'up' if tilt > 0 else 'down'}")
    return "turn " + ", ".join(parts) if parts else "hold still"


def rotation_direction(
    K: np.ndarray, p: np.ndarray, center: np.ndarray | None = None, tolerance_deg: float = 0.5
) -> RotationHint:
    """Pan/tilt in degrees (right and up positive) that bring p to the centre, with a text for the user.

    Turning right by pan then up by tilt (pan_tilt_rotation) centres p exactly when the centre is
    the principal point; for another centre pixel the offsets of the centre are subtracted
    (exact to first order). Components under tolerance_deg are left out of the text.
    """
    pan_p, tilt_p = _pan_tilt_of(direction(K, p))
    pan_c, tilt_c = _pan_tilt_of(direction(K, _centre_of(K, center)))
    pan = (pan_p - pan_c + 180.0) % 360.0 - 180.0
    tilt = tilt_p - tilt_c
    _, angle = axis_angle_to_center(K, p, center)
    return RotationHint(pan, tilt, angle, _words(pan, tilt, tolerance_deg))
