"""zenoh_config (CLI flags -> zenoh.Config) and the image sources (folder, video, plug-in lookup)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from peer.net.zenoh_config import free_port, make_config
from peer.sources.base import load_source
from peer.sources.folder import FolderSource, photo_id_for
from peer.sources.video import VideoSource
from protocol import keys


def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_default_config_is_loopback_no_multicast_gossip_on() -> None:
    c = make_config()
    assert _get(c, "mode") == "peer"
    assert _get(c, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(c, "connect/endpoints") == []
    assert _get(c, "scouting/multicast/enabled") is False
    assert _get(c, "scouting/gossip/enabled") is True
    assert _get(c, "scouting/delay") == 0


def test_flags_are_normalised() -> None:
    c = make_config("client", connect=["127.0.0.1:7447"])
    assert _get(c, "mode") == "client"
    assert _get(c, "listen/endpoints") == []  # phones behind a router do not listen
    assert _get(c, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    r = make_config("router", listen=["tcp/0.0.0.0:7447"])
    assert _get(r, "mode") == "router" and _get(r, "listen/endpoints") == ["tcp/0.0.0.0:7447"]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"mode": "mesh"}, "--mode"),
        ({"mode": "client"}, "--connect"),
        ({"connect": [" "]}, "empty"),
    ],
)
def test_bad_flags_are_clear_errors(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        make_config(**kwargs)


def test_free_port_is_bindable() -> None:
    import socket

    p = free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", p))


def _images(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(n)]


def test_folder_source(tmp_path) -> None:
    imgs = _images(3)
    for i, name in enumerate(["b.png", "a photo.png", "c.png"]):
        cv2.imwrite(str(tmp_path / name), imgs[i])
    (tmp_path / "notes.txt").write_text("not an image")
    src = FolderSource(tmp_path)
    photos = src.photos()
    assert [p.photo_id for p in photos] == ["a_photo", "b", "c"]  # sorted by name, ids made valid
    for p in photos:
        keys.validate_id(p.photo_id)
    np.testing.assert_array_equal(photos[1].image, imgs[0])  # PNG: lossless
    np.testing.assert_array_equal(src.frame(), imgs[2])  # the fixed view is the last photo
    assert src.K is None and not src.live and not src.can_rotate
    with pytest.raises(NotImplementedError):
        src.rotate(np.eye(3))


def test_folder_source_errors(tmp_path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        FolderSource(tmp_path / "missing")
    with pytest.raises(ValueError, match="no images"):
        FolderSource(tmp_path)
    assert photo_id_for(tmp_path / "x.y z.jpg") == "x_y_z"


def test_video_source(tmp_path) -> None:
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    assert w.isOpened()
    for k in range(12):
        frame = np.full((48, 64, 3), 20 * k, np.uint8)
        w.write(frame)
    w.release()
    src = VideoSource(str(path), n_photos=3, every=4)
    try:
        photos = src.photos()
        assert [p.photo_id for p in photos] == ["frame0000", "frame0001", "frame0002"]
        # frames 3, 7, 11 (every 4th): brightness grows with the frame index
        levels = [float(p.image.mean()) for p in photos]
        assert levels == sorted(levels) and levels[2] - levels[0] > 100
        assert src.frame().shape == (48, 64, 3)  # loops back to the start at the end of the file
    finally:
        src.close()
    with pytest.raises(ValueError, match="cannot open"):
        VideoSource(str(tmp_path / "missing.avi"))


def test_unknown_plugin_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="no image source plug-in 'nope'"):
        load_source("nope")
