"""Live tracker (paper 3.4): frames per second at 1280x720 on one core, and overlay drift over a sweep.

Ground truth: a camera that only rotates inside a panorama. The panorama is an equirectangular
texture made of real photos (../shared/data/herz-jesus-p25 tiled 3x2, about 0.05 deg per pixel,
230 x 100 degrees) or, without the data, a synthetic texture; a frame of a virtual 1280x720 camera
with exact K and rotation R is rendered by cv2.remap, with sensor noise. Frames i, j are then
related exactly by K R_j R_i^T K^-1.

Figures printed:
- fps of FrameTracker.update on 1280x720 frames with cv2.setNumThreads(1) and the process pinned
  to one CPU, against two baselines run in the same process: the same KLT tracker at full
  resolution (work_width=1280) and ORB + RANSAC frame to frame at full resolution (1000 features).
- drift over a 60-degree pan (with small human-like tilt/roll wobble) at 1, 0.5 and 4 degrees per
  frame in the panorama, and at 2 degrees per frame in the synthetic world urban1 (Bob's
  RotatingCamera; the reference is a capture with another exposure than the preview): the pixel
  error of tracked points against their true positions, at the end and the
  maximum over the sweep, for (a) the target point that starts 60 degrees to the side (outside the
  reference view) and ends at the centre, (b) the reference centre, (c) the mean over a grid of the
  current frame; without K (free homography, then the rotation model once the focal length is
  self-calibrated and consistent) and with the true K (rotation model).

Run: .venv/bin/python -m simulations.bench bench_tracker   (about two minutes)
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from peer.config import TrackerConfig
from peer.geometry.homography import find_homography, normalize_homography, transform_points
from peer.geometry.rotation import axis_angle_matrix, pan_tilt_rotation
from peer.live.tracker import FrameTracker
from simulations.rotating import RotatingCamera, yaw_pitch
from simulations.world import make_world

DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "herz-jesus-p25" / "images"
W, H = 1280, 720
F = 1100.0  # focal length px: horizontal field of view 60.4 deg, vertical 36.2 deg
K = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])


def synthetic_texture(width: int, height: int, seed: int = 0) -> np.ndarray:
    """Colour texture (height, width, 3) uint8 of random rectangles and disks at several scales."""
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(60, 200, (height // 64 + 1, width // 64 + 1, 3), dtype=np.uint8),
                     (width, height), interpolation=cv2.INTER_CUBIC)
    for size in (160, 60, 20):
        n = int(width * height / size**2 * 0.6)
        for _ in range(n):
            x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
            col = tuple(int(v) for v in rng.integers(0, 256, 3))
            s = int(rng.integers(size // 3, size))
            if rng.random() < 0.5:
                cv2.rectangle(img, (x, y), (x + s, y + int(rng.integers(size // 3, size))), col, -1)
            else:
                cv2.circle(img, (x, y), s // 2, col, -1, cv2.LINE_AA)
    return cv2.GaussianBlur(img, (3, 3), 0.8)


class Panorama:
    """Equirectangular texture around a fixed camera centre; render(R) gives the exact view."""

    def __init__(self, seed: int = 0, deg_per_px: float = 0.05, use_photos: bool = True) -> None:
        tiles = sorted(DATA.glob("*.jpg"))[:6] if use_photos else []
        if len(tiles) == 6:
            imgs = [cv2.imread(str(p), cv2.IMREAD_COLOR) for p in tiles]
            h, w = imgs[0].shape[:2]
            imgs = [cv2.resize(im, (w, h)) for im in imgs]
            rows = [np.hstack(imgs[0:3]), np.hstack(imgs[3:6])]
            self.texture = np.vstack(rows)
            self.source = "herz-jesus-p25 photos 0000-0005 tiled 3x2"
        else:
            self.texture = synthetic_texture(4608, 2048, seed)
            self.source = f"synthetic texture (seed {seed})"
        self.dpp = np.radians(deg_per_px)
        th, tw = self.texture.shape[:2]
        self.lon0 = -tw / 2 * self.dpp  # longitude of column 0 (left edge), radians
        self.lat0 = th / 2 * self.dpp  # latitude of row 0 (top edge), radians
        xs, ys = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        self._rays = np.stack([xs, ys, np.ones_like(xs)], -1).reshape(-1, 3) @ np.linalg.inv(K).T

    @property
    def span_deg(self) -> tuple[float, float]:
        th, tw = self.texture.shape[:2]
        return float(np.degrees(tw * self.dpp)), float(np.degrees(th * self.dpp))

    def render(self, R: np.ndarray, rng: np.random.Generator | None = None, noise: float = 2.0) -> np.ndarray:
        """Frame (H, W, 3) uint8 of the camera with world-to-camera rotation R (3, 3)."""
        d = self._rays @ np.asarray(R, float)  # rows: R^T d, world directions (y down, z forward)
        lon = np.arctan2(d[:, 0], d[:, 2])
        lat = np.arctan2(-d[:, 1], np.hypot(d[:, 0], d[:, 2]))
        mx = ((lon - self.lon0) / self.dpp - 0.5).astype(np.float32).reshape(H, W)
        my = ((self.lat0 - lat) / self.dpp - 0.5).astype(np.float32).reshape(H, W)
        img = cv2.remap(self.texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        if rng is not None and noise > 0:
            img = np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
        return img


def sweep_rotations(total_deg: float, step_deg: float, seed: int = 0, wobble_deg: float = 0.15) -> list:
    """World-to-camera rotations of a pan from -total/2 to +total/2 (right), with a small random-walk
    tilt and roll like a hand-held phone. The first is the reference view."""
    rng = np.random.default_rng(seed)
    n = int(round(total_deg / step_deg))
    tilt = roll = 0.0
    out = []
    for k in range(n + 1):
        pan = -total_deg / 2 + k * step_deg
        R = pan_tilt_rotation(pan, tilt)
        out.append(axis_angle_matrix([0, 0, 1], roll) @ R)
        tilt = float(np.clip(tilt + rng.normal(0, wobble_deg), -3, 3))
        roll = float(np.clip(roll + rng.normal(0, wobble_deg), -3, 3))
    return out


def true_h(R_from: np.ndarray, R_to: np.ndarray, K_true: np.ndarray = K) -> np.ndarray:
    return normalize_homography(K_true @ R_to @ R_from.T @ np.linalg.inv(K_true))


def drift(frames: list, Rs: list, tracker_K: np.ndarray | None, config: TrackerConfig,
          K_true: np.ndarray = K) -> dict:
    """Errors (px) of tracked points against ground truth over a sweep (frames[0] = reference,
    Rs: the world-to-camera rotations of the frames, K_true: their intrinsics)."""
    tr = FrameTracker(frames[0], config, K=tracker_K)
    # the target: straight ahead of the last view, 60 degrees to the right of the reference
    target = transform_points(true_h(Rs[-1], Rs[0], K_true), np.array([[W / 2, H / 2]]))
    grid = np.stack(np.meshgrid(np.linspace(100, W - 100, 5), np.linspace(80, H - 80, 4)), -1).reshape(-1, 2)
    e_target, e_centre, e_grid, lost = [], [], [], 0
    for f, R in zip(frames[1:], Rs[1:], strict=True):
        Hk = tr.update(f)
        if Hk is None:
            lost += 1
            continue
        Ht = true_h(Rs[0], R, K_true)
        e_target.append(np.linalg.norm(transform_points(Hk, target) - transform_points(Ht, target)))
        c = np.array([[W / 2, H / 2]])
        e_centre.append(np.linalg.norm(transform_points(Hk, c) - transform_points(Ht, c)))
        # grid of the CURRENT frame taken back to the reference by the truth, then tracked forward
        g_ref = transform_points(np.linalg.inv(Ht), grid)
        e_grid.append(np.linalg.norm(transform_points(Hk, g_ref) - grid, axis=1).mean())
    return {
        "frames": len(frames) - 1, "lost": lost, "keyframes": tr.keyframes, "focal": tr.focal_estimate,
        "rotation_frames": tr.rotation_frames,
        "target_end": float(e_target[-1]) if e_target else float("nan"),
        "target_max": float(np.max(e_target)) if e_target else float("nan"),
        "centre_max": float(np.max(e_centre)) if e_centre else float("nan"),
        "grid_end": float(e_grid[-1]) if e_grid else float("nan"),
        "grid_max": float(np.max(e_grid)) if e_grid else float("nan"),
    }


class OrbBaseline:
    """Frame-to-frame ORB + RANSAC at full resolution, composed (the obvious alternative)."""

    def __init__(self, reference: np.ndarray, n: int = 1000) -> None:
        self.orb = cv2.ORB_create(n)
        self.bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
        self.prev = self.orb.detectAndCompute(cv2.cvtColor(reference, cv2.COLOR_BGR2GRAY), None)
        self.H = np.eye(3)

    def update(self, frame: np.ndarray) -> np.ndarray | None:
        kp, d = self.orb.detectAndCompute(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), None)
        kp0, d0 = self.prev
        self.prev = (kp, d)
        if d is None or d0 is None:
            return None
        m = self.bf.match(d0, d)
        if len(m) < 8:
            return None
        fit = find_homography(np.float32([kp0[x.queryIdx].pt for x in m]),
                              np.float32([kp[x.trainIdx].pt for x in m]), threshold=3.0)
        if fit is None:
            return None
        self.H = normalize_homography(fit[0] @ self.H)
        return self.H


def fps(make, frames: list, repeat: int = 2) -> tuple[float, float]:
    """(frames per CPU second, frames per wall second) of make(reference).update over frames[1:], best
    of repeat. CPU time of this thread (cv2 runs single-threaded here) is what one free core would
    deliver; the machine is shared, so wall time is printed beside it."""
    best_cpu = best_wall = 0.0
    for _ in range(repeat):
        tr = make(frames[0])
        t, c = time.perf_counter(), time.thread_time()
        for f in frames[1:]:
            tr.update(f)
        best_cpu = max(best_cpu, (len(frames) - 1) / (time.thread_time() - c))
        best_wall = max(best_wall, (len(frames) - 1) / (time.perf_counter() - t))
    return best_cpu, best_wall


def world_sweep(seed: int = 0, scene: str = "urban1", step_deg: float = 2.0):
    """A 60-degree pan of Bob's RotatingCamera in a synthetic world (simulations.world), or None
    when its photos are not W x H. The reference is a CAPTURE (JPEG, the next moment's exposure
    and people), the rest are preview frames, as in a guidance session."""
    rng = np.random.default_rng(seed)
    world = make_world(scene, seed=seed)
    bob = RotatingCamera(world, world.bob_cameras(1, seed=seed)[0], index=3)
    bob.rotate(yaw_pitch(-30.0, 0.0))
    cam0 = bob.camera
    ref = bob.capture()  # JPEG round trip; the moment index (exposure, people) then advances
    frames, Rs = [ref], [cam0.R]
    for _ in range(int(round(60 / step_deg))):
        bob.rotate(yaw_pitch(step_deg, rng.normal(0, 0.15), rng.normal(0, 0.15)))
        frames.append(bob.frame())
        Rs.append(bob.camera.R)
    if (cam0.width, cam0.height) != (W, H):
        return None
    return (f"world {scene}", f"{step_deg:g} deg/frame", frames, Rs, cam0.K)


def main(seed: int = 0) -> dict:
    cv2.setNumThreads(1)
    pinned = False
    if hasattr(os, "sched_setaffinity"):
        old = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(old)})
        pinned = True
    try:
        pano = Panorama(seed)
        rng = np.random.default_rng(seed)
        print(f"world: {pano.source}, panorama {pano.span_deg[0]:.0f}x{pano.span_deg[1]:.0f} deg; "
              f"camera {W}x{H}, f={F:.0f} px (hfov 60.4 deg); one core: cv2 threads 1, pinned={pinned}")
        Rs1 = sweep_rotations(60.0, 1.0, seed)
        frames1 = [pano.render(R, rng) for R in Rs1]
        cfg = TrackerConfig()
        runs = {
            f"KLT at {cfg.work_width} px (ours)": lambda r: FrameTracker(r, cfg),
            "ours given K (rotation model)": lambda r: FrameTracker(r, cfg, K=K),
            "baseline KLT at full res": lambda r: FrameTracker(r, replace(cfg, work_width=W)),
            "baseline ORB+RANSAC full res": lambda r: OrbBaseline(r),
        }
        res = {name: fps(make, frames1, repeat=2 if i < 2 else 1)
               for i, (name, make) in enumerate(runs.items())}
        ours = res[next(iter(runs))][0]
        print("fps at 1280x720 (60 frames of a 1 deg/frame pan), per CPU second of one core "
              "(wall in brackets):")
        for name, (c, w) in res.items():
            print(f"  {name:32s} {c:6.0f} fps  ({w:.0f} wall)  ours/this {ours / c:.2f}x")
        out = {"fps": {name: c for name, (c, _) in res.items()}}
        Rs05 = sweep_rotations(60.0, 0.5, seed + 1)
        frames05 = [pano.render(R, rng) for R in Rs05]
        Rs4 = sweep_rotations(60.0, 4.0, seed + 2)
        frames4 = [pano.render(R, rng) for R in Rs4]
        sweeps = [("panorama", "1 deg/frame", frames1, Rs1, K), ("panorama", "0.5 deg/frame", frames05, Rs05, K),
                  ("panorama", "4 deg/frame", frames4, Rs4, K)]
        world = world_sweep(seed)
        if world is not None:  # None: the world's photos are not 1280x720
            sweeps.append(world)
        for where, name, frames, Rs, K_true in sweeps:
            for model, k in (("no K", None), ("K given", K_true)):
                d = drift(frames, Rs, k, cfg, K_true)
                out[f"drift {where} {name} {model}"] = d
                print(f"drift 60 deg pan, {where}, {name}, {model}: target (starts 60 deg off-view, ends at "
                      f"centre) end {d['target_end']:.1f} px, max {d['target_max']:.1f} px; reference centre "
                      f"max {d['centre_max']:.1f} px; frame grid mean end {d['grid_end']:.2f} px, max "
                      f"{d['grid_max']:.2f} px; keyframes {d['keyframes']}, lost {d['lost']}/{d['frames']}, "
                      f"rotation model in {d['rotation_frames']} frames"
                      + (f", self-calibrated f {d['focal']:.1f} (true {K_true[0, 0]:.1f})" if d["focal"] else ""))
        return out
    finally:
        if pinned:
            os.sched_setaffinity(0, old)


if __name__ == "__main__":
    main()
