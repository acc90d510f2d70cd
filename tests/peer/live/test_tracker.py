"""FrameTracker against true homographies K R K^-1 of a camera that only rotates."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from peer.config import TrackerConfig
from peer.geometry.homography import normalize_homography, transform_points
from peer.geometry.rotation import axis_angle_matrix, pan_tilt_rotation
from peer.live.tracker import FrameTracker


def _texture(w: int, h: int, seed: int) -> np.ndarray:
    """A 'photo' of random rectangles and disks (corners at many scales)."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 128, np.uint8)
    for size in (120, 40, 14):
        for _ in range(int(w * h / size**2 * 0.5)):
            x, y, s = int(rng.integers(0, w)), int(rng.integers(0, h)), int(rng.integers(size // 3, size))
            col = tuple(int(v) for v in rng.integers(0, 256, 3))
            if rng.random() < 0.5:
                cv2.rectangle(img, (x, y), (x + s, y + s // 2 + 2), col, -1)
            else:
                cv2.circle(img, (x, y), s // 2, col, -1, cv2.LINE_AA)
    return cv2.GaussianBlur(img, (3, 3), 0.7)


class RotatingView:
    """A virtual camera (K, size) turning about the centre of the camera that took `photo` (K_photo):
    frame(R) is exact, and H(R_a, R_b) = K R_b R_a^T K^-1 relates two frames."""

    def __init__(self, photo, K_photo, w, h, f, seed=0):
        self.photo, self.Kp, self.w, self.h = photo, np.asarray(K_photo, float), w, h
        self.K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
        self.rng = np.random.default_rng(seed)

    def frame(self, R):
        M = self.K @ R @ np.linalg.inv(self.Kp)  # photo px -> virtual frame px
        img = cv2.warpPerspective(self.photo, M, (self.w, self.h), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REFLECT)
        return np.clip(img + self.rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)

    def H(self, Ra, Rb):
        return normalize_homography(self.K @ Rb @ Ra.T @ np.linalg.inv(self.K))

    def grid(self):
        return np.stack(np.meshgrid(np.linspace(0, self.w, 6), np.linspace(0, self.h, 4)), -1).reshape(-1, 2)


def _sweep(n, pan_step, tilt_step=0.0, roll_step=0.0, pan0=0.0):
    return [axis_angle_matrix([0, 0, 1], k * roll_step)
            @ pan_tilt_rotation(pan0 + k * pan_step, k * tilt_step) for k in range(n)]


def _errors(view, Rs, tracker, reduce=np.max):
    """Grid error (px, max over a 6x4 grid reaching the frame corners, or `reduce`) of the tracked H
    against the truth at each frame (inf when lost)."""
    errs = []
    g = view.grid()
    for R in Rs[1:]:
        H = tracker.update(view.frame(R))
        if H is None:
            errs.append(np.inf)
            continue
        e = np.linalg.norm(transform_points(H, g) - transform_points(view.H(Rs[0], R), g), axis=1)
        errs.append(reduce(e))
    return np.array(errs)


@pytest.fixture(scope="module")
def synthetic_view():
    photo = _texture(2000, 1300, seed=1)
    Kp = np.array([[700.0, 0, 1000], [0, 700.0, 650], [0, 0, 1]])
    return RotatingView(photo, Kp, 640, 360, 700.0, seed=2)


def test_short_sequence_error_below_2px(synthetic_view):
    Rs = _sweep(20, 0.8, 0.3, 0.1, pan0=-8)
    tr = FrameTracker(synthetic_view.frame(Rs[0]))
    err = _errors(synthetic_view, Rs, tr)
    assert np.all(err < 2.0), err
    assert tr.lost_frames == 0


def test_keyframes_are_composed_over_a_longer_sweep(synthetic_view):
    Rs = _sweep(36, -1.0, 0.2, pan0=17)  # 35 degrees left, more than half the 49-degree field of view
    tr = FrameTracker(synthetic_view.frame(Rs[0]))
    err = _errors(synthetic_view, Rs, tr, reduce=np.mean)
    assert tr.keyframes >= 1  # the composition path is exercised
    assert np.all(err < 1.5), err  # mean over the frame; its far corners may drift a little more


def test_rotation_model_with_K_is_tighter(synthetic_view):
    Rs = _sweep(36, -1.0, 0.2, pan0=17)
    tr = FrameTracker(synthetic_view.frame(Rs[0]), K=synthetic_view.K)
    err = _errors(synthetic_view, Rs, tr)
    assert np.all(err < 1.0), err
    assert tr.rotation_frames >= 0.8 * tr.frames


def test_wrong_K_falls_back_to_the_homography(synthetic_view):
    Rs = _sweep(36, -1.0, 0.2, pan0=17)
    K_bad = synthetic_view.K.copy()
    K_bad[0, 0] *= 1.03  # a focal length 3% off would drift tens of px with the rotation model
    K_bad[1, 1] *= 1.03
    tr = FrameTracker(synthetic_view.frame(Rs[0]), K=K_bad)
    err = _errors(synthetic_view, Rs, tr, reduce=np.mean)
    assert tr.rotation_frames <= 0.1 * tr.frames
    assert np.all(err < 1.5), err


def test_focal_length_self_calibrated_without_K(synthetic_view):
    Rs = _sweep(36, -1.0, 0.2, pan0=17)
    tr = FrameTracker(synthetic_view.frame(Rs[0]))
    err = _errors(synthetic_view, Rs, tr, reduce=np.mean)
    assert tr.focal_estimate is not None
    assert abs(tr.focal_estimate / synthetic_view.K[0, 0] - 1) < 0.005
    assert tr.rotation_frames > 0 and np.all(err < 1.5), err
    tr = FrameTracker(synthetic_view.frame(Rs[0]), TrackerConfig(self_calibrate=False))
    _errors(synthetic_view, Rs[:12], tr)
    assert tr.focal_estimate is None and tr.rotation_frames == 0


def test_downscaled_1280x720_sequence():
    photo = _texture(2600, 1700, seed=3)
    Kp = np.array([[1000.0, 0, 1300], [0, 1000.0, 850], [0, 0, 1]])
    view = RotatingView(photo, Kp, 1280, 720, 1000.0, seed=4)
    Rs = _sweep(12, 1.0, -0.4, 0.1)
    tr = FrameTracker(view.frame(Rs[0]), TrackerConfig(work_width=640))
    err = _errors(view, Rs, tr)
    assert np.all(err < 2.0), err


@pytest.mark.realdata
def test_real_photo_sequence(shared_data):
    import json

    cams = json.loads((shared_data / "herz-jesus-p25" / "cameras.json").read_text())["cameras"]
    photo = cv2.imread(str(shared_data / "herz-jesus-p25" / "images" / "0003.jpg"))
    view = RotatingView(photo, cams["0003.jpg"]["K"], 960, 540, 1380.0 * 0.9, seed=5)
    Rs = _sweep(15, 0.6, 0.25, -0.1, pan0=-4)
    tr = FrameTracker(view.frame(Rs[0]))
    err = _errors(view, Rs, tr)
    assert np.all(err < 2.0), err


def test_exposure_change_between_photo_and_preview(synthetic_view):
    """The captured photo is brighter than the preview (auto-exposure): still tracked within 2 px."""
    Rs = _sweep(10, 1.5, -0.3)
    ref = np.clip(synthetic_view.frame(Rs[0]).astype(float) * 1.6 + 20, 0, 255).astype(np.uint8)
    tr = FrameTracker(ref)
    err = _errors(synthetic_view, Rs, tr)
    assert tr.lost_frames == 0
    assert np.all(err < 2.0), err


def test_lost_on_blank_or_unrelated_frames_and_recovers(synthetic_view):
    Rs = _sweep(8, 0.7)
    tr = FrameTracker(synthetic_view.frame(Rs[0]))
    for R in Rs[1:4]:
        assert tr.update(synthetic_view.frame(R)) is not None
    assert tr.update(np.full((360, 640, 3), 90, np.uint8)) is None  # lens covered
    assert tr.lost
    other = RotatingView(_texture(2000, 1300, seed=9), synthetic_view.Kp, 640, 360, 700.0)
    assert tr.update(other.frame(Rs[4])) is None  # an unrelated scene is not tracked
    H = tr.update(synthetic_view.frame(Rs[5]))  # the view comes back
    assert H is not None and not tr.lost
    g = synthetic_view.grid()
    err = np.linalg.norm(transform_points(H, g) - transform_points(synthetic_view.H(Rs[0], Rs[5]), g), axis=1)
    assert err.max() < 2.0
    assert tr.lost_frames == 2


def test_reference_frame_gives_identity(synthetic_view):
    f = synthetic_view.frame(np.eye(3))
    tr = FrameTracker(f)
    H = tr.update(f)
    np.testing.assert_allclose(transform_points(H, synthetic_view.grid()), synthetic_view.grid(), atol=0.05)


def test_bad_frames_raise_value_error(synthetic_view):
    tr = FrameTracker(synthetic_view.frame(np.eye(3)))
    with pytest.raises(ValueError, match="differs from the reference"):
        tr.update(np.zeros((100, 100, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        tr.update(np.zeros((360, 640, 3), np.float32))
    with pytest.raises(ValueError, match="uint8"):
        FrameTracker(np.zeros((5, 5), np.uint8))
    with pytest.raises(ValueError, match="K must be"):
        FrameTracker(synthetic_view.frame(np.eye(3)), K=np.zeros((3, 3)))


def test_overlay_point_outside_the_view_is_led_to_the_centre(synthetic_view):
    """A target 26 deg to the right (outside the 49-deg view) followed through the tracker: its
    overlay point stays within 2 px of the truth and reads 'centred' when Bob faces it."""
    from peer.live.overlay import CENTRED_TEXT, OverlayState, state_in_frame, with_frame_status

    v = synthetic_view
    R_end = pan_tilt_rotation(26.0, 2.0)
    target = transform_points(v.H(R_end, np.eye(3)), np.array([[v.w / 2, v.h / 2]]))[0]
    s0 = with_frame_status(OverlayState(point=target, final=True), v.w, v.h)
    assert "right" in s0.status and not s0.centred
    tr = FrameTracker(v.frame(np.eye(3)))
    Rs = [pan_tilt_rotation(26.0 * k / 20, 2.0 * k / 20) for k in range(21)]
    for R in Rs[1:]:
        st = state_in_frame(s0, tr.update(v.frame(R)), (v.w, v.h))
        truth = transform_points(v.H(np.eye(3), R), target)
        assert st.tracking and np.linalg.norm(st.point - truth) < 2.0
    assert st.centred and st.status == CENTRED_TEXT
    assert np.linalg.norm(st.point - [v.w / 2, v.h / 2]) < 2.0
