"""`havealook guide` end to end on a real SQLite store (herz-jesus case 00): the JSON line, the
overlay image, and one-line errors for bad input (exit 2: usage, 1: failure; no traceback)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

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
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1  # a usage error: exit 2


def _guide(db, case, *args: str) -> list[str]:
    d, _ = case
    return ["guide", "--db", str(db), "--initial", str(d / "initial.jpg"), "--destination",
            str(d / "destination.jpg"), *args]


def test_out_with_unknown_image_format_is_a_usage_error(db, case, tmp_path):
    # cv2.imwrite raised cv2.error (a traceback) after the whole guidance run; now checked first,
    # in the real CLI process
    out = tmp_path / "x.foo"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    r = subprocess.run([sys.executable, "-m", "peer.cli", *_guide(db, case, "--out", str(out))],
                       capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2 and r.stdout == ""
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("havealook guide: error: --out") and "'.foo'" in line
    assert not out.exists()


def test_out_into_a_missing_folder_fails_in_one_line(db, case, tmp_path, capsys):
    assert main(_guide(db, case, "--out", str(tmp_path / "no" / "such" / "dir" / "o.png"))) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot write overlay image" in err[0]


@pytest.mark.parametrize("target", [["--target", "99999,5"], ["--target=-40,10"], ["--target", "10,1e6"]])
def test_target_outside_the_destination_is_a_usage_error(db, case, capsys, target):
    assert main(_guide(db, case, *target)) == 2
    err = capsys.readouterr().err
    assert "lies outside the destination photo" in err and "614x408" in err


def test_target_outside_a_store_photo_destination(db, case, capsys):
    d, _ = case
    rc = main(["guide", "--db", str(db), "--initial", str(d / "initial.jpg"), "--destination", "0012.jpg",
               "--target", "5000,5"])
    assert rc == 2 and "outside the destination photo" in capsys.readouterr().err


def test_featureless_view_says_so(db, case, tmp_path, capsys):
    flat = tmp_path / "flat.png"
    cv2.imwrite(str(flat), np.full((300, 400, 3), 128, np.uint8))
    d, _ = case
    assert main(["guide", "--db", str(db), "--initial", str(flat), "--destination", str(d / "destination.jpg")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no features found in --initial" in err[0] and "reshape" not in err[0]


def test_unusable_store_file(tmp_path, case, capsys):
    d, _ = case
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not an SQLite database" * 10)
    before = junk.read_bytes()
    assert main(["guide", "--db", str(junk), "--initial", str(d / "initial.jpg"), "--destination",
                 str(d / "destination.jpg")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a usable store file" in err[0]
    assert junk.read_bytes() == before  # nothing overwritten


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
