"""Content checks before storing (check_features), one process per store file (the lock), and a
damaged store refused in one clear line."""

from __future__ import annotations

import sqlite3
import subprocess
import sys

import numpy as np
import pytest

from sofa_store import Store
from sofa_store.db import StoreLocked
from sofa_store.ingest import check_features

W, H = 640, 480
rng = np.random.default_rng(3)
KP = np.column_stack([rng.uniform(0, W, 100), rng.uniform(0, H, 100)]).astype(np.float32)
SC = rng.uniform(1, 20, 100).astype(np.float32)
DESC = rng.integers(0, 255, (100, 128), dtype=np.uint8)
K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def test_plausible_features_pass() -> None:
    check_features(KP, SC, DESC, K, W, H)
    check_features(KP, SC.astype(np.float16), DESC, None, W, H)


@pytest.mark.parametrize(
    "what, args, match",
    [
        ("keypoints at 3e38", (np.full_like(KP, 3e38), SC, DESC, K, W, H), "outside"),
        ("keypoint NaN", (np.where(np.arange(200).reshape(100, 2) == 7, np.nan, KP).astype(np.float32), SC, DESC, K,
                          W, H), "NaN"),
        ("zero scales", (KP, np.zeros_like(SC), DESC, K, W, H), "scales"),
        ("negative scale", (KP, -SC, DESC, K, W, H), "scales"),
        ("K of zeros", (KP, SC, DESC, np.zeros((3, 3)), W, H), "focal"),
        ("K of 1e300", (KP, SC, DESC, np.diag([1e300, 1e300, 1.0]), W, H), "focal"),
        ("principal point far off", (KP, SC, DESC, np.array([[500.0, 0, 5000], [0, 500, 240], [0, 0, 1]]), W, H),
         "principal"),
        ("1x1 image", (KP[:1] * 0, SC[:1], DESC[:1], None, 1, 1), "size"),
        ("all-zero descriptors", (KP, SC, np.zeros_like(DESC), K, W, H), "zero"),
        ("descriptors float", (KP, SC, DESC.astype(np.float32), K, W, H), "uint8"),
        ("no keypoints", (KP[:0], SC[:0], DESC[:0], K, W, H), "N >= 1"),
    ],
)
def test_implausible_features_refused(what: str, args: tuple, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        check_features(*args)


def test_second_process_on_a_store_gets_one_clear_error(tmp_path) -> None:
    db = tmp_path / "s.db"
    s = Store(db)
    try:
        code = f"from sofa_store import Store\nStore({str(db)!r})"
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        assert r.returncode != 0
        assert "StoreLocked" in r.stderr and "in use by another process" in r.stderr
        with pytest.raises(StoreLocked):  # also a second open in this process
            Store(db)
    finally:
        s.close()
    Store(db).close()  # released on close


def test_damaged_store_is_one_clear_error(tmp_path) -> None:
    db = tmp_path / "d.db"
    s = Store(db)
    s.add_photos([(f"p{i}", _feats(i), K, None) for i in range(3)])
    s.flush()
    s.close()
    conn = sqlite3.connect(db)
    row = conn.execute("SELECT key, value FROM state WHERE value IS NOT NULL LIMIT 1").fetchone()
    assert row is not None
    blob = bytearray(row[1])
    for i in range(40, min(len(blob), 400)):
        blob[i] ^= 0x5A
    conn.execute("UPDATE state SET value=? WHERE key=?", [bytes(blob), row[0]])
    conn.commit()
    assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"  # SQLite sees nothing wrong
    conn.close()
    with pytest.raises(ValueError, match="is damaged") as exc:
        Store(db)
    assert "move it aside" in str(exc.value)
    Store(tmp_path / "other.db").close()
    # the failed open released the lock: a fresh store at a new path and a retry behave the same
    with pytest.raises(ValueError, match="is damaged"):
        Store(db)


def _feats(i: int):
    from sofa_store.features import Features

    r = np.random.default_rng(i)
    kp = np.column_stack([r.uniform(0, W, 300), r.uniform(0, H, 300)]).astype(np.float32)
    return Features(kp, r.integers(0, 255, (300, 128), dtype=np.uint8), r.uniform(1, 9, 300).astype(np.float32),
                    r.uniform(0, 360, 300).astype(np.float32), W, H)
