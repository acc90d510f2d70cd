"""The photo-folder source: K per photo from the folder's own files (lund-door's cameras.json, a COLMAP
model, EXIF, --focal/--fov through `havealook peer`'s options), a bad file skipped with one warning
or, with --strict, a clear stop."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from peer.cli import build_parser
from peer.commands.peer import make_source as peer_make_source
from peer.intrinsics import IntrinsicsError, IntrinsicsOptions, pose_from_meta, read_cameras_json
from peer.sources.folder import FolderSource
from peer.sources.options import SourceOptions, make_source

SCALE = 0.25  # lund-door is 1296x1936; a quarter keeps reading quick


def _images(folder: Path, n: int = 3) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(4)
    for i in range(n):
        cv2.imwrite(str(folder / f"p{i}.jpg"), rng.integers(0, 256, (60, 80, 3), dtype=np.uint8))
    return folder


@pytest.fixture()
def lund_copy(shared_data: Path, tmp_path: Path) -> Path:
    """tmp/images/: 4 lund-door photos at a quarter size (no EXIF left), tmp/cameras.json: the ground truth."""
    src = shared_data / "lund-door"
    d = tmp_path / "images"
    d.mkdir()
    for p in sorted((src / "images").glob("*.JPG"))[:4]:
        img = cv2.imread(str(p))
        cv2.imwrite(str(d / p.name), cv2.resize(img, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA))
    shutil.copy(src / "cameras.json", tmp_path / "cameras.json")
    return d


@pytest.mark.realdata
def test_lund_door_folder_attaches_ground_truth_k_and_pose(lund_copy: Path, shared_data: Path) -> None:
    truth = read_cameras_json(shared_data / "lund-door" / "cameras.json")
    src = FolderSource(lund_copy)
    photos = src.photos()
    assert [p.photo_id for p in photos] == ["DSC_0001", "DSC_0002", "DSC_0003", "DSC_0004"]
    S = np.diag([SCALE, SCALE, 1.0])
    for p in photos:
        gt = truth[p.meta["file"]]
        np.testing.assert_allclose(p.K, S @ gt.K, atol=1e-9)  # 1296 * 0.25 = 324 exactly: K scaled by 1/4
        R, t = pose_from_meta(p.meta)
        np.testing.assert_allclose(R, gt.R, atol=1e-6)  # through a quaternion; cameras.json's R is orthonormal to ~1e-7
        np.testing.assert_allclose(t, gt.t, atol=1e-12)
        assert p.meta["K_source"] == "cameras.json"
    np.testing.assert_allclose(src.K, S @ truth["DSC_0004.JPG"].K)  # the live camera: the last photo
    # without cameras.json and with the EXIF gone (OpenCV wrote the copies), nothing gives K
    (lund_copy.parent / "cameras.json").unlink()
    bare = FolderSource(lund_copy)
    assert bare.K is None and all(p.K is None for p in bare.photos())


@pytest.mark.realdata
def test_lund_door_colmap_option(lund_copy: Path, shared_data: Path) -> None:
    """--colmap with lund-door's model: the same K and poses as the ground truth (cameras.json removed)."""
    (lund_copy.parent / "cameras.json").unlink()
    truth = read_cameras_json(shared_data / "lund-door" / "cameras.json")
    model = str(shared_data / "lund-door" / "colmap_ground_truth")
    for p in FolderSource(lund_copy, intrinsics=IntrinsicsOptions(colmap=model)).photos():
        gt = truth[p.meta["file"]]
        np.testing.assert_allclose(p.K, np.diag([SCALE, SCALE, 1]) @ gt.K, atol=1e-9)
        np.testing.assert_allclose(pose_from_meta(p.meta)[0], gt.R, atol=1e-6)
        assert p.meta["K_source"] == "colmap"


def test_bad_file_is_skipped_with_one_warning(tmp_path: Path, caplog) -> None:
    d = _images(tmp_path / "f")
    (d / "p1.jpg").write_bytes(b"\xff\xd8\xff truncated")
    (d / "p9.jpg").write_bytes(b"")  # the last one, the fixed view, is empty too
    caplog.set_level(logging.WARNING, logger="havealook.sources")
    src = FolderSource(d)
    assert [p.photo_id for p in src.photos()] == ["p0", "p2"]
    warned = [r.getMessage() for r in caplog.records]
    assert sum("skipping p1.jpg: cannot decode image" in m for m in warned) == 1
    assert sum("skipping p9.jpg: image file is empty" in m for m in warned) == 1
    assert any(m.startswith("2 of 4 photos in") for m in warned)
    assert any(m.startswith("2 of 2 photos in") and "have no intrinsics K" in m for m in warned)  # said once
    assert src.frame().shape == (60, 80, 3)  # the fixed view falls back to the last readable photo (p2)
    np.testing.assert_array_equal(src.frame(), cv2.imread(str(d / "p2.jpg")))
    with pytest.raises(ValueError, match=r"cannot decode image .*p1\.jpg.*--strict"):
        FolderSource(d, strict=True).photos()
    for p in d.iterdir():
        p.write_bytes(b"junk")
    with pytest.raises(ValueError, match="no readable images"):
        FolderSource(d).photos()


def test_peer_options_give_k(tmp_path: Path) -> None:
    """`havealook peer --photos DIR --fov 90` / `--focal 50`: K on every photo and on the fixed view."""
    d = _images(tmp_path / "f")
    parser = build_parser()
    base = ["peer", "--session", "s", "--secret", "k", "--photos", str(d)]
    src = peer_make_source(parser.parse_args([*base, "--fov", "90"]))
    np.testing.assert_allclose(src.K, [[40, 0, 40], [0, 40, 30], [0, 0, 1]])  # 80 px wide, 90 degrees: f = 40
    assert all(p.meta["K_source"] == "option" for p in src.photos())
    src = peer_make_source(parser.parse_args([*base, "--focal", "50"]))
    assert src.K[0, 0] == 50 and src.photos()[0].K[1, 1] == 50
    assert peer_make_source(parser.parse_args(base)).K is None  # nothing gives K: none (said in the log)
    with pytest.raises(SystemExit):  # argparse: one or the other
        parser.parse_args([*base, "--fov", "90", "--focal", "50"])
    assert peer_make_source(parser.parse_args([*base, "--strict"])).strict


def test_options_errors(tmp_path: Path) -> None:
    d = _images(tmp_path / "f")
    with pytest.raises(ValueError, match="--fov only apply to --photos"):
        make_source(SourceOptions(video="0", fov_deg=60.0))
    with pytest.raises(ValueError, match="between 0 and 180"):
        make_source(SourceOptions(photos=str(d), fov_deg=0.0))
    (d / "cameras.json").write_text('{"cameras": {"p0.jpg": {"K": [[1, 0, 0], [0, 1, 0]]}}}')
    with pytest.raises(IntrinsicsError, match=r"cameras\.json:1: camera 'p0.jpg': K must be 3x3"):
        make_source(SourceOptions(photos=str(d)))
    (d / "cameras.json").write_text(json.dumps({"cameras": {"p0.jpg": {"K": [[70, 0, 40], [0, 70, 30], [0, 0, 1]]}}}))
    src = make_source(SourceOptions(photos=str(d)))
    assert [None if p.K is None else p.K[0, 0] for p in src.photos()] == [70.0, None, None]
