"""What is known about one photo's camera: intrinsics K (pixels), and its pose when a model gives one.

Conventions (the same as ../shared/data/*/cameras.json and COLMAP): a world point X (3,) projects
to x_pix ~ K (R X + t), R (3, 3) and t (3,) world-to-camera; x right, y down, z forward. The
principal point is kept as the source gives it (COLMAP and cameras.json write the same numbers for
lund-door; OpenCV's pixel-centre convention differs from COLMAP's by 0.5 px, ignored here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np


class IntrinsicsError(ValueError):
    """A camera file that cannot be read; the message names the file (and line where there is one)."""

    def __init__(self, path: object, reason: str, line: int | None = None) -> None:
        where = f"{path}:{line}" if line is not None else f"{path}"
        super().__init__(f"{where}: {reason}")
        self.path, self.line, self.reason = path, line, reason


@dataclass(frozen=True, eq=False)
class CameraInfo:
    """One photo's camera. K (3, 3) float64 pixels; R (3, 3), t (3,) world-to-camera or None."""

    K: np.ndarray
    source: str  # where K came from: "option", "cameras.json", "colmap", "exif"
    width: int | None = None  # image size K refers to, pixels (None: unknown)
    height: int | None = None
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    model: str = "PINHOLE"  # COLMAP camera model name of the source (distortion is not applied)
    distortion: tuple[float, ...] = ()  # the model's distortion parameters, kept for reference
    note: str = ""  # how K was made (for the per-photo log line), e.g. "35 mm equivalent 28 mm"

    def __post_init__(self) -> None:
        K = np.asarray(self.K, np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K must be a finite (3, 3) matrix with positive focal lengths, got {K.tolist()}")
        object.__setattr__(self, "K", K)
        if (self.R is None) != (self.t is None):
            raise ValueError("R and t come together (both or neither)")
        if self.R is not None:
            object.__setattr__(self, "R", np.asarray(self.R, np.float64).reshape(3, 3))
            object.__setattr__(self, "t", np.asarray(self.t, np.float64).reshape(3))

    @property
    def has_pose(self) -> bool:
        return self.R is not None

    @property
    def focal_px(self) -> float:
        """Mean focal length (fx + fy) / 2 in pixels."""
        return float(self.K[0, 0] + self.K[1, 1]) / 2.0

    def describe(self) -> str:
        """Short text for a log line: source, focal length, principal point."""
        K = self.K
        fx, fy = K[0, 0], K[1, 1]
        f = f"f={fx:.1f} px" if abs(fx - fy) < 1e-9 * max(fx, 1.0) else f"fx={fx:.1f} fy={fy:.1f} px"
        pose = ", with pose" if self.has_pose else ""
        note = f" ({self.note})" if self.note else ""
        return f"{self.source}{note}: {f}, c=({K[0, 2]:.1f}, {K[1, 2]:.1f}){pose}"

    def fitted_to(self, width: int, height: int, rel_tol: float = 0.01) -> CameraInfo | None:
        """This camera for an image of width x height pixels: itself when the size matches or is
        unknown, K scaled when the image is a resized copy (same aspect within rel_tol), else None.
        A pose stays valid under resizing."""
        if self.width is None or self.height is None or (self.width, self.height) == (width, height):
            return self
        sx, sy = width / self.width, height / self.height
        if abs(sx - sy) > rel_tol * max(sx, sy):
            return None
        S = np.diag([sx, sy, 1.0])
        note = f"{self.note}, " if self.note else ""
        return replace(
            self, K=S @ self.K, width=width, height=height, note=f"{note}scaled from {self.width}x{self.height}"
        )


def k_from_focal(f_px: float, width: int, height: int, fy_px: float | None = None) -> np.ndarray:
    """(3, 3) K with focal length f_px (pixels; fy_px if pixels are not square) and the principal
    point at the image centre (width / 2, height / 2)."""
    fy = f_px if fy_px is None else fy_px
    if not (math.isfinite(f_px) and f_px > 0 and math.isfinite(fy) and fy > 0):
        raise ValueError(f"focal length must be a positive number of pixels, got {f_px}")
    return np.array([[f_px, 0.0, width / 2.0], [0.0, fy, height / 2.0], [0.0, 0.0, 1.0]])


def focal_from_fov(fov_deg: float, width: int) -> float:
    """Focal length in pixels of a horizontal field of view fov_deg (degrees, 0 < fov < 180) across width px."""
    if not (0.0 < fov_deg < 180.0):
        raise ValueError(f"field of view must be between 0 and 180 degrees, got {fov_deg}")
    return (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)


# --- rotations as COLMAP writes them (unit quaternion QW QX QY QZ, Hamilton, world-to-camera) ---


def quat_to_rotation(q: np.ndarray | list[float]) -> np.ndarray:
    """(4,) quaternion (w, x, y, z), any norm > 0 -> (3, 3) rotation matrix."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_to_quat(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (4,) unit quaternion (w, x, y, z) with w >= 0.

    Taken as the eigenvector of the largest eigenvalue of the symmetric 4x4 matrix built from R
    (robust for every rotation, also near 180 degrees)."""
    R = np.asarray(R, np.float64)
    (a, b, c), (d, e, f), (g, h, i) = R
    M = (
        np.array(
            [
                [a + e + i, h - f, c - g, d - b],
                [h - f, a - e - i, b + d, c + g],
                [c - g, b + d, e - a - i, f + h],
                [d - b, c + g, f + h, i - a - e],
            ]
        )
        / 3.0
    )
    vals, vecs = np.linalg.eigh(M)
    q = vecs[:, int(np.argmax(vals))]
    return q if q[0] >= 0 else -q


# --- a pose carried in a photo's meta (flat scalars, so it fits the store and the wire) ---

POSE_KEYS = ("pose_qw", "pose_qx", "pose_qy", "pose_qz", "pose_tx", "pose_ty", "pose_tz")


def pose_meta(R: np.ndarray, t: np.ndarray) -> dict[str, float]:
    """World-to-camera R (3, 3), t (3,) -> meta entries pose_q{w,x,y,z}, pose_t{x,y,z} (COLMAP's form)."""
    q = rotation_to_quat(R)
    vals = [*q.tolist(), *np.asarray(t, np.float64).reshape(3).tolist()]
    return {k: float(v) for k, v in zip(POSE_KEYS, vals, strict=True)}


def pose_from_meta(meta: dict[str, Any] | None) -> tuple[np.ndarray, np.ndarray] | None:
    """The (R (3, 3), t (3,)) world-to-camera pose stored by pose_meta, or None when meta has none."""
    if not meta or not all(isinstance(meta.get(k), (int, float)) for k in POSE_KEYS):
        return None
    v = np.array([float(meta[k]) for k in POSE_KEYS])
    if not np.all(np.isfinite(v)) or np.linalg.norm(v[:4]) == 0:
        return None
    return quat_to_rotation(v[:4]), v[4:]
