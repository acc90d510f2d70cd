"""`havealook store export --colmap DIR --db FILE`, then reading DIR back (`peer --photos ... --colmap DIR`):
the same K, the same poses where they were known, the identity written (and marked) where not."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from peer.cli import main
from peer.config import FeatureConfig
from peer.features import extract_features
from peer.intrinsics import IntrinsicsOptions, pose_from_meta, read_colmap_text
from peer.intrinsics.camera_info import quat_to_rotation
from peer.sources.folder import FolderSource
from sofa_store import Store

K1 = [[150.0, 0.0, 80.0], [0.0, 150.0, 60.0], [0.0, 0.0, 1.0]]
K2 = [[140.25, 0.0, 79.5], [0.0, 141.5, 60.25], [0.0, 0.0, 1.0]]  # fx != fy: PINHOLE


def _folder(tmp_path: Path) -> Path:
    """a, b: K1 with poses; c: K2 without pose; d: no K."""
    d = tmp_path / "photos"
    d.mkdir()
    rng = np.random.default_rng(7)
    for n in "abcd":
        img = cv2.GaussianBlur(rng.integers(0, 256, (120, 160, 3), dtype=np.uint8), (3, 3), 0)
        cv2.imwrite(str(d / f"{n}.png"), img)
    R = quat_to_rotation([0.8, 0.2, -0.4, 0.4])
    cams = {
        "a.png": {"K": K1, "R": np.eye(3).tolist(), "t": [0.5, 0, 0]},
        "b.png": {"K": K1, "R": R.tolist(), "t": [1.0, -2.0, 3.5]},
        "c.png": {"K": K2},
    }
    (d / "cameras.json").write_text(json.dumps({"cameras": cams}))
    return d


def _store(folder: Path, db: Path) -> list:
    photos = FolderSource(folder).photos()
    store = Store(str(db))
    try:
        for p in photos:
            store.add_photo(p.photo_id, extract_features(p.image, FeatureConfig()), K=p.K, meta=p.meta)
    finally:
        store.close()
    return photos


def test_export_then_import_gives_the_same_k_and_poses(tmp_path: Path, capsys) -> None:
    d = _folder(tmp_path)
    photos = _store(d, tmp_path / "s.db")
    out = tmp_path / "model"
    assert main(["store", "export", "--colmap", str(out), "--db", str(tmp_path / "s.db"), "--json"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed[0].startswith(f"exported 3 photos to {out}: 2 cameras, 2 with pose, 1 without (identity written)")
    assert printed[0].endswith("; 1 photo without K not exported: d")
    assert json.loads(printed[-1])["without_K"] == 1
    assert (out / "points3D.txt").read_text().count("\n") == 3  # header only: no points
    cams = (out / "cameras.txt").read_text()
    assert "1 SIMPLE_PINHOLE 160 120 150.0 80.0 60.0" in cams and "2 PINHOLE 160 120 140.25 141.5 79.5 60.25" in cams
    assert "# c.png: pose unknown, identity written" in (out / "images.txt").read_text()
    model = read_colmap_text(out)
    assert sorted(model) == ["a.png", "b.png", "c.png"]
    for p in photos[:3]:
        got = model[p.meta["file"]]
        np.testing.assert_array_equal(got.K, p.K)  # exact: floats written as repr
        pose = pose_from_meta(p.meta)
        if pose is None:
            np.testing.assert_array_equal(got.R, np.eye(3))
            np.testing.assert_array_equal(got.t, np.zeros(3))
        else:
            np.testing.assert_allclose(got.R, pose[0], atol=1e-12)
            np.testing.assert_allclose(got.t, pose[1], atol=1e-12)
    # import: the photo folder read with --colmap (its cameras.json set aside) gives the same K back
    (d / "cameras.json").rename(tmp_path / "set-aside.json")
    back = FolderSource(d, intrinsics=IntrinsicsOptions(colmap=str(out))).photos()
    for a, b in zip(photos, back, strict=True):
        if a.K is None:
            assert b.K is None
        else:
            np.testing.assert_array_equal(a.K, b.K)
            assert b.meta["K_source"] == "colmap"
    np.testing.assert_allclose(pose_from_meta(back[1].meta)[0], pose_from_meta(photos[1].meta)[0], atol=1e-12)


def test_export_errors(tmp_path: Path, capsys) -> None:
    assert main(["store", "export", "--colmap", str(tmp_path / "m"), "--db", str(tmp_path / "none.db")]) == 1
    assert "store file not found" in capsys.readouterr().err
    d = _folder(tmp_path)
    (d / "cameras.json").unlink()
    _store(d, tmp_path / "nok.db")
    capsys.readouterr()  # the build's own lines (a warning that the folder has no K): not the export's
    assert main(["store", "export", "--colmap", str(tmp_path / "m"), "--db", str(tmp_path / "nok.db")]) == 1
    err = capsys.readouterr().err
    assert "no photo in" in err and "has intrinsics K: nothing to export (4 photos without K)" in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "m").exists()


@pytest.mark.parametrize("bad", ["skew", "name"])
def test_writer_refuses_what_colmap_cannot_hold(tmp_path: Path, bad: str) -> None:
    from peer.intrinsics.colmap_write import ExportPhoto, write_colmap_text

    K = np.array(K1)
    if bad == "skew":
        K[0, 1] = 2.0
    p = ExportPhoto(name="a b.jpg" if bad == "name" else "a.jpg", width=160, height=120, K=K)
    with pytest.raises(ValueError, match="skew" if bad == "skew" else "without whitespace"):
        write_colmap_text(tmp_path, [p])
