"""The publisher's content signature stored with a photo (sofa_store.db, photos.signature, schema 2):
written in the photo's own row, kept out of the fingerprint, and a schema-1 store migrated with its
photos kept and marked unsigned."""

from __future__ import annotations

import os
import sqlite3

import pytest

from simulations.store_synth import make_scene
from sofa_store import Store, StoreConfig
from sofa_store.db import SCHEMA_VERSION, SIGNATURE_BLOB_BYTES

CONFIG = StoreConfig(min_photos_to_build=3)


@pytest.fixture(scope="module")
def scene():
    return make_scene(n_photos=6, n_points=1500, max_features=600, seed=3)


def _fill(path: str, scene, signed: set[str], order: list[int]) -> str:
    """A store of the scene's photos in ``order``, those in ``signed`` with a (fixed) signature; its
    fingerprint after a rebuild."""
    s = Store(path, CONFIG)
    try:
        for i in order:
            pid = scene.ids[i]
            if pid in signed:
                s.db.stage_signatures({pid: bytes([i]) * SIGNATURE_BLOB_BYTES})
            try:
                s.add_photos([(pid, scene.features[i], None, {"n": i})])
            finally:
                s.db.clear_staged()
        s.rebuild()
        return s.fingerprint()
    finally:
        s.close()


def test_signatures_are_stored_and_left_out_of_the_fingerprint(tmp_path, scene) -> None:
    n = len(scene.ids)
    a = _fill(str(tmp_path / "a.db"), scene, set(scene.ids), list(range(n)))
    b = _fill(str(tmp_path / "b.db"), scene, set(), list(reversed(range(n))))
    assert a == b  # same photos, signed or not, any order: replicas agree
    s = Store(str(tmp_path / "a.db"), CONFIG)
    try:
        assert s.db.signatures() == {pid: bytes([i]) * SIGNATURE_BLOB_BYTES for i, pid in enumerate(scene.ids)}
        assert s.db.unsigned_photos() == 0 and s.db.check_blobs() == []
        with pytest.raises(ValueError, match="bytes"):
            s.db.stage_signatures({"x": b"short"})
    finally:
        s.close()


def test_a_schema_1_store_is_migrated_and_its_photos_stay_unsigned(tmp_path, scene) -> None:
    path = str(tmp_path / "old.db")
    before = _fill(path, scene, set(), list(range(4)))
    con = sqlite3.connect(path)  # turn it into what the code before the signature column wrote
    con.execute("ALTER TABLE photos DROP COLUMN signature")
    con.execute("UPDATE meta SET value='1' WHERE key='schema_version'")
    con.commit()
    con.close()
    s = Store(path, CONFIG)
    try:
        assert s.db.schema_version() == SCHEMA_VERSION == 2
        assert len(s) == 4 and s.fingerprint() == before
        assert s.db.signatures() == {} and s.db.unsigned_photos() == 4
        pid = scene.ids[4]
        s.db.stage_signatures({pid: b"\x07" * SIGNATURE_BLOB_BYTES})
        s.add_photos([(pid, scene.features[4], None, None)])
        s.db.clear_staged()
        assert s.db.signatures() == {pid: b"\x07" * SIGNATURE_BLOB_BYTES} and s.db.unsigned_photos() == 4
        assert s.db.check_blobs() == []
    finally:
        s.close()
    assert os.path.exists(path)
