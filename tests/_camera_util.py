"""Test cameras in the y-down convention (image up = world -y), shared by the geometry tests."""

from __future__ import annotations

import numpy as np

from peer.geometry.camera import Camera


def look_at_y_down(c, at, K: np.ndarray, width: int = 1280, height: int = 720) -> Camera:
    """Camera centred at c (3,) looking at the point at (3,), metres; world -y is image up."""
    c = np.asarray(c, float)
    z = np.asarray(at, float) - c
    z /= np.linalg.norm(z)
    x = np.cross([0.0, -1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return Camera(np.asarray(K, float), R, -R @ c, width, height)
