"""SQLite persistence of the store (all SQL of sofa_store lives here), through sqlite-utils.

WAL journal; a schema version in table ``meta``; one transaction per ingest of a photo or of a
batch of photos (the photos, their word assignment and the updated SOFA state commit together or
not at all), so a killed
process leaves every photo whose ingest returned and nothing half-written. Arrays are stored as
BLOBs in ``.npy`` format (self-describing dtype and shape).

One process per store file: an exclusive ``flock`` on ``<file>.lock`` is taken on opening and held
until ``close`` (the kernel drops it when the process dies, SIGKILL included); a second process on
the same file gets ``StoreLocked`` (a ValueError) saying so.
"""

from __future__ import annotations

import fcntl
import io
import json
import os
import sqlite3
import threading
import urllib.parse
import zipfile
from collections.abc import Iterator
from typing import Any, overload

import numpy as np
import sqlite_utils

from sofa_store.npy_lock import NPY_LOCK

SCHEMA_VERSION = 2  # 2: photos.signature (the publisher's content signature; NULL = unsigned)
BLOB_CHUNK_BYTES = 8 << 20  # state blobs larger than this are written in chunks of it (incremental blob I/O)
SIGNATURE_BLOB_BYTES = 96  # a stored content signature: the publisher's Ed25519 public key (32) + signature (64)


def pack(a: np.ndarray | None) -> bytes | None:
    if a is None:
        return None
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
    return buf.getvalue()


@overload
def unpack(b: bytes) -> np.ndarray: ...
@overload
def unpack(b: None) -> None: ...
def unpack(b: bytes | None) -> np.ndarray | None:
    if b is None:
        return None
    with NPY_LOCK:  # see sofa_store.npy_lock
        return np.load(io.BytesIO(b), allow_pickle=False)


class StoreLocked(ValueError):
    """Another process has the store file open."""


