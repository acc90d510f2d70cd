"""`havealook world render` writes cameras.json in the ../shared/data convention: a photo folder source on
its output gives every photo the rendered camera's K and pose (checked by projecting world points)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from peer.intrinsics import pose_from_meta
from peer.sources.folder import FolderSource


def test_rendered_world_folder_has_the_world_cameras(tmp_path: Path) -> None:
    from simulations.commands.world import write_photo_set
    from simulations.world import make_world

    write_photo_set("park1", 0, 3, tmp_path, quiet=True)
    world = make_world("park1", 0)
    src = FolderSource(tmp_path / "images")
    photos = src.photos()
    assert len(photos) == 3
    rng = np.random.default_rng(0)
    for i, p in enumerate(photos):
        cam = world.photo_jpeg(i)[1]
        assert p.meta["K_source"] == "cameras.json"
        np.testing.assert_allclose(p.K, cam.K, atol=1e-9)
        R, t = pose_from_meta(p.meta)
        np.testing.assert_allclose(R, cam.R, atol=1e-9)
        np.testing.assert_allclose(t, cam.t, atol=1e-9)
        # a point 10 m in front of the camera projects to the same pixel through the read K, R, t
        X = cam.center + 10.0 * (cam.R.T @ np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 1.0]))
        want = cam.project(X[None])[0][0]
        q = p.K @ (R @ X + t)
        np.testing.assert_allclose(q[:2] / q[2], want, atol=1e-6)
