"""The renderer draws what the geometry says: ground truth from analytic ray casting."""

from __future__ import annotations

import numpy as np
import pytest

from peer.geometry.camera import Camera
from simulations.render import QuadBuilder, points_from_depth, ray_cast, render_quads
from simulations.textures import mip_pyramid
from simulations.world import make_world


def _checker(n: int = 64) -> np.ndarray:
    y, x = np.mgrid[0:n, 0:n]
    c = (((x // 8) + (y // 8)) % 2 * 200 + 30).astype(np.uint8)
    return np.dstack([c, c, c, np.full_like(c, 255)])


def _front_camera() -> Camera:
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # looking along +y, z up
    c = np.array([0.0, -10.0, 1.0])
    return Camera(K, R, -R @ c, 640, 480)


def test_single_wall_depth_and_points_are_exact():
    b = QuadBuilder()
    # wall 4 m wide, 3 m high at y = 0 (visible from y < 0), top-left corner at (-2, 0, 3)
    b.add((-2.0, 0.0, 3.0), (4.0, 0, 0), (0, 0, -3.0), 0, (64, 64))
    quads = b.build()
    cam = _front_camera()
    fr = render_quads(cam, quads, [mip_pyramid(_checker())])
    hit = fr.inv_depth > 0
    # the wall spans x in [-2, 2] at distance 10: 500 * 2 / 10 = 100 px each side of the centre
    cols = np.flatnonzero(hit[240])
    assert abs(cols.min() - (319.5 - 100)) <= 1 and abs(cols.max() - (319.5 + 100)) <= 1
    depth = np.where(hit, 1 / np.maximum(fr.inv_depth, 1e-9), np.inf)
    assert np.allclose(depth[hit], 10.0, atol=1e-4)
    pts = points_from_depth(cam, depth)
    assert np.allclose(pts[hit][:, 1], 0.0, atol=1e-4)
    # seen from behind, a one-sided wall is invisible
    R2 = np.array([[-1.0, 0, 0], [0, 0, -1], [0, -1, 0]])
    c2 = np.array([0.0, 10.0, 1.0])
    back = Camera(cam.K, R2, -R2 @ c2, 640, 480)
    assert not (render_quads(back, quads, [mip_pyramid(_checker())]).inv_depth > 0).any()


def test_alpha_holes_are_see_through():
    tex = _checker()
    tex[:, :32, 3] = 0  # left half transparent
    b = QuadBuilder()
    b.add((-2.0, 0.0, 3.0), (4.0, 0, 0), (0, 0, -3.0), 0, (64, 64), two_sided=True)
    cam = _front_camera()
    fr = render_quads(cam, b.build(), [mip_pyramid(tex)])
    row = fr.inv_depth[240] > 0
    assert not row[230:315].any() and row[325:415].all()
    _, s, q = ray_cast(
        cam.center[None], cam.rays(np.array([[270.0, 240.0], [370.0, 240.0]])), b.build(), [mip_pyramid(tex)]
    )
    assert q[0] == -1 and q[1] == 0


@pytest.mark.slow
def test_projection_of_known_points_lands_where_renderer_drew_them():
    w = make_world("urban1", 0)
    rng = np.random.default_rng(1)
    for cam in w.crowd_cameras(4):
        r = w.render(cam, index=0, people=False, photometric=False)
        # known 3D points: analytic ray hits behind random pixels
        px = np.c_[rng.uniform(5, cam.width - 6, 300), rng.uniform(5, cam.height - 6, 300)]
        X = w.point_at(cam, px)
        ok = np.isfinite(X[:, 0])
        assert ok.mean() > 0.5
        proj, z = cam.project(X[ok])
        assert np.all(z > 0)
        assert np.allclose(proj, px[ok], atol=1e-6)
        ij = np.round(proj).astype(int)
        drawn = r.points[ij[:, 1], ij[:, 0]]
        err = np.linalg.norm(drawn - X[ok], axis=1) / np.linalg.norm(X[ok] - cam.center, axis=1)
        # away from silhouettes the renderer's point is the analytic one (relative error of depth)
        assert np.median(err) < 1e-3
        assert np.mean(err < 0.01) > 0.95
        # and the drawn depth agrees with the camera-frame z
        assert np.mean(np.abs(r.depth[ij[:, 1], ij[:, 0]] - z) / z < 0.01) > 0.95


def test_scalar_masks_have_the_shape_of_their_region_even_for_one_pixel():
    # OpenCV answers a (4, 1) mask for a 1x1 array compared with a scalar; a one-pixel quad then
    # crashed the renderer (seen in a 20-peer crowd: 2 of 34 answers "copyTo: size() == mask.size()")
    import cv2

    from simulations.render import _compare_scalar

    rng = np.random.default_rng(0)
    for shape in [(1, 1), (1, 4), (4, 1), (2, 1), (3, 5)]:
        a = rng.uniform(0, 255, shape).astype(np.float32)
        for v, op, ref in [(127.0, cv2.CMP_GT, a > 127.0), (127.0, cv2.CMP_LT, a < 127.0)]:
            m = _compare_scalar(a, v, op)
            assert m.shape == shape and m.dtype == np.uint8
            assert np.array_equal(m == 255, ref)