def lock_store_file(path: str) -> int:
    """Take the exclusive lock of a store file (``<path>.lock``, created if absent); its fd.
    StoreLocked if another process holds it."""
    fd = os.open(path + ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise StoreLocked(f"the store {path} is in use by another process (it holds {path}.lock)") from None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


class StoreDB:
    """The store's SQLite file (or ``":memory:"``)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = str(path)
        self._lock_fd: int | None = None
        self._staged: dict[str, bytes] = {}  # photo id -> signature to write with its row (stage_signatures)
        memory = self.path == ":memory:"
        if not memory:
            d = os.path.dirname(os.path.abspath(self.path))
            if not os.path.isdir(d):
                raise FileNotFoundError(f"directory of the store does not exist: {d}")
            self._lock_fd = lock_store_file(self.path)
        try:
            # the store guards its connection with a lock (sofa_store.store), so threads may share it
            conn = sqlite3.connect(self.path, timeout=30.0, check_same_thread=False)
            self.db = sqlite_utils.Database(memory=True) if memory else sqlite_utils.Database(conn)
            if memory:
                conn.close()
            if not memory:
                self.db.enable_wal()
                self.db.execute("PRAGMA synchronous=NORMAL")
            self._create()
        except sqlite3.DatabaseError as exc:
            self._unlock()
            raise ValueError(f"not a usable store file: {self.path}: {exc}") from exc
        except BaseException:
            self._unlock()
            raise

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the fd releases the flock
            self._lock_fd = None

    # --- schema -------------------------------------------------------------------------------
    def _create(self) -> None:
        with self.db.atomic():
            self.db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
            row = self.db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            if row is None:
                self.db.execute("INSERT INTO meta (key, value) VALUES ('schema_version', ?)", [str(SCHEMA_VERSION)])
            elif int(row[0]) not in (1, SCHEMA_VERSION):
                raise ValueError(f"store schema version {row[0]} is not supported (this code: {SCHEMA_VERSION})")
            self.db.execute(
                """CREATE TABLE IF NOT EXISTS photos (
                    id TEXT PRIMARY KEY, seq INTEGER NOT NULL, n INTEGER NOT NULL,
                    width INTEGER NOT NULL, height INTEGER NOT NULL,
                    keypoints BLOB NOT NULL, descriptors BLOB NOT NULL, scales BLOB NOT NULL,
                    angles BLOB NOT NULL, K BLOB, meta TEXT, digest TEXT NOT NULL, signature BLOB)"""
            )
            if row is not None and int(row[0]) == 1:  # additive migration: the photos stored so far stay, unsigned
                cols = {r[1] for r in self.db.execute("PRAGMA table_info(photos)").fetchall()}
                if "signature" not in cols:
                    self.db.execute("ALTER TABLE photos ADD COLUMN signature BLOB")
                self.db.execute("UPDATE meta SET value=? WHERE key='schema_version'", [str(SCHEMA_VERSION)])
            self.db.execute(
                """CREATE TABLE IF NOT EXISTS photo_words (
                    id TEXT PRIMARY KEY REFERENCES photos(id), gen INTEGER NOT NULL,
                    leaf BLOB NOT NULL, dist BLOB NOT NULL, ok BLOB NOT NULL)"""
            )
            self.db.execute("CREATE TABLE IF NOT EXISTS state (key TEXT PRIMARY KEY, value BLOB)")

    def schema_version(self) -> int:
        return int(self.db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0])

    # --- reads --------------------------------------------------------------------------------
    def digest(self, photo_id: str) -> str | None:
        row = self.db.execute("SELECT digest FROM photos WHERE id=?", [photo_id]).fetchone()
        return None if row is None else row[0]

    def count_photos(self) -> int:
        return int(self.db.execute("SELECT count(*) FROM photos").fetchone()[0])

    def photos(self, descriptors: bool = True) -> Iterator[dict[str, Any]]:
        """All photos in ingest order, arrays unpacked (``descriptors`` False: without the
        descriptors, read later through a DescriptorReader; "descriptors" is then None)."""
        cur = self.db.execute(
            "SELECT id, seq, width, height, keypoints, "
            + ("descriptors" if descriptors else "NULL")
            + ", scales, angles, K, meta, digest FROM photos ORDER BY seq"
        )
        for r in cur:
            yield {
                "id": r[0],
                "seq": r[1],
                "width": r[2],
                "height": r[3],
                "keypoints": unpack(r[4]),
                "descriptors": unpack(r[5]),
                "scales": unpack(r[6]),
                "angles": unpack(r[7]),
                "K": unpack(r[8]),
                "meta": json.loads(r[9]) if r[9] else None,
                "digest": r[10],
            }

    def signatures(self) -> dict[str, bytes]:
        """photo id -> its publisher's content signature (SIGNATURE_BLOB_BYTES) for the signed photos."""
        cur = self.db.execute("SELECT id, signature FROM photos WHERE signature IS NOT NULL")
        return {r[0]: bytes(r[1]) for r in cur}

    def unsigned_photos(self) -> int:
        """Photos stored without a content signature (stored before schema 2, or sent unsigned)."""
        return int(self.db.execute("SELECT count(*) FROM photos WHERE signature IS NULL").fetchone()[0])

    def words(self) -> dict[str, tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        """photo id -> (dictionary generation, leaf (N,), dist (N,), ok (N,))."""
        cur = self.db.execute("SELECT id, gen, leaf, dist, ok FROM photo_words")
        return {r[0]: (int(r[1]), unpack(r[2]), unpack(r[3]), unpack(r[4])) for r in cur}

    def get_state(self, key: str) -> bytes | None:
        row = self.db.execute("SELECT value FROM state WHERE key=?", [key]).fetchone()
        return None if row is None else row[0]

    def next_seq(self) -> int:
        row = self.db.execute("SELECT max(seq) FROM photos").fetchone()
        return 0 if row[0] is None else int(row[0]) + 1

    # --- writes (each call one transaction) ---------------------------------------------------
    def stage_signatures(self, signatures: dict[str, bytes]) -> None:
        """Content signatures (photo id -> SIGNATURE_BLOB_BYTES) written with those photos' rows
        by the next ``ingest_many`` (same transaction: a photo is never stored half-signed); the
        caller stages them just before storing and calls ``clear_staged`` after."""
        for pid, b in signatures.items():
            if len(b) != SIGNATURE_BLOB_BYTES:
                raise ValueError(f"signature of {pid} is {len(b)} bytes, not {SIGNATURE_BLOB_BYTES}")
        self._staged.update(signatures)

    def clear_staged(self) -> None:
        self._staged.clear()

    def ingest(
        self,
        photo: dict[str, Any],
        words: dict[str, tuple[int, np.ndarray, np.ndarray, np.ndarray]],
        state: dict[str, bytes | bytearray | None],
    ) -> None:
        """Insert one photo, (re)write word rows of the given photos and state keys atomically."""
        self.ingest_many([photo], words, state)

    def ingest_many(
        self,
        photos: list[dict[str, Any]],
        words: dict[str, tuple[int, np.ndarray, np.ndarray, np.ndarray]],
        state: dict[str, bytes | bytearray | None],
    ) -> None:
        """Insert several photos, (re)write word rows and state keys, all in ONE transaction."""
        with self.db.atomic():
            for photo in photos:
                self.db.execute(
                    "INSERT INTO photos (id, seq, n, width, height, keypoints, descriptors, scales, angles, K, "
                    "meta, digest, signature) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?)",
                    [
                        photo["id"],
                        photo["seq"],
                        len(photo["keypoints"]),
                        photo["width"],
                        photo["height"],
                        pack(photo["keypoints"]),
                        pack(photo["descriptors"]),
                        pack(photo["scales"]),
                        pack(photo["angles"]),
                        pack(photo["K"]),
                        None if photo["meta"] is None else json.dumps(photo["meta"], sort_keys=True),
                        photo["digest"],
                        photo.get("signature", self._staged.get(photo["id"])),
                    ],
                )
            self._write_words(words)
            self._write_state(state)

    def replace_derived(
        self, words: dict[str, tuple[int, np.ndarray, np.ndarray, np.ndarray]],
        state: dict[str, bytes | bytearray | None],
    ) -> None:
        """Rewrite all word rows and state (after a rebuild) in one transaction."""
        with self.db.atomic():
            self.db.execute("DELETE FROM photo_words")
            self._write_words(words)
            self._write_state(state)

    def update(
        self, words: dict[str, tuple[int, np.ndarray, np.ndarray, np.ndarray]],
        state: dict[str, bytes | bytearray | None],
    ) -> None:
        with self.db.atomic():
            self._write_words(words)
            self._write_state(state)

    def _write_words(self, words: dict[str, tuple[int, np.ndarray, np.ndarray, np.ndarray]]) -> None:
        for pid, (gen, leaf, dist, ok) in words.items():
            self.db.execute(
                "INSERT OR REPLACE INTO photo_words (id, gen, leaf, dist, ok) VALUES (?,?,?,?,?)",
                [pid, int(gen), pack(leaf), pack(dist), pack(ok)],
            )

    def _write_state(self, state: dict[str, bytes | bytearray | None]) -> None:
        for k, v in state.items():
            if v is None:
                self.db.execute("DELETE FROM state WHERE key=?", [k])
            elif len(v) <= BLOB_CHUNK_BYTES:
                self.db.execute("INSERT OR REPLACE INTO state (key, value) VALUES (?, ?)", [k, v])
            else:
                # binding a blob makes SQLite copy it whole (the tree: ~470 MB at 2,000 photos, on top
                # of the tree and its bytes): reserve the row, then write it through incremental blob I/O
                self.db.execute("INSERT OR REPLACE INTO state (key, value) VALUES (?, zeroblob(?))", [k, len(v)])
                rowid = self.db.execute("SELECT rowid FROM state WHERE key=?", [k]).fetchone()[0]
                mv = memoryview(v)
                with self.db.conn.blobopen("state", "value", rowid) as blob:
                    for i in range(0, len(v), BLOB_CHUNK_BYTES):
                        blob.write(mv[i : i + BLOB_CHUNK_BYTES])

    # --- maintenance --------------------------------------------------------------------------
    def integrity_check(self) -> str:
        return str(self.db.execute("PRAGMA integrity_check").fetchone()[0])

    def check_blobs(self) -> list[str]:
        """Decode every BLOB of the file (what ``integrity_check`` cannot see: SQLite pages may be
        fine and a blob's bytes not): each photo's arrays (.npy, shapes (n, 2), (n, 128), (n,),
        (n,), K (3, 3)), its meta JSON and digest, each word row (.npy, (n,) each) and each state
        blob (.npz). Returns one line per problem, [] when every blob decodes."""
        problems: list[str] = []
        want = {"keypoints": (2,), "descriptors": (128,), "scales": (), "angles": ()}
        cur = self.db.execute(
            "SELECT id, n, keypoints, descriptors, scales, angles, K, meta, digest, signature FROM photos")
        for pid, n, *blobs, K, meta, digest, sig in cur:
            if sig is not None and len(sig) != SIGNATURE_BLOB_BYTES:
                problems.append(f"photo {pid}: signature is {len(sig)} bytes, not {SIGNATURE_BLOB_BYTES}")
            for (col, tail), b in zip(want.items(), blobs, strict=True):
                try:
                    a = unpack(b)
                    if a is None or a.shape != (n, *tail):
                        problems.append(f"photo {pid}: {col} has shape {None if a is None else a.shape}")
                except (ValueError, OSError, EOFError) as exc:
                    problems.append(f"photo {pid}: {col} does not decode: {exc}")
            try:
                k = unpack(K)
                if k is not None and k.shape != (3, 3):
                    problems.append(f"photo {pid}: K has shape {k.shape}")
                if meta:
                    json.loads(meta)
            except (ValueError, OSError, EOFError) as exc:
                problems.append(f"photo {pid}: K or meta does not decode: {exc}")
            if not digest:
                problems.append(f"photo {pid}: no digest")
        for pid, *blobs in self.db.execute("SELECT id, leaf, dist, ok FROM photo_words"):
            try:
                shapes = {getattr(unpack(b), "shape", None) for b in blobs}
                if len(shapes) != 1:
                    problems.append(f"word row {pid}: arrays of shapes {sorted(map(str, shapes))}")
            except (ValueError, OSError, EOFError, AttributeError) as exc:
                problems.append(f"word row {pid}: does not decode: {exc}")
        for key, b in self.db.execute("SELECT key, value FROM state"):
            try:
                with NPY_LOCK, np.load(io.BytesIO(b), allow_pickle=False) as z:  # see sofa_store.npy_lock
                    for name in z.files:
                        z[name]
            except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
                problems.append(f"state {key}: does not decode: {exc}")
        return problems

    def close(self) -> None:
        self.db.close()
        self._unlock()


class DescriptorReader:
    """Reads stored photos' descriptors from a store file on its own read-only connection (WAL:
    it sees every committed photo and never blocks the writer). Thread-safe (one lock); used by
    readers without the store's lock (sofa_store.ondemand)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._lock = threading.Lock()
        uri = "file:" + urllib.parse.quote(os.path.abspath(path)) + "?mode=ro"  # (a '?' or '#' in a name)
        self._conn: sqlite3.Connection | None = sqlite3.connect(uri, uri=True, timeout=30.0, check_same_thread=False)

    def descriptors(self, photo_id: str) -> np.ndarray:
        """(N, 128) uint8 descriptors of a stored photo; KeyError if it is not stored, ValueError
        once the store is closed."""
        with self._lock:
            if self._conn is None:
                raise ValueError(f"the store {self.path} is closed: its photos' descriptors are no longer readable")
            row = self._conn.execute("SELECT descriptors FROM photos WHERE id=?", [photo_id]).fetchone()
        if row is None:
            raise KeyError(f"no photo {photo_id!r} in the store file {self.path}")
        return unpack(row[0])

    def close(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
