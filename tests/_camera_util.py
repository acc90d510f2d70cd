"""Test cameras in the y-down convention (image up = world -y), shared by the geometry tests."""

from __future__ import annotations

import numpy as np

from peer.geometry.camera import Camera, fundamental_from_cameras
from peer.geometry.fundamental import TwoView


def look_at_y_down(c, at, K: np.ndarray, width: int = 1280, height: int = 720) -> Camera:
    """Camera centred at c (3,) looking at the point at (3,), metres; world -y is image up."""
    c = np.asarray(c, float)
    z = np.asarray(at, float) - c
    z /= np.linalg.norm(z)
    x = np.cross([0.0, -1.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return Camera(np.asarray(K, float), R, -R @ c, width, height)


def oriented_world(K: np.ndarray, seed: int = 0):
    """Bob's view at the origin looking +z; four photos 16 m behind him looking +z as well (they see
    the scene in front of Bob and the plaza behind him); scene points in front of everyone.
    Returns (view Camera, photo id -> Camera, photo id -> TwoView photo -> view)."""
    rng = np.random.default_rng(seed)
    view = look_at_y_down(np.zeros(3), [0.0, 0.0, 10.0], K)
    photos = {f"p{i}": look_at_y_down(np.array([dx, 0.5, -16.0]), [dx * 0.5, 0.0, 10.0], K)
              for i, dx in enumerate((-6, -2, 3, 7))}
    scene = np.c_[rng.uniform(-4, 4, 300), rng.uniform(-2, 2, 300), rng.uniform(8, 14, 300)]
    links = {}
    for k, (pid, ph) in enumerate(photos.items()):
        F = fundamental_from_cameras(ph, view) * (-1.0) ** k  # the sign of an estimated F is arbitrary
        pa, za = ph.project(scene)
        pb, zb = view.project(scene)
        ok = (za > 0) & (zb > 0)
        n = int(ok.sum())
        links[pid] = TwoView(F=F / np.linalg.norm(F), idx_a=np.arange(n), idx_b=np.arange(n), pts_a=pa[ok],
                             pts_b=pb[ok], n_putative=n)
    return view, photos, links
