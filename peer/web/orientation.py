"""The phone's rotation from the browser's DeviceOrientation event, as the camera's rotation.

A ``deviceorientation`` event gives alpha, beta, gamma (degrees): the device frame (x to the right
of the screen, y to its top, z out of the screen towards the user) turned into the earth frame by
R = Rz(alpha) Rx(beta) Ry(gamma) (W3C DeviceOrientation, intrinsic Z-X'-Y''). The rear camera
looks along -z of the device; its image (x right, y down, as the page shows it) is turned by the
screen's angle (``screen.orientation.angle``, 0/90/180/270 degrees) about that axis. So a camera
ray v_c is the device vector C^T v_c with

    C = [[cos s, -sin s, 0], [-sin s, -cos s, 0], [0, 0, -1]]   (rows: the camera's axes, device coords)

and the rotation from frame i's camera to frame j's is R_ji = C R_j^T R_i C^T; the homography of a
pure rotation is K R_ji K^-1. Only such differences are used: the earth frame's heading (alpha's
zero, magnetometer-dependent) cancels out.
"""

from __future__ import annotations

import math

import numpy as np


def device_rotation(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """(3, 3) rotation device -> earth of a deviceorientation event (degrees)."""
    a, b, g = (math.radians(v) for v in (alpha, beta, gamma))
    ca, sa, cb, sb, cg, sg = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(g), math.sin(g)
    Rz = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cb, -sb], [0.0, sb, cb]])
    Ry = np.array([[cg, 0.0, sg], [0.0, 1.0, 0.0], [-sg, 0.0, cg]])
    return Rz @ Rx @ Ry


def device_to_camera(screen_deg: float) -> np.ndarray:
    """(3, 3) C: device vector -> rear-camera vector (x right, y down of the image as the page shows
    it) for a screen turned by screen_deg (0, 90, 180, 270)."""
    s = math.radians(screen_deg)
    cs, ss = math.cos(s), math.sin(s)
    return np.array([[cs, -ss, 0.0], [-ss, -cs, 0.0], [0.0, 0.0, -1.0]])


def camera_to_earth(alpha: float, beta: float, gamma: float, screen_deg: float = 0.0) -> np.ndarray:
    """(3, 3) rotation rear-camera -> earth of one event: R C^T."""
    return device_rotation(alpha, beta, gamma) @ device_to_camera(screen_deg).T


def relative_rotation(Rwc_i: np.ndarray, Rwc_j: np.ndarray) -> np.ndarray:
    """(3, 3) rotation camera of frame i -> camera of frame j from their camera -> earth rotations."""
    return np.asarray(Rwc_j, float).T @ np.asarray(Rwc_i, float)


def predicted_homography(K: np.ndarray, Rwc_i: np.ndarray, Rwc_j: np.ndarray) -> np.ndarray:
    """(3, 3) H = K R_ji K^-1: pixels of frame i -> frame j for a pure rotation of the camera."""
    K = np.asarray(K, float)
    return K @ relative_rotation(Rwc_i, Rwc_j) @ np.linalg.inv(K)


def device_angles(R: np.ndarray) -> tuple[float, float, float]:
    """(alpha, beta, gamma) degrees of a device -> earth rotation (the inverse of device_rotation) in
    the event's ranges: alpha [0, 360), beta [-180, 180), gamma [-90, 90): what a phone's sensor
    would report, for simulations and tests."""
    R = np.asarray(R, float)
    beta = math.degrees(math.asin(max(-1.0, min(1.0, R[2, 1]))))
    gamma = math.degrees(math.atan2(-R[2, 0], R[2, 2]))
    alpha = math.degrees(math.atan2(-R[0, 1], R[1, 1]))
    if abs(gamma) > 90.0:  # the same rotation as (alpha + 180, 180 - beta, gamma -+ 180)
        alpha, beta, gamma = alpha + 180.0, 180.0 - beta, gamma - math.copysign(180.0, gamma)
    beta = (beta + 180.0) % 360.0 - 180.0
    return alpha % 360.0, beta, gamma


def check_orientation(values: tuple[float, ...]) -> tuple[float, float, float, float]:
    """(alpha, beta, gamma, screen) degrees as sent with a frame, or ValueError when they are not
    finite or out of the event's ranges (alpha [0, 360], beta [-180, 180], gamma [-90, 90], screen
    one of 0/90/180/270/-90)."""
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise ValueError("orientation must be 4 finite numbers")
    a, b, g, s = (float(v) for v in values)
    in_range = 0.0 <= a <= 360.0 and -180.0 <= b <= 180.0 and -90.0 <= g <= 90.0
    if not in_range or s not in (0.0, 90.0, 180.0, 270.0, -90.0):
        raise ValueError(f"orientation out of range: alpha {a:g} beta {b:g} gamma {g:g} screen {s:g}")
    return a, b, g, s
