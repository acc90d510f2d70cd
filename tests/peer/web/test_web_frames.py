"""The gateway's frame decoding (peer.web.frames): a JPEG decoded straight to the preview tracker's
small grey frame gives the tracker the same view as the full decode (judged by the true motion of a
synthetic pan), a frame of another size is told apart, bad bytes are refused."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from peer.live.tracker import FrameTracker
from peer.web.config import WebConfig
from peer.web.frames import BadFrame, decode_grey_for, decode_jpeg, reduction
from peer.web.phone import preview_tracker_config


def _texture(w: int = 900, h: int = 700, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (h // 10, w // 10, 3), dtype=np.uint8), (w, h), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(img, (3, 3), 0)


def _jpeg(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    return buf.tobytes()


def test_reduction_divides_exactly_and_keeps_the_work_size() -> None:
    assert reduction((640, 480), (320, 240)) == 2
    assert reduction((1280, 720), (320, 180)) == 4
    assert reduction((642, 480), (320, 240)) == 2  # 642 / 4 is not whole, 642 / 2 = 321 >= 320
    assert reduction((641, 480), (320, 240)) == 1
    assert reduction((640, 481), (320, 240)) == 1


def test_reduced_grey_decode_tracks_like_the_full_frame() -> None:
    """A pan of 2 px per frame (full scale) over a texture: H from grey frames decoded at half scale
    and from full BGR frames both recover the true shift within 0.3 px at every frame."""
    tex = _texture()
    W, H = 640, 480
    frames = [_jpeg(tex[100:100 + H, 100 + 2 * i:100 + 2 * i + W]) for i in range(12)]
    cfg = preview_tracker_config(WebConfig())
    full = FrameTracker(decode_jpeg(frames[0], 1280), cfg)
    small = FrameTracker(decode_jpeg(frames[0], 1280), cfg)
    assert small.work_size == (320, 240)
    for i, data in enumerate(frames[1:], 1):
        grey = decode_grey_for(data, (W, H), small.work_size)
        assert grey is not None and grey.shape == (240, 320) and grey.dtype == np.uint8
        truth = np.array([[1, 0, -2.0 * i], [0, 1, 0], [0, 0, 1]])
        for tr, frame in ((full, decode_jpeg(data, 1280)), (small, grey)):
            Hm = tr.update(frame)
            assert Hm is not None
            p = np.array([[100.0, 100.0, 1], [540, 380, 1], [320, 240, 1]])
            got, want = p @ Hm.T, p @ truth.T
            err = np.linalg.norm(got[:, :2] / got[:, 2:] - want[:, :2] / want[:, 2:], axis=1)
            assert err.max() < 0.3, (i, err)


def test_a_frame_of_another_size_or_no_jpeg() -> None:
    tex = _texture()
    assert decode_grey_for(_jpeg(tex[:640, :480]), (640, 480), (320, 240)) is None  # turned to portrait
    with pytest.raises(BadFrame, match="not a JPEG"):
        decode_grey_for(b"GIF89a", (640, 480), (320, 240))
    with pytest.raises(BadFrame, match="does not decode"):
        decode_grey_for(b"\xff\xd8\xff\xe0 truncated", (640, 480), (320, 240))
    with pytest.raises(ValueError, match="differs from the reference"):  # neither full size nor work size
        FrameTracker(tex[:480, :640], preview_tracker_config(WebConfig())).update(tex[:200, :300])
