"""Synthetic store inputs with ground truth, no rendering: random 3D points on a facade seen by a
crowd of cameras; each visible point gives a keypoint (projection + pixel noise) and a noisy
copy of the point's own RootSIFT-like descriptor; distractor features carry random descriptors.

Used by the store's tests and benchmarks (the world helper's rendered scenes replace it where
real images are needed).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from peer.geometry.camera import Camera
from sofa_store.features import Features


@dataclass(frozen=True)
class SynthScene:
    points: np.ndarray  # (P, 3) world points
    cameras: list[Camera]  # crowd cameras, photo i = cameras[i]
    features: list[Features]  # per photo
    point_of: list[np.ndarray]  # per photo (N,) index of the 3D point of each feature, -1 = distractor
    ids: list[str]  # photo ids


def _look_at(center: np.ndarray, target: np.ndarray) -> np.ndarray:
    z = target - center
    z = z / np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)  # world y points down, like image y
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def _unit_uint8(v: np.ndarray) -> np.ndarray:
    v = np.maximum(v, 0.0)
    v = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    return np.clip(np.rint(v * 510.0), 0, 255).astype(np.uint8)


def make_scene(
    n_photos: int = 20,
    n_points: int = 3000,
    width: int = 1280,
    height: int = 720,
    distractors: float = 0.3,
    desc_noise: float = 0.06,
    px_noise: float = 0.5,
    max_features: int | None = None,
    facade: float = 40.0,
    seed: int = 0,
) -> SynthScene:
    """A facade ``facade`` wide x 12 high (z in [-1, 1] relief) at z ~ 20, seen from a crowd on
    the line z = 0 (5 from the facade's ends), each camera turned by up to ~20 degrees sideways.

    desc_noise: per-observation descriptor noise relative to the unit descriptor (0.06 gives
    same-point distances ~0.1-0.3). distractors: extra random features as a share of visible ones.
    """
    points, photos = iter_scene(n_photos, n_points, width, height, distractors, desc_noise, px_noise,
                                max_features, facade, seed)
    cams, feats, pof, ids = [], [], [], []
    for pid, cam, f, point in photos:
        ids.append(pid)
        cams.append(cam)
        feats.append(f)
        pof.append(point)
    return SynthScene(points, cams, feats, pof, ids)


def iter_scene(
    n_photos: int = 20,
    n_points: int = 3000,
    width: int = 1280,
    height: int = 720,
    distractors: float = 0.3,
    desc_noise: float = 0.06,
    px_noise: float = 0.5,
    max_features: int | None = None,
    facade: float = 40.0,
    seed: int = 0,
) -> tuple[np.ndarray, Iterator[tuple[str, Camera, Features, np.ndarray]]]:
    """``make_scene`` one photo at a time (the same photos): (points (P, 3), an iterator of
    (photo id, camera, features, point index of each feature (N,), -1 = distractor)). For stores
    larger than memory should hold as inputs (2,000 photos x 2,000 features: ~0.6 GB)."""
    rng = np.random.default_rng(seed)
    strength = rng.uniform(0, 1, n_points)
    pts = np.c_[
        rng.uniform(-facade / 2, facade / 2, n_points), rng.uniform(-6, 6, n_points), 20 + rng.uniform(-1, 1, n_points)
    ]
    # descriptors: sparse-ish positive vectors, like RootSIFT (a few strong bins)
    base = rng.standard_normal((n_points, 128)) ** 2
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    return pts, _photos(rng, pts, base, strength, n_photos, width, height, distractors, desc_noise, px_noise,
                        max_features, facade)


def _photos(
    rng: np.random.Generator,
    pts: np.ndarray,
    base: np.ndarray,
    strength: np.ndarray,
    n_photos: int,
    width: int,
    height: int,
    distractors: float,
    desc_noise: float,
    px_noise: float,
    max_features: int | None,
    facade: float,
) -> Iterator[tuple[str, Camera, Features, np.ndarray]]:
    f = 0.9 * width
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    for i in range(n_photos):
        c = np.array([rng.uniform(-facade / 2 + 5, facade / 2 - 5), rng.uniform(-0.5, 0.5), rng.uniform(-1, 1)])
        tgt = c * [1, 0, 0] + np.array([rng.uniform(-8, 8), rng.uniform(-2, 2), 20.0])
        R = _look_at(c, tgt)
        cam = Camera(K, R, -R @ c, width, height)
        px, depth = cam.project(pts)
        vis = (depth > 0) & (px[:, 0] >= 0) & (px[:, 0] < width) & (px[:, 1] >= 0) & (px[:, 1] < height)
        idx = np.flatnonzero(vis)
        nd = int(distractors * len(idx))
        # like SIFT responses: each point has a strength (jittered per photo); a photo keeps its
        # strongest max_features, so overlapping photos keep mostly the same points
        score = np.r_[strength[idx] + rng.normal(0, 0.1, len(idx)), rng.uniform(0, 1, nd)]
        keep = np.argsort(-score, kind="stable")
        if max_features is not None:
            keep = keep[:max_features]
        real = np.sort(keep[keep < len(idx)])
        n_fake = int((keep >= len(idx)).sum())
        idx = idx[real]
        kp = px[idx] + rng.normal(0, px_noise, (len(idx), 2))
        d = base[idx] + rng.normal(0, desc_noise / np.sqrt(128) * 3, (len(idx), 128))
        kp_d = np.c_[rng.uniform(0, width, n_fake), rng.uniform(0, height, n_fake)]
        d_d = rng.standard_normal((n_fake, 128)) ** 2  # sparse positive, like the points' own
        kp = np.clip(np.r_[kp, kp_d], 0, [width - 1, height - 1]).astype(np.float32)
        desc = _unit_uint8(np.r_[d, d_d])
        point = np.r_[idx, np.full(n_fake, -1)].astype(np.int64)
        order = rng.permutation(len(kp))
        n = len(order)
        feat = Features(kp[order], desc[order], np.full(n, 4.0, np.float32), np.zeros(n, np.float32), width, height)
        yield f"p{i:04d}", cam, feat, point[order]
