"""Pinhole cameras in the convention of ../shared/data: x_pix ~ K (R X_world + t).

R, t are world-to-camera; the principal point is in pixel coordinates of the stored image.
Pure numpy; shared by the synthetic worlds, the real-photo loader and the guidance code.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class Camera:
    K: np.ndarray  # (3, 3) intrinsics, pixels
    R: np.ndarray  # (3, 3) world-to-camera rotation
    t: np.ndarray  # (3,) world-to-camera translation, world units
    width: int  # image width, pixels
    height: int  # image height, pixels

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, shape (3,)."""
        return -self.R.T @ np.asarray(self.t, float).reshape(3)

    @property
    def P(self) -> np.ndarray:
        """Projection matrix K [R | t], shape (3, 4)."""
        return self.K @ np.c_[self.R, np.asarray(self.t, float).reshape(3, 1)]

    def project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points.

        X: (N, 3) world points. Returns (pixels (N, 2), depth (N,)) where depth is the z of the
        point in the camera frame (<= 0 means behind the camera; its pixel is then meaningless).
        """
        X = np.atleast_2d(np.asarray(X, float))
        Xc = X @ self.R.T + np.asarray(self.t, float).reshape(1, 3)
        z = Xc[:, 2]
        uvw = Xc @ self.K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            px = uvw[:, :2] / uvw[:, 2:3]
        return px, z

    def rays(self, px: np.ndarray) -> np.ndarray:
        """Unit viewing directions in world coordinates for pixels px (N, 2); returns (N, 3)."""
        px = np.atleast_2d(np.asarray(px, float))
        d_cam = np.c_[px, np.ones(len(px))] @ np.linalg.inv(self.K).T
        d = d_cam @ self.R  # R^T d for each row
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def rotated(self, R_delta: np.ndarray) -> Camera:
        """The same camera centre turned by R_delta (camera-frame rotation applied after R).

        A pure rotation maps pixels by the homography K R_delta K^-1.
        """
        c = self.center
        R_new = np.asarray(R_delta, float) @ self.R
        return replace(self, R=R_new, t=-R_new @ c)

    def cropped(self, x0: int, y0: int, width: int, height: int) -> Camera:
        """A crop of this image: the principal point shifts by the offset, the rest of K stays."""
        K = np.array(self.K, float).copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        return replace(self, K=K, width=int(width), height=int(height))

    def to_json(self) -> dict:
        return {
            "K": np.asarray(self.K, float).tolist(),
            "R": np.asarray(self.R, float).tolist(),
            "t": np.asarray(self.t, float).reshape(3).tolist(),
            "width": int(self.width),
            "height": int(self.height),
        }

    @classmethod
    def from_json(cls, d: dict) -> Camera:
        return cls(
            K=np.array(d["K"], float),
            R=np.array(d["R"], float),
            t=np.array(d["t"], float).reshape(3),
            width=int(d["width"]),
            height=int(d["height"]),
        )


def fundamental_from_cameras(a: Camera, b: Camera) -> np.ndarray:
    """Ground-truth F (3, 3) with x_b^T F x_a = 0 for pixels x_a in a and x_b in b."""
    R = b.R @ a.R.T
    t = np.asarray(b.t, float).reshape(3) - R @ np.asarray(a.t, float).reshape(3)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    F = np.linalg.inv(b.K).T @ tx @ R @ np.linalg.inv(a.K)
    return F / np.linalg.norm(F)
