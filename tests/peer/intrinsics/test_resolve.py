"""The precedence option > cameras.json > COLMAP model > EXIF > none, one log line per photo, resized
copies, and COLMAP binary models through pycolmap (or one clear line without it)."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import ExifTags, Image

from peer.intrinsics import IntrinsicsError, IntrinsicsOptions, IntrinsicsResolver, read_colmap_model
from peer.intrinsics.camera_info import quat_to_rotation
from peer.intrinsics.exif import DIAGONAL_35MM


def _photo(path: Path, size=(400, 300), f35: int | None = None) -> Path:
    img = Image.fromarray(np.random.default_rng(2).integers(0, 256, (size[1], size[0], 3), dtype=np.uint8))
    exif = Image.Exif()
    if f35 is not None:
        exif.get_ifd(ExifTags.IFD.Exif)[ExifTags.Base.FocalLengthIn35mmFilm] = f35
    img.save(path, exif=exif.tobytes() if f35 else b"")
    return path


def _folder(tmp_path: Path) -> Path:
    """images/: a (in cameras.json and the COLMAP model, EXIF too), b (COLMAP and EXIF), c (EXIF), d (nothing)."""
    d = tmp_path / "images"
    d.mkdir()
    for n in "abc":
        _photo(d / f"{n}.jpg", f35=28)
    _photo(d / "d.jpg")
    (tmp_path / "cameras.json").write_text(
        json.dumps(
            {"cameras": {"a.jpg": {"K": [[111.0, 0, 200], [0, 111, 150], [0, 0, 1]], "width": 400, "height": 300}}}
        )
    )
    sparse = d / "sparse" / "0"
    sparse.mkdir(parents=True)
    (sparse / "cameras.txt").write_text("1 SIMPLE_RADIAL 400 300 222 200 150 0.01\n")
    (sparse / "images.txt").write_text("1 1 0 0 0 0 0 0 1 images/a.jpg\n\n2 0.9 0.1 -0.3 0.2 1 2 3 1 b.jpg\n\n")
    return d


def test_precedence_and_one_log_line_per_photo(tmp_path: Path, caplog) -> None:
    d = _folder(tmp_path)
    caplog.set_level(logging.INFO, logger="havealook.intrinsics")
    r = IntrinsicsResolver(d)
    got = {n: r.lookup(d / f"{n}.jpg", 400, 300) for n in "abcd"}
    assert got["a"].source == "cameras.json" and got["a"].K[0, 0] == 111
    assert got["b"].source == "colmap" and got["b"].K[0, 0] == 222
    np.testing.assert_allclose(got["b"].R, quat_to_rotation([0.9, 0.1, -0.3, 0.2]))
    np.testing.assert_array_equal(got["b"].t, [1, 2, 3])
    assert got["c"].source == "exif" and got["c"].K[0, 0] == pytest.approx(28 * 500 / DIAGONAL_35MM)
    assert got["d"] is None
    lines = [rec.getMessage() for rec in caplog.records if rec.getMessage().startswith("intrinsics ")]
    assert [ln.split(":")[0] for ln in lines] == [f"intrinsics {n}.jpg" for n in "abcd"]
    assert "cameras.json: f=111.0 px" in lines[0] and "colmap: f=222.0 px" in lines[1] and "with pose" in lines[1]
    assert "none (no K" in lines[3]
    # an explicit option wins over every file; --fov gives f from the width
    r = IntrinsicsResolver(d, IntrinsicsOptions(fov_deg=90.0))
    for n in "abcd":
        info = r.lookup(d / f"{n}.jpg", 400, 300)
        assert info.source == "option" and info.K[0, 0] == pytest.approx(200.0) and info.R is None
    assert IntrinsicsResolver(d, IntrinsicsOptions(focal_px=321.0)).lookup(d / "a.jpg", 400, 300).K[0, 0] == 321.0
    (tmp_path / "cameras.json").write_text("{ broken")  # with an option, no camera file is read
    assert IntrinsicsResolver(d, IntrinsicsOptions(focal_px=321.0)).cameras_json_path is None
    # auto-detection off: only EXIF is left
    assert IntrinsicsResolver(d, IntrinsicsOptions(auto=False)).lookup(d / "a.jpg", 400, 300).source == "exif"


def test_resized_copy_and_other_shape(tmp_path: Path, caplog) -> None:
    d = _folder(tmp_path)
    r = IntrinsicsResolver(d)
    half = r.lookup(d / "a.jpg", 200, 150)  # a half-size copy: K scaled
    np.testing.assert_allclose(half.K, [[55.5, 0, 100], [0, 55.5, 75], [0, 0, 1]])
    caplog.set_level(logging.WARNING)
    other = r.lookup(d / "b.jpg", 300, 300)  # another shape: the COLMAP model passed over, and EXIF (400x300)
    assert other is None
    want = "b.jpg: the COLMAP model is for 400x300, the image is 300x300: not used"
    assert any(want in rec.getMessage() for rec in caplog.records)


def test_bad_options_and_files(tmp_path: Path) -> None:
    d = _folder(tmp_path)
    with pytest.raises(ValueError, match="not both"):
        IntrinsicsOptions(focal_px=100.0, fov_deg=60.0)
    with pytest.raises(ValueError, match="between 0 and 180"):
        IntrinsicsOptions(fov_deg=200.0)
    with pytest.raises(FileNotFoundError, match="cameras file not found"):
        IntrinsicsResolver(d, IntrinsicsOptions(cameras=str(tmp_path / "nope.json")))
    with pytest.raises(FileNotFoundError, match="no COLMAP model"):
        IntrinsicsResolver(d, IntrinsicsOptions(colmap=str(tmp_path)))
    (d / "sparse" / "0" / "cameras.txt").write_text("1 PINHOLE 400 300 222 200 150\n")
    with pytest.raises(IntrinsicsError, match=r"cameras.txt:1: PINHOLE needs 4 parameters, got 3"):
        IntrinsicsResolver(d)  # found automatically, read at once: the error comes before any photo


def test_colmap_binary(tmp_path: Path, shared_data: Path) -> None:
    """With pycolmap: lund-door's model written as .bin reads back to the text model's K, R, t. Without:
    one line saying what to install."""
    text = shared_data / "lund-door" / "colmap_ground_truth"
    if not (text / "cameras.txt").is_file():
        pytest.skip("lund-door's COLMAP model is absent")
    try:
        import pycolmap
    except ModuleNotFoundError:
        (tmp_path / "cameras.bin").write_bytes(b"\0" * 8)
        (tmp_path / "images.bin").write_bytes(b"\0" * 8)
        with pytest.raises(IntrinsicsError) as exc:
            read_colmap_model(tmp_path)
        assert str(exc.value).startswith(f"{tmp_path}: ") and "pip install 'havealook[sfm]'" in str(exc.value)
        return
    pycolmap.Reconstruction(str(text)).write_binary(str(tmp_path))
    for f in ("cameras.txt", "images.txt"):
        assert not (tmp_path / f).exists()
    got, want = read_colmap_model(tmp_path), read_colmap_model(text)
    assert sorted(got) == sorted(want)
    for name, w in want.items():
        g = got[name]
        np.testing.assert_allclose(g.K, w.K, atol=1e-9)
        # the text's quaternions have 6 digits (norm 1 +- 1e-6); pycolmap and this reader normalise differently
        np.testing.assert_allclose(g.R, w.R, atol=1e-5)
        np.testing.assert_allclose(g.t, w.t, atol=1e-9)
        assert g.model == w.model and g.distortion == pytest.approx(w.distortion)
    shutil.rmtree(tmp_path)
