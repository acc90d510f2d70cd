"""`havealook store build` / `store info` on real photo files."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from peer.cli import main


def _scene_images(folder, n=4, seed=0):
    """n overlapping crops (shifted by 60 px) of one random texture, written as JPEG files."""
    rng = np.random.default_rng(seed)
    big = cv2.GaussianBlur(rng.uniform(0, 255, (520, 900)).astype(np.float32), (0, 0), 2.5)
    for _ in range(150):
        c = (int(rng.integers(0, 900)), int(rng.integers(0, 520)))
        cv2.circle(big, c, int(rng.integers(3, 25)), float(rng.uniform(0, 255)), -1)
    big = cv2.normalize(big, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        crop = big[20 : 20 + 480, 60 * i : 60 * i + 640]
        cv2.imwrite(str(folder / f"view {i}.jpg"), np.repeat(crop[:, :, None], 3, 2), [cv2.IMWRITE_JPEG_QUALITY, 95])


def _last_json(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


def test_build_and_info_json(tmp_path, capsys):
    photos = tmp_path / "photos"
    _scene_images(photos)
    db = tmp_path / "s.db"
    assert main(["store", "build", str(photos), "--db", str(db), "--json", "--max-features", "800"]) == 0
    cap = capsys.readouterr()
    fig = _last_json(cap.out)
    for k in ("photos", "features", "words", "multi_view_words", "build_s", "extract_s", "kendall_x", "kendall_y"):
        assert k in fig
    assert fig["photos"] == 4 and 0 < fig["features"] <= 3200
    assert fig["multi_view_words"] > 50
    assert fig["kendall_x"] < 0.1 and fig["kendall_y"] < 0.1
    assert "features [" in cap.err  # progress bar on stderr
    assert main(["store", "info", "--db", str(db), "--json"]) == 0
    info = _last_json(capsys.readouterr().out)
    assert info["photos"] == 4 and info["multi_view_words"] == fig["multi_view_words"]
    assert info["integrity"] == "ok"
    # ids are file stems made key-safe; building again adds nothing
    assert (
        main(["store", "build", str(photos), "--db", str(db), "--json", "--max-features", "800", "--no-progress"]) == 0
    )
    again = _last_json(capsys.readouterr().out)
    assert again["added"] == 0 and again["photos"] == 4


def test_build_reports_bad_inputs(tmp_path, capsys):
    photos = tmp_path / "photos"
    _scene_images(photos, n=2)
    (photos / "broken.jpg").write_bytes(b"\xff\xd8 not a jpeg")
    db = tmp_path / "s.db"
    assert main(["store", "build", str(photos), "--db", str(db), "--no-progress"]) == 1
    assert "cannot decode" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["store", "build", str(empty), "--db", str(db)]) == 1
    assert "no images" in capsys.readouterr().err
    assert main(["store", "info", "--db", str(tmp_path / "missing.db")]) == 1
    assert "not found" in capsys.readouterr().err


@pytest.mark.realdata
@pytest.mark.slow
def test_build_on_herz_jesus_subset(shared_data, tmp_path, capsys):
    src = shared_data / "herz-jesus-p25"
    photos = tmp_path / "images"
    photos.mkdir()
    for name in ("0005.jpg", "0006.jpg", "0007.jpg", "0008.jpg"):
        shutil.copy(src / "images" / name, photos / name)
    shutil.copy(src / "cameras.json", tmp_path / "cameras.json")  # found beside the folder: K stored
    db = tmp_path / "h.db"
    assert (
        main(["store", "build", str(photos), "--db", str(db), "--json", "--max-features", "1500", "--no-progress"]) == 0
    )
    fig = _last_json(capsys.readouterr().out)
    assert fig["photos"] == 4 and fig["multi_view_words"] > 200
    assert fig["kendall_x"] < 0.05 and fig["kendall_y"] < 0.05
    from sofa_store import Store

    s = Store(db)
    K = s.photo_K("0005")
    assert K is not None and K[0, 0] == pytest.approx(1379.74)
    s.close()
