"""The overlay: drawn on a copy, circle inside, arrow outside, green/red lines, the one centre region."""

from __future__ import annotations

import numpy as np
import pytest

from peer.config import OverlayConfig
from peer.geometry.homography import rotation_homography, transform_points
from peer.geometry.rotation import rotation_to_center
from peer.live.overlay import (
    CENTRED_TEXT,
    OverlayState,
    centre_region,
    direction_in_frame,
    draw_overlay,
    in_centre_region,
    state_in_frame,
    with_frame_status,
)

W, H = 640, 360
CFG = OverlayConfig()
K = np.array([[600.0, 0, W / 2], [0, 600.0, H / 2], [0, 0, 1]])


def _frame():
    rng = np.random.default_rng(0)
    return rng.integers(40, 80, (H, W, 3), dtype=np.uint8)  # dark, no overlay colours in it


def _has_colour(img, colour, ys, xs, tol=40):
    patch = img[ys, xs].reshape(-1, 3).astype(int)
    return bool((np.abs(patch - np.array(colour)).max(axis=1) < tol).any())


def test_draw_does_not_modify_its_input():
    f = _frame()
    before = f.copy()
    state = OverlayState(point=np.array([100.0, 100.0]), inlier_lines=np.array([[0.0, 1, -50]]),
                         outlier_lines=np.array([[1.0, 0, -500]]), status="turn right")
    out = draw_overlay(f, state)
    assert np.array_equal(f, before)
    assert out is not f and out.shape == f.shape and not np.array_equal(out, f)
    grey = draw_overlay(f[:, :, 0].copy(), state)  # grey previews are drawn in colour
    assert grey.shape == (H, W, 3)


def test_circle_inside_the_frame():
    p = np.array([150.0, 250.0])
    out = draw_overlay(_frame(), with_frame_status(OverlayState(point=p), W, H))
    r = max(3, round(CFG.circle_radius * W / 1280))
    ring = [(int(p[1] + r * np.sin(a)), int(p[0] + r * np.cos(a))) for a in np.linspace(0, 2 * np.pi, 12)]
    hits = sum(_has_colour(out, CFG.point_colour, slice(y - 1, y + 2), slice(x - 1, x + 2)) for y, x in ring)
    assert hits >= 10
    # no arrow: the border strip stays free of the point colour
    assert not _has_colour(out, CFG.point_colour, slice(0, H), slice(W - 25, W))


@pytest.mark.parametrize("p, behind, side", [
    ((2000.0, 180.0), False, "right"), ((-900.0, 180.0), False, "left"),
    ((320.0, -700.0), False, "top"), ((2000.0, 180.0), True, "left"),
])
def test_arrow_towards_an_outside_point(p, behind, side):
    state = OverlayState(point=np.array(p), behind=behind)
    out = draw_overlay(_frame(), state)
    strips = {"right": (slice(150, 210), slice(W - 120, W - 10)), "left": (slice(150, 210), slice(10, 120)),
              "top": (slice(10, 110), slice(290, 350)), "bottom": (slice(H - 110, H - 10), slice(290, 350))}
    assert _has_colour(out, CFG.point_colour, *strips[side])
    for other, (ys, xs) in strips.items():
        if other != side:
            assert not _has_colour(out, CFG.point_colour, ys, xs), other
    d = direction_in_frame(state, W, H)
    assert d @ {"right": [1, 0], "left": [-1, 0], "top": [0, -1]}[side] > 0.99


def test_inlier_lines_green_and_outlier_lines_red():
    state = OverlayState(inlier_lines=np.array([[0.0, 1.0, -40.0]]),  # y = 40
                         outlier_lines=np.array([[1.0, 0.0, -600.0]]))  # x = 600
    out = draw_overlay(_frame(), state)
    assert _has_colour(out, CFG.inlier_colour, slice(39, 42), slice(20, 30), tol=30)
    assert _has_colour(out, CFG.outlier_colour, slice(300, 310), slice(599, 602), tol=30)
    assert not _has_colour(out, CFG.outlier_colour, slice(39, 42), slice(20, 30), tol=30)
    assert not _has_colour(out, CFG.inlier_colour, slice(300, 310), slice(599, 602), tol=30)


