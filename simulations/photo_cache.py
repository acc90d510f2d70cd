"""Crowd photos and their features cached on disk, and SOFA stores built from them.

Rendering a scene's crowd and extracting its SIFT take minutes; the evaluation, the baselines, the
Table 2 runner and the real-photo check all read them from here. Every cache key carries a hash of
the code that decides its content (world code for photos, FeatureConfig for features, store code
for a kept store), so a change of that code never reuses old files.
"""

from __future__ import annotations

import hashlib
import json
import time
import zlib
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

import sofa_store
from peer.config import FeatureConfig
from peer.features import extract_features
from peer.geometry.camera import Camera
from sofa_store import Features, Store, StoreConfig


def photo_id(scene: str, i: int) -> str:
    """Store id of crowd photo i of a scene."""
    return f"{scene}-{i:04d}"


def save_features(path: Path, f: Features) -> None:
    """Write Features to an .npz file (keypoints, descriptors, scales, angles, image size)."""
    np.savez(path, keypoints=f.keypoints, descriptors=f.descriptors, scales=f.scales, angles=f.angles,
             size=np.array([f.width, f.height]))


def load_features(path: Path) -> Features:
    """Features written by save_features."""
    with np.load(path) as z:
        w, h = (int(v) for v in z["size"])
        return Features(z["keypoints"], z["descriptors"], z["scales"], z["angles"], w, h)


def feature_tag(cfg) -> str:
    """Short hash of the feature settings: a change of FeatureConfig never reuses cached features."""
    return f"{zlib.crc32(repr(cfg).encode()) & 0xFFFF:04x}"


def world_code_tag() -> str:
    """Short hash of the world code (world, scenes, textures, renderer) for cache keys."""
    h = hashlib.sha1()
    here = Path(__file__).resolve().parent
    for f in ("world.py", "scenes.py", "textures.py", "render.py"):
        p = here / f
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()[:10]


def store_code_tag() -> str:
    """Short hash of the store code (sofa_store/*.py): a store built by other code is never reused."""
    h = hashlib.sha1()
    for p in sorted(Path(sofa_store.__file__).resolve().parent.glob("*.py")):
        h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()[:10]


class PhotoCache:
    """Crowd photos (JPEG as the world writes them) and their features, on disk per scene/seed."""

    def __init__(self, root: Path, world, scene: str, seed: int) -> None:
        # Keyed by the code that decides the photos (scene, textures, renderer, cameras): a change
        # of the world never reuses photos of an older one.
        self.dir = Path(root) / f"{scene}-s{seed}-{world_code_tag()}"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.world = world
        self.render_seconds = 0.0
        self.feature_seconds = 0.0

    def image(self, i: int) -> tuple[np.ndarray, Camera]:
        img_p, cam_p = self.dir / f"{i:04d}.png", self.dir / f"{i:04d}.json"
        if img_p.is_file() and cam_p.is_file():
            img = cv2.imread(str(img_p), cv2.IMREAD_COLOR)
            if img is not None:
                return img, Camera.from_json(json.loads(cam_p.read_text()))
        t0 = time.perf_counter()
        img, cam = self.world.photo(i)
        self.render_seconds += time.perf_counter() - t0
        cv2.imwrite(str(img_p), img)  # PNG: lossless copy of the world's (already JPEG'd) photo
        cam_p.write_text(json.dumps(cam.to_json()))
        return img, cam

    def features(self, i: int) -> Features:
        cfg = FeatureConfig()
        p = self.dir / f"{i:04d}.features-{feature_tag(cfg)}.npz"
        if p.is_file():
            return load_features(p)
        img, _ = self.image(i)
        t0 = time.perf_counter()
        f = extract_features(img, cfg)
        self.feature_seconds += time.perf_counter() - t0
        save_features(p, f)
        return f


def remove_store_files(db_path: Path) -> None:
    """Delete a SQLite store and its -wal / -shm files, so that the next Store there starts empty."""
    for suffix in ("", "-wal", "-shm"):
        Path(str(db_path) + suffix).unlink(missing_ok=True)


def build_store(cache: PhotoCache, scene: str, n: int, db_path: Path, progress=None) -> tuple[Store, float]:
    """A fresh SOFA store of the first n crowd photos; returns (store, build seconds)."""
    remove_store_files(db_path)
    feats, Ks = [], []
    for i in range(n):
        feats.append(cache.features(i))
        Ks.append(cache.image(i)[1].K)
        if progress and (i + 1) % 20 == 0:
            progress(f"{scene}: features {i + 1}/{n}")
    # Bulk build (the paper's offline dictionary): add every photo, then one rebuild; no
    # incremental dictionary/rank updates on the way.
    store = Store(str(db_path), config=replace(StoreConfig(), min_photos_to_build=n + 1))
    t0 = time.perf_counter()
    for i in range(n):
        store.add_photo(photo_id(scene, i), feats[i], K=Ks[i])
    store.rebuild()
    return store, time.perf_counter() - t0


def reused_store(scene_dir: Path, n: int) -> Store | None:
    """The store an earlier run left in scene_dir when it belongs to this world code and this store
    code and holds n photos, else None (the caller builds a fresh one)."""
    db, tag, stag = scene_dir / "store.sqlite", scene_dir / "world_tag.txt", scene_dir / "store_tag.txt"
    if not db.exists() or not tag.exists() or tag.read_text().strip() != world_code_tag():
        return None
    if not stag.exists() or stag.read_text().strip() != store_code_tag():
        return None  # built by other store code (or by a run that did not record it)
    store = Store(str(db))
    if len(store.photo_ids()) != n:
        store.close()
        return None
    return store
