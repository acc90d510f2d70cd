"""`havealook guide` end to end on a real SQLite store (herz-jesus case 00): the JSON line, the
overlay image, and clear errors for bad input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from peer.cli import main
from peer.features import extract_features, read_image

pytestmark = pytest.mark.realdata
STORE_PHOTOS = ("0008.jpg", "0009.jpg", "0010.jpg", "0012.jpg", "0013.jpg", "0024.jpg")


@pytest.fixture(scope="module")
def db(shared_data, tmp_path_factory):
    from sofa_store import Store, StoreConfig

    path = tmp_path_factory.mktemp("store") / "hj.db"
    store = Store(str(path), StoreConfig(min_photos_to_build=len(STORE_PHOTOS)))
    for name in STORE_PHOTOS:
        store.add_photo(name, extract_features(read_image(shared_data / "herz-jesus-p25" / "images" / name)))
    store.close()
    return path


@pytest.fixture(scope="module")
def case(shared_data):
    d = shared_data / "herz-jesus-p25" / "guide-cases" / "case_00"
    return d, json.loads((d / "case.json").read_text())


def test_guide_json_and_overlay(db, case, capsys, tmp_path):
    d, c = case
    out = tmp_path / "overlay.png"
    K = np.array(c["initial_K"])
    rc = main(["guide", "--db", str(db), "--initial", str(d / "initial.jpg"), "--destination",
               str(d / "destination.jpg"), "--target", "{:.1f},{:.1f}".format(*c["target"]), "--out", str(out),
               "--K", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}", "--json"])
    assert rc == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    res = json.loads(lines[-1])
    for key in ("status", "point", "in_view", "final", "support", "inlier_lines", "direction", "rotation_deg"):
        assert key in res
    assert res["status"] == "ok" and res["final"] is True and res["in_view"] is False
    assert np.linalg.norm(np.array(res["point"]) - np.array(c["truth"])) < 0.05 * c["initial_size"][0]
    assert len(res["inlier_lines"]) == len(res["support"]) >= 2
    assert res["direction"][0] < 0 and res["rotation_deg"] > 20  # ~730 px left at f=1380: ~30 deg
    img = cv2.imread(str(out))
    assert img is not None and img.shape[:2] == (408, 614)
    assert np.abs(img.astype(int) - cv2.imread(str(d / "initial.jpg")).astype(int)).sum() > 0  # drawn on


def test_guide_without_json_prints_a_summary(db, case, capsys):
    d, _ = case
    assert main(["guide", "--db", str(db), "--initial", str(d / "initial.jpg"), "--destination",
                 str(d / "destination.jpg")]) == 0
    assert capsys.readouterr().out.startswith("guide: ")


@pytest.mark.parametrize("args, message", [
    (["--target", "12"], "--target"),
    (["--K", "1,2,3"], "--K"),
])
def test_bad_arguments_give_clear_errors(db, case, capsys, args, message):
    d, _ = case
    rc = main(["guide", "--db", str(db), "--initial", str(d / "initial.jpg"), "--destination",
               str(d / "destination.jpg"), *args])
    assert rc == 1 and message in capsys.readouterr().err


def test_missing_store_and_corrupt_image(tmp_path, case, capsys, db):
    d, _ = case
    assert main(["guide", "--db", str(tmp_path / "none.db"), "--initial", str(d / "initial.jpg"),
                 "--destination", str(d / "destination.jpg")]) == 1
    assert "store not found" in capsys.readouterr().err
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not a jpeg")
    assert main(["guide", "--db", str(db), "--initial", str(bad), "--destination",
                 str(d / "destination.jpg")]) == 1
    assert "cannot decode" in capsys.readouterr().err
