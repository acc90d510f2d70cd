"""peer.net.photos.check_jpeg: a JPEG from the wire decodes within size limits, checked from its
header before it is decoded (bombs, truncated files, random bytes refused)."""

from __future__ import annotations

import numpy as np
import pytest

from peer.net.photos import check_jpeg, encode_jpeg, jpeg_size

IMG = (np.random.default_rng(1).random((240, 320, 3)) * 255).astype(np.uint8)
JPEG = encode_jpeg(IMG, 90)


def _with_size(w: int, h: int) -> bytes:
    i = JPEG.index(b"\xff\xc0")
    return JPEG[: i + 5] + h.to_bytes(2, "big") + w.to_bytes(2, "big") + JPEG[i + 9 :]


def test_a_real_jpeg_passes() -> None:
    assert jpeg_size(JPEG) == (320, 240)
    assert check_jpeg(JPEG, 320, 240).shape == (240, 320, 3)


@pytest.mark.parametrize(
    "what, data, w, h, match",
    [
        ("30000x30000 header bomb", _with_size(30000, 30000), 30000, 30000, "limits"),
        ("65500x65500 header bomb", _with_size(65500, 65500), 65500, 65500, "limits"),
        ("16000x16000 (256 MP)", _with_size(16000, 16000), 16000, 16000, "limits"),
        ("header disagrees with the message", JPEG, 640, 480, "header says"),
        ("truncated", JPEG[: len(JPEG) // 2], 320, 240, "truncated"),
        ("4-byte file", b"\xff\xd8\xff\xd9", 1, 1, "frame header"),
        ("random bytes after SOI", b"\xff\xd8" + np.random.default_rng(2).bytes(1 << 20), 320, 240, "marker|header"),
        ("not a JPEG", b"GIF89a" + b"\x00" * 100, 1, 1, "SOI"),
    ],
)
def test_bad_jpegs_refused(what: str, data: bytes, w: int, h: int, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        check_jpeg(data, w, h)
