"""Decoding the phones' JPEG frames: checked, at full size for snaps and steps, or straight to the
preview tracker's small grey frame (a JPEG decoded at 1/2, 1/4 or 1/8 scale: libjpeg skips most
of the inverse DCT, no colour conversion and no downscale after it)."""

from __future__ import annotations

import cv2
import numpy as np

_REDUCED = {1: cv2.IMREAD_GRAYSCALE, 2: cv2.IMREAD_REDUCED_GRAYSCALE_2, 4: cv2.IMREAD_REDUCED_GRAYSCALE_4,
            8: cv2.IMREAD_REDUCED_GRAYSCALE_8}


class BadFrame(ValueError):
    """A frame or snap that is not a JPEG of an acceptable size."""


def check_jpeg_start(data: bytes) -> None:
    """BadFrame unless the bytes start as a JPEG does (cheap: on the event loop, before decoding)."""
    if len(data) < 4 or data[:2] != b"\xff\xd8":
        raise BadFrame("not a JPEG")


def decode_jpeg(data: bytes, max_px: int) -> np.ndarray:
    """(H, W, 3) uint8 BGR of JPEG bytes; BadFrame when they are not a JPEG or too large."""
    check_jpeg_start(data)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise BadFrame("JPEG does not decode")
    if max(img.shape[:2]) > max_px:
        raise BadFrame(f"frame {img.shape[1]}x{img.shape[0]} larger than {max_px} px")
    return img


def reduction(size: tuple[int, int], work_size: tuple[int, int]) -> int:
    """The largest JPEG decode scale divisor r in (8, 4, 2) that divides a (W, H) frame exactly and
    keeps at least the work size (W / r >= work width), else 1."""
    w, h = size
    for r in (8, 4, 2):
        if w % r == 0 and h % r == 0 and w // r >= work_size[0] and h // r >= work_size[1]:
            return r
    return 1


def decode_grey_for(data: bytes, size: tuple[int, int], work_size: tuple[int, int]) -> np.ndarray | None:
    """The (work h, work w) uint8 grey frame of a W x H = ``size`` JPEG for a tracker working at
    ``work_size`` (decoded at the reduced scale ``reduction`` gives, then INTER_AREA to the work size
    if that differs; pixel centres map as (x + 0.5) s - 0.5 either way), or None when the JPEG is
    not ``size`` (the phone turned: the caller decodes it in full). BadFrame when it does not decode."""
    check_jpeg_start(data)
    r = reduction(size, work_size)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), _REDUCED[r])
    if img is None:
        raise BadFrame("JPEG does not decode")
    if img.shape != (size[1] // r, size[0] // r):
        return None
    if (img.shape[1], img.shape[0]) != work_size:
        img = cv2.resize(img, work_size, interpolation=cv2.INTER_AREA)
    return img
