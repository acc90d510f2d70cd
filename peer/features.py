"""SIFT features as a phone computes them before it publishes a photo.

RootSIFT (Arandjelovic & Zisserman 2012): L1-normalise the SIFT vector, take the element-wise
square root; the result has unit L2 norm and Euclidean distance on it is the Hellinger kernel,
which clusters and matches better than raw SIFT. Components of a RootSIFT vector are in [0, 1]
but in practice below 0.5, so they are stored as uint8 round(v * 510) (255 ~ 0.5, clipped):
128 bytes per feature on the wire and in the store. ``Features.descriptors_float()`` gives the
unit-norm float vectors back.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from peer.config import FeatureConfig
from sofa_store.features import DESCRIPTOR_DIM, Features

IMAGE_SUFFIXES: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


class NoFeatures(ValueError):
    """A photo in which SIFT finds no keypoint (blank, featureless): it cannot be matched."""


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read a photo as (H, W, 3) uint8 BGR.

    Raises FileNotFoundError when the file is missing and ValueError with the reason when it is
    empty or cannot be decoded (corrupt, truncated, not an image).
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"image not found: {p}")
    data = p.read_bytes()
    if not data:
        raise ValueError(f"image file is empty: {p}")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None or img.size == 0:
        raise ValueError(f"cannot decode image (corrupt or not an image): {p}")
    return img


def require_features(features: Features, what: str) -> Features:
    """``features`` when it holds at least one keypoint; NoFeatures naming ``what`` otherwise."""
    if len(features) == 0:
        raise NoFeatures(f"no features found in {what} (a blank or featureless image cannot be matched)")
    return features


def rootsift_uint8(desc: np.ndarray, scale: float = 510.0) -> np.ndarray:
    """(N, 128) float SIFT descriptors -> (N, 128) uint8 RootSIFT (see module docstring)."""
    d = np.asarray(desc, np.float32)
    d = d / np.maximum(np.abs(d).sum(axis=1, keepdims=True), 1e-12)
    d = np.sqrt(np.maximum(d, 0.0))
    return np.clip(np.rint(d * scale), 0, 255).astype(np.uint8)


def _gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {img.dtype}")
    if img.ndim == 2:
        gray = img
    elif img.ndim == 3 and img.shape[2] == 3:
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        gray = img[:, :, 0]
    else:
        raise ValueError(f"image must be (H, W) or (H, W, 3), got shape {img.shape}")
    if gray.shape[0] < 16 or gray.shape[1] < 16:
        raise ValueError(f"image too small for SIFT: {gray.shape[1]}x{gray.shape[0]}")
    return np.ascontiguousarray(gray)


def extract_features(image: np.ndarray, config: FeatureConfig | None = None) -> Features:
    """SIFT keypoints and RootSIFT descriptors of one photo.

    image: (H, W) or (H, W, 3) uint8 (BGR). Returns Features with keypoints in pixels of the
    input image, at most ``config.max_features`` of them (the strongest responses), sorted by
    decreasing response so that truncating keeps the best. A featureless image gives N = 0.
    """
    config = config or FeatureConfig()
    gray = _gray(image)
    h, w = gray.shape
    scale = 1.0
    if config.max_side and max(h, w) > config.max_side:
        scale = config.max_side / max(h, w)
        gray = cv2.resize(gray, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
    sift = cv2.SIFT_create(
        nfeatures=config.max_features,
        nOctaveLayers=config.n_octave_layers,
        contrastThreshold=config.contrast_threshold,
        edgeThreshold=config.edge_threshold,
        sigma=config.sigma,
    )
    kp = np.zeros((0, 5), np.float32)  # x, y (px of gray), size, angle, response
    descs = [np.zeros((0, DESCRIPTOR_DIM), np.float32)]
    rows = [kp]
    for (x0, x1, y0, y1), (a0, a1, b0, b1) in sift_tiles(gray.shape[1], gray.shape[0], config.tile_side,
                                                         config.tile_margin):
        kps, desc = sift.detectAndCompute(gray[b0:b1, a0:a1], None)  # a view of gray: no copy
        if not kps or desc is None:
            continue
        r = np.array([(k.pt[0] + a0, k.pt[1] + b0, k.size, k.angle, k.response) for k in kps], np.float32)
        core = (r[:, 0] >= x0) & (r[:, 0] < x1) & (r[:, 1] >= y0) & (r[:, 1] < y1)  # each keypoint once
        rows.append(r[core])
        descs.append(np.asarray(desc, np.float32)[core])
        del kps, desc  # the tile's pyramid is already freed by OpenCV; its keypoint objects go here
    kp = np.concatenate(rows)
    if len(kp) == 0:
        z = np.zeros(0, np.float32)
        return Features(
            np.zeros((0, 2), np.float32), np.zeros((0, DESCRIPTOR_DIM), np.uint8), z, z.copy(), w, h
        )
    order = np.argsort(-kp[:, 4], kind="stable")[: config.max_features]
    pts = kp[order, :2] / scale
    sizes = kp[order, 2] / scale
    angles = kp[order, 3].copy()
    d = rootsift_uint8(np.concatenate(descs)[order], config.descriptor_scale)
    return Features(np.ascontiguousarray(pts, np.float32).reshape(-1, 2), d, sizes, angles, w, h)


def sift_tiles(
    width: int, height: int, tile_side: int, margin: int
) -> list[tuple[tuple[int, int, int, int], tuple[int, int, int, int]]]:
    """How extract_features cuts a (height, width) image: [(core (x0, x1, y0, y1), padded (a0, a1,
    b0, b1))], px, half-open. The cores cover the image once; the padded boxes add ``margin`` px of
    context each side (clipped to the image). Core origins are multiples of 64 px, so that SIFT's
    2x first octave and its halvings sample the same pixel grid as in the whole image. One tile
    (the whole image) when tile_side is 0 or the image fits in one."""
    if tile_side <= 0 or (width <= tile_side and height <= tile_side):
        return [((0, width, 0, height), (0, width, 0, height))]

    def cuts(n: int) -> list[int]:
        k = -(-n // tile_side)  # tiles along this side
        xs = [min(n, round(n * i / k / 64) * 64) for i in range(k)] + [n]
        return sorted(set(xs))

    xs, ys = cuts(width), cuts(height)
    out = []
    for y0, y1 in zip(ys[:-1], ys[1:], strict=True):
        for x0, x1 in zip(xs[:-1], xs[1:], strict=True):
            pad = (max(0, x0 - margin), min(width, x1 + margin), max(0, y0 - margin), min(height, y1 + margin))
            out.append(((x0, x1, y0, y1), pad))
    return out
