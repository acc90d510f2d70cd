"""A photo's wire form: the PhotoFeatures message from / to sofa_store Features, and JPEG bytes.

Pure conversions (arrays in, arrays or bytes out); no Zenoh.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import cv2
import numpy as np

from protocol import PhotoFeatures
from protocol.identity import Identity, sign_photo
from protocol.limits import MAX_IMAGE_SIDE
from protocol.messages import PUBLIC_KEY_BYTES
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
    peer_id: str, photo_id: str, feats: Any, K: np.ndarray | None, meta: dict, timestamp: float | None = None,
    sign: tuple[Identity, str] | None = None,
) -> PhotoFeatures:
    """The compact wire form of a sofa_store Features (N keypoints (N, 2) px, descriptors (N, 128)
    uint8; scales/angles as float16: a store holds them as float32 of those float16 values, so a
    copy rebuilt from a store is the same content). ``timestamp``: wall time s (None: now).
    ``sign``: (the publisher's identity, the session): the publisher signs the content
    (protocol.identity.sign_photo); None: unsigned."""
    msg = PhotoFeatures(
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
    return msg if sign is None else sign_photo(sign[0], sign[1], msg)


def with_signature(msg: PhotoFeatures, blob: bytes | None) -> PhotoFeatures:
    """``msg`` carrying a stored content signature (``blob``: signer key + signature, as
    ``signature_blob`` gives it; None: unsigned, ``msg`` as is)."""
    if blob is None:
        return msg
    return dataclasses.replace(msg, signer=blob[:PUBLIC_KEY_BYTES], signature=blob[PUBLIC_KEY_BYTES:])


def signature_blob(msg: PhotoFeatures) -> bytes | None:
    """A message's content signature as stored with the photo (signer key + signature, 96 bytes), or None."""
    return msg.signer + msg.signature if msg.signature else None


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


MAX_JPEG_PIXELS = 50_000_000  # check_jpeg: a photo larger than this is not decoded (header bomb)
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) px from a JPEG's frame header, without decoding; ValueError if there is none."""
    if not data.startswith(b"\xff\xd8"):
        raise ValueError("not a JPEG (no SOI marker)")
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise ValueError(f"JPEG marker expected at byte {i}")
        m = data[i + 1]
        if m == 0xFF:  # fill byte
            i += 1
            continue
        if m in (0x01, *range(0xD0, 0xD8)):  # standalone markers
            i += 2
            continue
        seg = int.from_bytes(data[i + 2 : i + 4], "big")
        if m in _SOF:
            if i + 9 > n:
                break
            return int.from_bytes(data[i + 7 : i + 9], "big"), int.from_bytes(data[i + 5 : i + 7], "big")
        if m in (0xD9, 0xDA) or seg < 2:
            break
        i += 2 + seg
    raise ValueError("JPEG has no frame header before its image data")


def check_jpeg(data: bytes, width: int, height: int) -> np.ndarray:
    """Decode a JPEG from the network within size limits: its header must give (width, height)
    (at most MAX_IMAGE_SIDE a side, MAX_JPEG_PIXELS in all) before it is decoded, it must end with
    an EOI marker (a truncated file does not) and decode to that size. Returns the (H, W[, 3])
    uint8 image; ValueError saying why not."""
    w, h = jpeg_size(data)
    if (w, h) != (int(width), int(height)):
        raise ValueError(f"JPEG header says {w}x{h}, the message {width}x{height}")
    if not (0 < w <= MAX_IMAGE_SIDE and 0 < h <= MAX_IMAGE_SIDE) or w * h > MAX_JPEG_PIXELS:
        raise ValueError(f"JPEG of {w}x{h} px exceeds the limits")
    if not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
        raise ValueError("JPEG is truncated (no EOI marker)")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.shape[:2] != (h, w):
        raise ValueError("JPEG does not decode")
    return img
