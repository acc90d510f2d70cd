"""A photo's wire form: the PhotoFeatures message from / to sofa_store Features, and JPEG bytes.

Pure conversions (arrays in, arrays or bytes out); no Zenoh.
"""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np

from protocol import PhotoFeatures
from sofa_store.features import Features


def encode_jpeg(image: np.ndarray, quality: int, width: int | None = None) -> bytes:
    """JPEG bytes of a (H, W[, 3]) uint8 image at ``quality`` (0-100), optionally downscaled to
    ``width`` px (aspect kept)."""
    img = np.asarray(image)
    if width and img.shape[1] > width:
        h = max(1, round(img.shape[0] * width / img.shape[1]))
        img = cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def features_message(
    peer_id: str, photo_id: str, feats: Any, K: np.ndarray | None, meta: dict, timestamp: float | None = None
) -> PhotoFeatures:
    """The compact wire form of a sofa_store Features (N keypoints (N, 2) px, descriptors (N, 128)
    uint8; scales/angles as float16: a store holds them as float32 of those float16 values, so a
    copy rebuilt from a store is the same content). ``timestamp``: wall time s (None: now)."""
    return PhotoFeatures(
        peer_id=peer_id,
        photo_id=photo_id,
        width=int(feats.width),
        height=int(feats.height),
        keypoints=np.asarray(feats.keypoints, np.float32),
        descriptors=np.asarray(feats.descriptors, np.uint8),
        scales=np.asarray(feats.scales).astype(np.float16),
        angles=np.asarray(feats.angles).astype(np.float16),
        K=None if K is None else np.asarray(K, float),
        timestamp=time.time() if timestamp is None else float(timestamp),
        meta=meta,
    )


def store_features(msg: PhotoFeatures) -> Features:
    """sofa_store Features from a PhotoFeatures message (float32 scales/angles)."""
    return Features(
        keypoints=msg.keypoints.astype(np.float32),
        descriptors=msg.descriptors,
        scales=msg.scales.astype(np.float32),
        angles=msg.angles.astype(np.float32),
        width=msg.width,
        height=msg.height,
    )
