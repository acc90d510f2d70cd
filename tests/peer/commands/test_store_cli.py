"""`havealook store build` / `store info` on real photo files."""

from __future__ import annotations

import json
import os
import pty
import re
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path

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
    assert "features 4/4 photos done" in cap.err  # progress on stderr (status lines: not a terminal)
    assert main(["store", "info", "--db", str(db), "--json"]) == 0
    info = _last_json(capsys.readouterr().out)
    assert info["photos"] == 4 and info["multi_view_words"] == fig["multi_view_words"]
    assert info["integrity"] == "ok"
    # ids are file stems made key-safe; building again adds nothing
    assert (
        main(["store", "build", str(photos), "--db", str(db), "--json", "--max-features", "800", "--no-progress"]) == 0
    )
    cap = capsys.readouterr()
    again = _last_json(cap.out)
    assert again["added"] == 0 and again["photos"] == 4


def test_rebuild_skips_stored_photos_before_extracting(tmp_path, capsys):
    photos = tmp_path / "photos"
    _scene_images(photos, n=3)
    db = tmp_path / "s.db"
    assert main(["store", "build", str(photos), "--db", str(db), "--json", "--max-features", "500"]) == 0
    first = _last_json(capsys.readouterr().out)
    assert first["added"] == 3 and first["already_stored"] == 0
    _scene_images(photos, n=4)  # one more file; the first three are rewritten byte for byte
    assert main(["store", "build", str(photos), "--db", str(db), "--json", "--max-features", "500"]) == 0
    cap = capsys.readouterr()
    fig = _last_json(cap.out)
    assert fig["added"] == 1 and fig["already_stored"] == 3 and fig["photos"] == 4
    assert "3 of 4 photos already stored" in cap.err
    assert "features 1/1 photos done" in cap.err  # only the new file was extracted
    assert main(["store", "build", str(photos), "--db", str(db), "--json"]) == 0  # other --max-features too
    cap = capsys.readouterr()
    fig = _last_json(cap.out)
    assert fig["added"] == 0 and fig["already_stored"] == 4 and fig["skipped"] == []
    assert "features" not in cap.err  # nothing extracted at all
    assert "4 photos (0 added, 4 already stored, 0 skipped)" in cap.out


def test_a_changed_file_under_a_stored_id_is_skipped_with_a_warning(tmp_path, capsys):
    photos = tmp_path / "photos"
    _scene_images(photos, n=3)
    db = tmp_path / "s.db"
    assert main(["store", "build", str(photos), "--db", str(db), "--no-progress", "--max-features", "500"]) == 0
    capsys.readouterr()
    img = cv2.imread(str(photos / "view 0.jpg"))
    cv2.imwrite(str(photos / "view 0.jpg"), cv2.flip(img, 1))
    assert main(["store", "build", str(photos), "--db", str(db), "--json", "--no-progress"]) == 0
    cap = capsys.readouterr()
    fig = _last_json(cap.out)
    assert fig["added"] == 0 and fig["already_stored"] == 2 and [s["file"] for s in fig["skipped"]] == ["view 0.jpg"]
    assert re.search(r"^\S+ \S+ WARNING havealook.cli.store: skipped view 0.jpg: photo id 'view_0' is already "
                     r"stored from another file$", cap.err, re.M)
    assert main(["store", "build", str(photos), "--db", str(db), "--strict", "--no-progress"]) == 1
    assert "view 0.jpg" in capsys.readouterr().err


