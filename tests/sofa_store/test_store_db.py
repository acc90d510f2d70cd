"""SQLite persistence: WAL, schema version, clear errors for foreign files, and crash safety
(a process killed with SIGKILL in the middle of ingesting)."""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from simulations.store_synth import make_scene
from sofa_store import Store, StoreConfig
from sofa_store.db import SCHEMA_VERSION

ROOT = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent(
    """
    import sys
    from simulations.store_synth import make_scene
    from sofa_store import Store, StoreConfig
    sc = make_scene(n_photos=16, n_points=2500, max_features=1500, seed=5)
    s = Store(sys.argv[1], StoreConfig(min_photos_to_build=3))
    print("ready", flush=True)
    for pid, f in zip(sc.ids, sc.features):
        s.add_photo(pid, f, meta={"n": len(f)})
        print(pid, flush=True)
    print("end", flush=True)
    """
)


def _ingest_and_kill(db: Path, kill_after: int) -> list[str]:
    """Run the child, SIGKILL it right after its kill_after-th ingest returned; returned ids."""
    env = {"PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    p = subprocess.Popen([sys.executable, "-c", CHILD, str(db)], stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    done: list[str] = []
    try:
        assert p.stdout.readline().strip() == "ready"
        while len(done) < kill_after:
            line = p.stdout.readline().strip()
            assert line and line != "end", "child ended before the kill point"
            done.append(line)
        time.sleep(0.02)  # well inside the next ingest (features, quantisation, F checks, SQL)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == -signal.SIGKILL
    return done


@pytest.mark.slow
@pytest.mark.parametrize("kill_after", [2, 7])
def test_sigkill_mid_ingest_leaves_a_sound_store(tmp_path, kill_after):
    db = tmp_path / "crash.db"
    done = _ingest_and_kill(db, kill_after)
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    s = Store(db, StoreConfig(min_photos_to_build=3))
    assert s.integrity_check() == "ok"
    ids = s.photo_ids()
    assert set(done) <= set(ids)  # every photo whose ingest returned
    # photos after the last one reported were either committed whole or not at all
    sc = make_scene(n_photos=16, n_points=2500, max_features=1500, seed=5)
    assert ids == sc.ids[: len(ids)]
    for i, pid in enumerate(ids):
        f = s.features(pid)
        np.testing.assert_array_equal(f.keypoints, sc.features[i].keypoints)
        np.testing.assert_array_equal(f.descriptors, sc.features[i].descriptors)
        assert s.photo_meta(pid) == {"n": len(f)}
        assert len(s.words_of(pid)) == len(f)
    if len(ids) >= 3:  # dictionary built: the store carries on
        assert s.stats()["multi_view_words"] > 0
        nxt = len(ids)
        assert s.add_photo(sc.ids[nxt], sc.features[nxt]) is True
        assert (s.words_of(sc.ids[nxt]) >= 0).sum() > 0
    s.close()


def test_wal_and_schema_version(tmp_path):
    db = tmp_path / "s.db"
    Store(db).close()
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert con.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0] == str(SCHEMA_VERSION)
    con.execute("UPDATE meta SET value='999' WHERE key='schema_version'")
    con.commit()
    con.close()
    with pytest.raises(ValueError, match="schema version"):
        Store(db)


def test_foreign_files_give_clear_errors(tmp_path):
    junk = tmp_path / "junk.db"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ValueError, match="not a usable store"):
        Store(junk)
    with pytest.raises(FileNotFoundError):
        Store(tmp_path / "no" / "such" / "dir.db")


def test_sofa_state_replayed_after_unflushed_ingests(tmp_path):
    """The SOFA state is written every few ingests; photos after it are replayed on reopen and
    give the same words and ranks as the live store had."""
    sc = make_scene(n_photos=10, n_points=1500, seed=8)
    db = tmp_path / "s.db"
    cfg = StoreConfig(min_photos_to_build=4, auto_rebuild=False, sofa_persist_every=100)
    s = Store(db, cfg)
    for pid, f in zip(sc.ids, sc.features, strict=True):
        s.add_photo(pid, f)
    live_words = {p: s.words_of(p) for p in s.photo_ids()}
    live_ranks = s.ranks()
    s.db.close()  # simulate a crash: no flush of the SOFA state
    s2 = Store(db, cfg)
    for p, w in live_words.items():
        np.testing.assert_array_equal(s2.words_of(p), w)
    for a, b in zip(s2.ranks(), live_ranks, strict=True):
        np.testing.assert_allclose(a, b)
    s2.close()


def test_meta_must_be_json(tmp_path):
    sc = make_scene(n_photos=1, n_points=300, seed=1)
    s = Store(tmp_path / "m.db")
    with pytest.raises(ValueError, match="JSON"):
        s.add_photo("a", sc.features[0], meta={"x": object()})
    assert s.photo_ids() == []
    s.close()


def test_large_state_blobs_are_written_in_chunks(tmp_path, monkeypatch):
    """A state blob above BLOB_CHUNK_BYTES (the tree) goes through incremental blob I/O: the same
    bytes come back, from the file after reopening too, and a smaller one replaces it."""
    from sofa_store import db as dbmod

    monkeypatch.setattr(dbmod, "BLOB_CHUNK_BYTES", 1000)
    big = np.random.default_rng(3).integers(0, 256, 12_345, dtype=np.uint8).tobytes()
    d = dbmod.StoreDB(tmp_path / "big.db")
    d.update({}, {"tree": big, "sofa": b"s" * 10})
    assert d.get_state("tree") == big and d.get_state("sofa") == b"s" * 10
    d.close()
    d = dbmod.StoreDB(tmp_path / "big.db")
    assert d.get_state("tree") == big
    d.update({}, {"tree": big[:500]})
    assert d.get_state("tree") == big[:500]
    d.close()
