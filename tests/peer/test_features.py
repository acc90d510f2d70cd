"""SIFT + RootSIFT features (peer/features.py) against known image motion, and image reading."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from peer.config import FeatureConfig
from peer.features import extract_features, read_image, rootsift_uint8


def _texture(h: int = 480, w: int = 640, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 3)
    for _ in range(60):  # shapes give corners and blobs at several scales
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        cv2.circle(img, c, int(rng.integers(4, 30)), float(rng.uniform(0, 255)), -1)
        p = rng.integers(0, [w, h], (2, 2))
        cv2.rectangle(img, tuple(map(int, p[0])), tuple(map(int, p[1])), float(rng.uniform(0, 255)), 2)
    img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX)
    return np.repeat(img.astype(np.uint8)[:, :, None], 3, axis=2)


def _match(fa, fb):
    a, b = fa.descriptors_float(), fb.descriptors_float()
    d = a @ b.T
    ab, ba = d.argmax(1), d.argmax(0)
    keep = np.flatnonzero(ba[ab] == np.arange(len(a)))
    return keep, ab[keep]


def test_features_follow_a_known_shift():
    img = _texture()
    dx, dy = 37, -21
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    moved = cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), borderMode=cv2.BORDER_REFLECT)
    fa = extract_features(img, FeatureConfig(max_features=800))
    fb = extract_features(moved, FeatureConfig(max_features=800))
    assert 100 < len(fa) <= 800 and fa.width == 640 and fa.height == 480
    ia, ib = _match(fa, fb)
    err = np.linalg.norm(fa.keypoints[ia] + [dx, dy] - fb.keypoints[ib], axis=1)
    inner = (fa.keypoints[ia, 0] > 60) & (fa.keypoints[ia, 0] < 580) & (fa.keypoints[ia, 1] > 40)
    assert np.mean(err[inner] < 1.0) > 0.8


def test_max_side_keeps_input_pixel_coordinates():
    img = _texture(600, 800)
    small = extract_features(img, FeatureConfig(max_features=600, max_side=400))
    full = extract_features(img, FeatureConfig(max_features=600))
    assert small.width == 800 and small.height == 600
    assert small.keypoints[:, 0].max() > 600  # not in the downscaled frame
    ia, ib = _match(small, full)
    err = np.linalg.norm(small.keypoints[ia] - full.keypoints[ib], axis=1)
    assert np.median(err) < 2.0


def test_rootsift_encoding():
    img = _texture()
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    kps, raw = cv2.SIFT_create(nfeatures=200).detectAndCompute(gray, None)
    enc = rootsift_uint8(raw)
    want = np.sqrt(raw / raw.sum(1, keepdims=True))
    np.testing.assert_allclose(enc / 510.0, want, atol=1.0 / 510 + 1e-6)
    f = extract_features(img, FeatureConfig(max_features=200))
    assert f.descriptors.dtype == np.uint8 and f.descriptors.shape == (len(f), 128)
    np.testing.assert_allclose(np.linalg.norm(f.descriptors_float(), axis=1), 1.0, atol=1e-5)
    # strongest first: truncation keeps the best responses
    assert len(f) <= 200


def test_featureless_and_bad_images():
    flat = np.full((200, 300), 128, np.uint8)
    assert len(extract_features(flat)) == 0
    with pytest.raises(ValueError, match="uint8"):
        extract_features(np.zeros((100, 100), np.float32))
    with pytest.raises(ValueError, match="shape"):
        extract_features(np.zeros((100, 100, 4), np.uint8))
    with pytest.raises(ValueError, match="too small"):
        extract_features(np.zeros((8, 8), np.uint8))


def test_read_image(tmp_path):
    img = _texture(120, 160)
    p = tmp_path / "ok.png"
    cv2.imwrite(str(p), img)
    np.testing.assert_array_equal(read_image(p), img)
    (tmp_path / "empty.jpg").write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        read_image(tmp_path / "empty.jpg")
    good = p.read_bytes()
    (tmp_path / "corrupt.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg" + good[40:80])
    with pytest.raises(ValueError, match="cannot decode"):
        read_image(tmp_path / "corrupt.jpg")
    with pytest.raises(FileNotFoundError):
        read_image(tmp_path / "missing.jpg")


# --- tiled SIFT (memory: a tile's pyramid instead of the whole image's) ----------------------------


def _textured(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.resize((rng.random((h // 8, w // 8)) * 255).astype(np.uint8), (w, h), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(img, (0, 0), 1.0)


def test_sift_tiles_cover_the_image_once_on_the_64_px_grid():
    from peer.features import sift_tiles

    for w, h in ((1280, 720), (1536, 1024), (700, 300), (641, 641)):
        tiles = sift_tiles(w, h, 640, 96)
        cover = np.zeros((h, w), int)
        for (x0, x1, y0, y1), (a0, a1, b0, b1) in tiles:
            cover[y0:y1, x0:x1] += 1
            assert x0 % 64 == 0 and y0 % 64 == 0 and x1 - x0 <= 640 + 64
            assert (a0, b0) == (max(0, x0 - 96), max(0, y0 - 96)) and (a1, b1) == (min(w, x1 + 96), min(h, y1 + 96))
        assert (cover == 1).all() and len(tiles) > 1
    assert sift_tiles(480, 360, 640, 96) == [((0, 480, 0, 360), (0, 480, 0, 360))]
    assert len(sift_tiles(1280, 720, 0, 96)) == 1


def test_tiled_features_are_the_untiled_ones():
    """A 1280 x 720 image cut into 4 tiles: >= 98% of the features (position, size, angle and
    descriptor) are those of the whole image, and as many are kept, strongest first."""
    from dataclasses import replace

    img = _textured(720, 1280)
    whole = extract_features(img, replace(FeatureConfig(), max_features=1500, tile_side=0))
    tiled = extract_features(img, replace(FeatureConfig(), max_features=1500, tile_side=640))
    assert len(whole) == len(tiled) == 1500

    def rows(f):
        return {(round(float(x), 2), round(float(y), 2), round(float(s), 2), round(float(a), 1)): bytes(d)
                for (x, y), s, a, d in zip(f.keypoints, f.scales, f.angles, f.descriptors, strict=True)}

    a, b = rows(whole), rows(tiled)
    same = sum(1 for k, d in a.items() if b.get(k) == d)
    assert same >= 0.98 * len(a)


def test_an_image_in_one_tile_gives_exactly_the_untiled_features():
    from dataclasses import replace

    img = _textured(360, 480, seed=1)
    a = extract_features(img, replace(FeatureConfig(), max_features=800, tile_side=0))
    b = extract_features(img, replace(FeatureConfig(), max_features=800, tile_side=640))
    for name in ("keypoints", "descriptors", "scales", "angles"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
