"""EXIF focal length on JPEGs this test writes with Pillow (35 mm equivalent, focal plane resolution in
each unit, a quarter-turn orientation, a resized copy, no EXIF), and on lund-door's real EXIF."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import ExifTags, Image, TiffImagePlugin

from peer.intrinsics import read_cameras_json, read_exif_intrinsics
from peer.intrinsics.exif import DIAGONAL_35MM

T = ExifTags.Base
Q = TiffImagePlugin.IFDRational


def _jpeg(path: Path, size: tuple[int, int], orientation: int | None = None, **tags: object) -> Path:
    """A JPEG of size (W, H) as stored, with the given Exif-IFD tags (by ExifTags.Base name)."""
    rng = np.random.default_rng(1)
    img = Image.fromarray(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8))
    exif = Image.Exif()
    if orientation is not None:
        exif[T.Orientation] = orientation
    sub = exif.get_ifd(ExifTags.IFD.Exif)
    for name, v in tags.items():
        sub[T[name]] = v
    img.save(path, exif=exif.tobytes() if (tags or orientation) else b"", quality=90)
    return path


def test_35mm_equivalent(tmp_path: Path) -> None:
    # a 4:3 phone photo, 26 mm equivalent: f_px = 26 * diagonal_px / 43.27
    p = _jpeg(tmp_path / "a.jpg", (400, 300), FocalLengthIn35mmFilm=26, FocalLength=Q(43, 10))
    info = read_exif_intrinsics(p)
    f = 26 * 500 / DIAGONAL_35MM
    np.testing.assert_allclose(info.K, [[f, 0, 200], [0, f, 150], [0, 0, 1]])
    assert info.source == "exif" and "35 mm equivalent 26 mm" in info.describe()
    # horizontal field of view of a 26 mm lens on 36x24 film's diagonal-equivalent frame
    fov = 2 * math.degrees(math.atan(200 / f))
    assert 60 < fov < 70


@pytest.mark.parametrize("unit, per_mm", [(2, 1 / 25.4), (3, 0.1), (4, 1.0), (None, 1 / 25.4)])
def test_focal_plane_resolution(tmp_path: Path, unit: int | None, per_mm: float) -> None:
    # 5.6 mm lens; sensor 250 px/mm across x, 240 px/mm across y (non-square on purpose)
    tags = {
        "FocalLength": Q(56, 10),
        "FocalPlaneXResolution": Q(int(250 / per_mm * 100), 100),
        "FocalPlaneYResolution": Q(int(240 / per_mm * 100), 100),
    }
    if unit is not None:
        tags["FocalPlaneResolutionUnit"] = unit
    info = read_exif_intrinsics(_jpeg(tmp_path / "b.jpg", (320, 240), **tags))
    np.testing.assert_allclose(info.K, [[5.6 * 250, 0, 160], [0, 5.6 * 240, 120], [0, 0, 1]], rtol=1e-4)


def test_quarter_turn_swaps_size_and_axes(tmp_path: Path) -> None:
    """Orientation 6 (stored landscape, shown portrait): OpenCV decodes it turned, K must fit that."""
    p = _jpeg(
        tmp_path / "c.jpg",
        (320, 240),
        orientation=6,
        FocalLength=Q(56, 10),
        FocalPlaneXResolution=Q(250, 1),
        FocalPlaneYResolution=Q(240, 1),
        FocalPlaneResolutionUnit=4,
    )
    h, w = cv2.imread(str(p)).shape[:2]
    assert (w, h) == (240, 320)
    info = read_exif_intrinsics(p)
    assert (info.width, info.height) == (240, 320)
    np.testing.assert_allclose(info.K, [[5.6 * 240, 0, 120], [0, 5.6 * 250, 160], [0, 0, 1]], rtol=1e-9)


def test_resized_copy_scales_focal_plane_resolution(tmp_path: Path) -> None:
    """A copy at half the size the camera wrote (PixelXDimension 640): half the focal length in px."""
    p = _jpeg(
        tmp_path / "d.jpg",
        (320, 240),
        FocalLength=Q(4, 1),
        FocalPlaneXResolution=Q(200, 1),
        FocalPlaneResolutionUnit=4,
        ExifImageWidth=640,
        ExifImageHeight=480,
    )
    np.testing.assert_allclose(read_exif_intrinsics(p).K[0, 0], 4 * 200 / 2)


def test_no_usable_exif_gives_none(tmp_path: Path) -> None:
    assert read_exif_intrinsics(_jpeg(tmp_path / "plain.jpg", (64, 48))) is None  # no EXIF at all
    assert read_exif_intrinsics(_jpeg(tmp_path / "nofp.jpg", (64, 48), FocalLength=Q(4, 1))) is None  # no sensor size
    assert read_exif_intrinsics(_jpeg(tmp_path / "zero.jpg", (64, 48), FocalLengthIn35mmFilm=0)) is None
    png = tmp_path / "x.png"
    cv2.imwrite(str(png), np.zeros((8, 8, 3), np.uint8))
    assert read_exif_intrinsics(png) is None
    junk = tmp_path / "junk.jpg"
    junk.write_bytes(b"\xff\xd8 not a jpeg")
    assert read_exif_intrinsics(junk) is None


@pytest.mark.realdata
def test_lund_door_exif_is_near_ground_truth(shared_data: Path) -> None:
    """The Nikon D60's own EXIF (29 mm, 43 mm equivalent) gives f within 6% of the calibrated 2435 px."""
    d = shared_data / "lund-door"
    truth = read_cameras_json(d / "cameras.json")
    for name in ("DSC_0001.JPG", "DSC_0012.JPG"):
        info = read_exif_intrinsics(d / "images" / name)
        gt = truth[name].K
        assert abs(info.K[0, 0] / gt[0, 0] - 1) < 0.06, (info.K[0, 0], gt[0, 0])
        np.testing.assert_allclose(info.K[:2, 2], gt[:2, 2], atol=1.0)  # centre: (648, 968)