def test_build_skips_bad_files_with_a_warning_or_stops_with_strict(tmp_path, capsys):
    photos = tmp_path / "photos"
    _scene_images(photos, n=2)
    (photos / "broken.jpg").write_bytes(b"\xff\xd8 not a jpeg")
    cv2.imwrite(str(photos / "flat.png"), np.full((200, 300, 3), 90, np.uint8))  # no features
    db = tmp_path / "s.db"
    assert main(["store", "build", str(photos), "--db", str(db), "--strict", "--no-progress"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.jpg" in err[0] and "cannot decode" in err[0] and "--strict" in err[0]
    assert not db.exists() or main(["store", "info", "--db", str(db), "--json"]) == 0 and \
        _last_json(capsys.readouterr().out)["photos"] == 0  # --strict stored nothing
    assert main(["store", "build", str(photos), "--db", str(db), "--json", "--max-features", "500"]) == 0
    cap = capsys.readouterr()
    fig = _last_json(cap.out)
    assert fig["photos"] == 2 and fig["added"] == 2
    assert sorted(s["file"] for s in fig["skipped"]) == ["broken.jpg", "flat.png"]
    warnings = [ln for ln in cap.err.splitlines() if " WARNING " in ln]
    assert len(warnings) == 2 and all(re.match(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d WARNING ", w) for w in warnings)
    assert any("skipped broken.jpg: cannot decode" in w for w in warnings)
    assert any("skipped flat.png: no features found" in w for w in warnings)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["store", "build", str(empty), "--db", str(db)]) == 1
    assert "no images" in capsys.readouterr().err
    assert main(["store", "info", "--db", str(tmp_path / "missing.db")]) == 1
    assert "not found" in capsys.readouterr().err
    only_bad = tmp_path / "only_bad"
    only_bad.mkdir()
    (only_bad / "x.jpg").write_text("hello")
    assert main(["store", "build", str(only_bad), "--db", str(tmp_path / "o.db")]) == 1
    assert "no usable photos" in capsys.readouterr().err


def _visible_lines(raw: str) -> list[str]:
    """What a terminal shows of output with carriage returns: each \\r goes back to column 0 and
    overwrites (ANSI escapes dropped)."""
    raw = re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", raw.replace("\r\n", "\n"))
    shown = []
    for line in raw.split("\n"):
        cells: list[str] = []
        for seg in line.split("\r"):
            cells[: len(seg)] = list(seg)
        shown.append("".join(cells).rstrip())
    return shown


def test_progress_bar_on_a_terminal_keeps_warnings_on_their_own_line(tmp_path):
    photos = tmp_path / "photos"
    _scene_images(photos, n=3)
    (photos / "view 1b.jpg").write_bytes(b"\xff\xd8 truncated")
    master, slave = pty.openpty()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3]), "COLUMNS": "100"}
    proc = subprocess.Popen([sys.executable, "-m", "peer.cli", "store", "build", str(photos), "--db",
                             str(tmp_path / "s.db"), "--max-features", "300"],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave, env=env)
    os.close(slave)
    chunks = []
    end = time.monotonic() + 120
    while time.monotonic() < end:
        ready, _, _ = select.select([master], [], [], 0.5)
        if ready:
            try:
                data = os.read(master, 4096)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    out, _ = proc.communicate(timeout=60)
    os.close(master)
    assert proc.returncode == 0
    shown = _visible_lines(b"".join(chunks).decode(errors="replace"))
    assert any(re.match(r"features: +\d+%\|", ln) for ln in shown), shown  # tqdm's bar
    warn = [ln for ln in shown if "WARNING" in ln]
    assert len(warn) == 1
    assert re.match(r"^\d{4}-\d\d-\d\d \S+ WARNING havealook.cli.store: skipped view 1b.jpg", warn[0])
    assert "3 added" in out.decode()


def test_log_json_status_lines(tmp_path):
    photos = tmp_path / "photos"
    _scene_images(photos, n=2)
    (photos / "zz.jpg").write_text("not an image")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    r = subprocess.run([sys.executable, "-m", "peer.cli", "store", "build", str(photos), "--db", str(tmp_path / "s.db"),
                        "--max-features", "300", "--log-json", "--json"], capture_output=True, text=True, timeout=120,
                       env=env)
    assert r.returncode == 0, r.stderr
    recs = [json.loads(ln) for ln in r.stderr.strip().splitlines()]  # every stderr line is one JSON record
    assert {"WARNING", "INFO"} <= {x["level"] for x in recs}
    assert any(x["level"] == "WARNING" and "skipped zz.jpg" in x["msg"] for x in recs)
    assert json.loads(r.stdout.strip().splitlines()[-1])["added"] == 2
    q = subprocess.run([sys.executable, "-m", "peer.cli", "-q", "store", "build", str(photos), "--db",
                        str(tmp_path / "s.db")], capture_output=True, text=True, timeout=120, env=env)
    assert q.returncode == 0 and q.stderr == ""  # -q: errors only (the skipped file is a warning)
    assert "2 already stored" in q.stdout


def test_suffixes_match_peer_features():
    from peer.commands.store import IMAGE_SUFFIXES
    from peer.features import IMAGE_SUFFIXES as FEATURE_SUFFIXES

    assert IMAGE_SUFFIXES == FEATURE_SUFFIXES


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