def test_centre_region_is_the_central_20_percent():
    box = (W / 2 - 0.1 * W, H / 2 - 0.1 * H, W / 2 + 0.1 * W, H / 2 + 0.1 * H)
    assert centre_region(W, H) == pytest.approx(box)
    assert in_centre_region([W / 2 + 0.1 * W, H / 2 - 0.1 * H], W, H)
    assert not in_centre_region([W / 2 + 0.1 * W + 0.5, H / 2], W, H)
    assert not in_centre_region([W / 2, H / 2 + 0.1 * H + 0.5], W, H)
    assert not in_centre_region(None, W, H)
    assert in_centre_region([W / 2 + 0.2 * W, H / 2], W, H, OverlayConfig(centre_fraction=0.5))


def test_centred_state_and_its_drawing():
    s = with_frame_status(OverlayState(point=np.array([W / 2 + 20, H / 2 - 10])), W, H)
    assert s.centred and s.status == CENTRED_TEXT
    out = draw_overlay(_frame(), s)
    x0, y0, x1, y1 = (round(v) for v in centre_region(W, H))
    assert _has_colour(out, CFG.centred_colour, slice(y0 - 1, y0 + 2), slice(x0 + 5, x1 - 5), tol=30)
    s2 = with_frame_status(OverlayState(point=np.array([W / 2 + 20, H / 2 - 10]), behind=True), W, H)
    assert not s2.centred  # the mirror image of a point behind the camera is not centred
    s3 = with_frame_status(OverlayState(point=np.array([W / 2, H / 2]), final=False), W, H)
    assert s3.centred and "intermediate" in s3.status


def test_state_moves_with_the_rotation_and_becomes_centred():
    p = np.array([560.0, 60.0])
    line = np.cross([100.0, 300.0, 1.0], np.r_[p, 1.0])  # a line through p
    s0 = with_frame_status(OverlayState(point=p, inlier_lines=line[None], step=2), W, H)
    assert not s0.centred and s0.status == "rotate to centre the circle"
    Hr = rotation_homography(K, rotation_to_center(K, p))
    s1 = state_in_frame(s0, Hr, (W, H))
    np.testing.assert_allclose(s1.point, [W / 2, H / 2], atol=1e-6)
    assert s1.centred and s1.status == CENTRED_TEXT and s1.step == 2
    assert abs(s1.inlier_lines[0] @ [W / 2, H / 2, 1.0]) < 1e-6  # the line still passes through p
    np.testing.assert_allclose(transform_points(Hr, p), s1.point, atol=1e-9)


def test_point_turning_behind_the_camera_keeps_its_direction():
    from peer.geometry.rotation import pan_tilt_rotation

    s0 = OverlayState(point=np.array([W / 2 + 300, H / 2]))  # to the right
    s1 = state_in_frame(s0, rotation_homography(K, pan_tilt_rotation(-150.0, 0.0)), (W, H))  # turn left 150
    assert s1.behind and not s1.centred
    d = direction_in_frame(s1, W, H)
    assert d[0] > 0.99  # still: turn right
    assert "right" in s1.status
    s2 = state_in_frame(s1, rotation_homography(K, pan_tilt_rotation(150.0, 0.0)), (W, H))  # and back
    assert not s2.behind
    np.testing.assert_allclose(s2.point, s0.point, atol=1e-6)


def test_lost_tracking_state():
    s = state_in_frame(OverlayState(point=np.array([W / 2, H / 2])), None, (W, H))
    assert not s.tracking and not s.centred and "lost" in s.status
    s = OverlayState(point=np.array([150.0, 250.0]), inlier_lines=np.array([[0.0, 1.0, -40.0]]),
                     tracking=False, status="lost")
    out = draw_overlay(_frame(), s)  # stale coordinates are not drawn
    assert not _has_colour(out, CFG.point_colour, slice(0, H), slice(0, W))
    assert not _has_colour(out, CFG.inlier_colour, slice(0, H), slice(0, W), tol=30)
    s = state_in_frame(OverlayState(point=np.array([W / 2, H / 2])), None, (W, H))
    js = s.to_json()
    assert js["tracking"] is False and js["point"] == [W / 2, H / 2]


def test_bad_inputs_raise_value_error():
    with pytest.raises(ValueError, match="point must be"):
        OverlayState(point=np.zeros(3))
    with pytest.raises(ValueError, match="lines must be"):
        OverlayState(inlier_lines=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="uint8"):
        draw_overlay(np.zeros((H, W, 3), np.float32), OverlayState())
    with pytest.raises(ValueError, match="H must be"):
        state_in_frame(OverlayState(), np.eye(2))
