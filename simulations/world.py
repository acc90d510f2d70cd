"""Synthetic worlds with ground truth: a scene, a crowd's cameras, people, photometric variation.

    w = make_world("urban1", seed=0)
    cams = w.crowd_cameras()            # the crowd's photos' cameras (SCENES[name] of them)
    r = w.render(cams[0], index=0)      # Render: .image (H,W,3) uint8 BGR, .depth, .points, .surface
    img, cam = w.photo(0)               # crowd photo 0 after a JPEG round trip
    X = w.point_at(cam, (640, 360))     # the 3D point behind a pixel (static scene)

A world is a deterministic function of (name, seed). Textures are generated once per World
object (``make_world`` caches the last few). ``index`` selects the moment: where the people
are and the photometric variation (exposure, white balance, noise); the camera model adds
blur, vignetting and its JPEG quality.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import zlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from peer.geometry.camera import Camera
from simulations import textures as tx
from simulations.render import (
    QuadSet,
    Render,
    ray_cast,
    render_quads,
    shade_frame,
    subset,
    texture_has_alpha,
    visible_quads,
)
from simulations.scenes import SCENES, SceneBuilder, build_scene, scene_rng

__all__ = ["SCENES", "World", "make_world", "Render", "CameraModel", "CAMERA_MODELS", "look_at", "LookCase"]

WIDTH, HEIGHT = 1280, 720


@dataclass(frozen=True)
class CameraModel:
    """One phone model of the crowd."""

    name: str  # label
    hfov_deg: float  # horizontal field of view, degrees
    pp_offset: tuple[float, float]  # principal point offset from the image centre, pixels
    blur_sigma: float  # optics/defocus blur, pixels (Gaussian sigma)
    noise: float  # sensor noise standard deviation at exposure 1, grey levels
    vignetting: float  # brightness loss at the corners (0 = none)
    jpeg_quality: tuple[int, int]  # range of JPEG quality of its photos


CAMERA_MODELS: tuple[CameraModel, ...] = (
    CameraModel("phone-a", 52.0, (6.0, -4.0), 0.7, 2.0, 0.25, (80, 92)),
    CameraModel("phone-b", 60.0, (-5.0, 3.0), 0.8, 2.5, 0.35, (75, 90)),
    CameraModel("phone-c", 68.0, (3.0, 5.0), 0.9, 3.0, 0.45, (70, 88)),
)


def model_K(model: CameraModel, width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """Intrinsics (3, 3) of a camera model (square pixels)."""
    f = (width / 2) / np.tan(np.radians(model.hfov_deg) / 2)
    return np.array(
        [
            [f, 0, (width - 1) / 2 + model.pp_offset[0]],
            [0, f, (height - 1) / 2 + model.pp_offset[1]],
            [0, 0, 1.0],
        ]
    )


def look_at(
    center: np.ndarray,
    target: np.ndarray,
    K: np.ndarray,
    roll_deg: float = 0.0,
    width: int = WIDTH,
    height: int = HEIGHT,
) -> Camera:
    """Camera at center looking at target (world, z up), with roll about the optical axis."""
    c = np.asarray(center, float)
    f = np.asarray(target, float) - c
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    R = np.stack([r, d, f])
    a = np.radians(roll_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    R = Rz @ R
    return Camera(K=np.asarray(K, float), R=R, t=-R @ c, width=width, height=height)


@dataclass
class Person:
    """A person: a body box and a head box; moves between moments (photo indices)."""

    base: np.ndarray  # (2,) home position on the ground, metres
    height: float  # metres
    width: float  # shoulder width, metres
    mobile: float  # how far they wander between moments, metres
    body_tex: int
    head_tex: int


@dataclass(frozen=True)
class LookCase:
    """A ground-truth "have a look" case (see World.look_cases)."""

    alice: Camera  # Alice's camera; her view I_d is world.render(alice, index)
    bob: Camera  # Bob's initial camera
    target: np.ndarray  # (3,) P_T, the scene point at the centre of Alice's view
    angle_deg: float  # rotation Bob needs: angle between his optical axis and the direction to P_T
    overlap: float  # share of Bob's initial view that Alice also sees (ground left out)


class World:
    """A synthetic scene with a crowd (see module docstring). Use ``make_world`` to build one."""

    def __init__(self, name: str, seed: int = 0) -> None:
        spec: SceneBuilder = build_scene(name, seed)
        self.name = name
        self.seed = int(seed)
        self.n_photos = SCENES[name]
        self.crowd_area = spec.crowd_area
        self.people_area = spec.people_area
        self.targets = spec.targets
        self.obstacles = np.array(spec.obstacles, float).reshape(-1, 3)
        self.ground_ids = list(spec.ground_ids)
        rng = scene_rng(name, seed, 2)
        self.people: list[Person] = []
        for _ in range(spec.n_people):
            x0, x1, y0, y1 = spec.people_area
            body = spec.texture(tx.clothing((4 * 48, 128), rng))  # a quarter per side: front, back, ...
            headt = spec.texture(tx.face((4 * 16, 16), rng))
            self.people.append(
                Person(
                    np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)]),
                    rng.uniform(1.55, 1.95),
                    rng.uniform(0.42, 0.55),
                    float(rng.choice([0.0, 1.0, 3.0])),
                    body,
                    headt,
                )
            )
        self.textures = [tx.mip_pyramid(t) for t in spec.textures]
        self.static: QuadSet = spec.build_quads()
        self._crowd: list[Camera] | None = None
        self._people_cache: dict[int, tuple[QuadSet, np.ndarray]] = {}
        self._noise: np.ndarray | None = None

    def __getstate__(self) -> dict:
        # keep level 0 of each texture only (the pyramids are rebuilt on load) and no caches
        st = dict(self.__dict__)
        st["textures"] = [p[0] for p in self.textures]
        st["_people_cache"] = {}
        st["_crowd"] = None
        st["_noise"] = None
        return st

    def __setstate__(self, st: dict) -> None:
        st["textures"] = [tx.mip_pyramid(t) for t in st["textures"]]
        self.__dict__.update(st)

    # --- cameras ----------------------------------------------------------------------------------

    def _seat(self, rng: np.random.Generator) -> tuple[Camera, int]:
        """A random seat in the crowd looking at a random target surface: (camera, model index)."""
        x0, x1, y0, y1 = self.crowd_area
        w = np.array([t.weight for t in self.targets])
        w = w / w.sum()
        model = int(rng.integers(len(CAMERA_MODELS)))
        K = model_K(CAMERA_MODELS[model])
        for _ in range(200):
            c = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(1.45, 1.85)])
            if len(self.obstacles) and np.any(np.hypot(*(self.obstacles[:, :2] - c[:2]).T) < self.obstacles[:, 2]):
                continue
            tg = self.targets[int(rng.choice(len(self.targets), p=w))]
            a = rng.uniform(0.1, 0.9)
            p = tg.p0 + a * (tg.p1 - tg.p0)
            z = rng.uniform(tg.z0 + 0.3 * (tg.z1 - tg.z0) * 0, tg.z0 + 0.7 * (tg.z1 - tg.z0))
            z = max(z, 1.0)
            target = np.r_[p, z]
            along = np.r_[tg.p1 - tg.p0, 0.0]
            front = -np.cross(along, [0.0, 0.0, -1.0])  # wall normal towards its visible side
            to_cam = c - target
            dist = np.linalg.norm(to_cam)
            if front @ to_cam <= 0.25 * np.linalg.norm(front) * dist or dist < 6.0:
                continue  # seen from behind, too obliquely, or too close
            f = target - c
            pitch = np.degrees(np.arctan2(f[2], np.hypot(f[0], f[1])))
            if not -8.0 <= pitch <= 30.0:
                continue
            # hand-held: the aim is a little off, and a little roll
            target = target + rng.normal(0, 0.04 * dist, 3)
            return look_at(c, target, K, roll_deg=float(rng.normal(0, 2.0))), model
        raise RuntimeError(f"no valid seat found in {self.name}")

    def crowd_cameras(self, n: int | None = None) -> list[Camera]:
        """The crowd's photos' cameras, n (default all SCENES[name]) of them, deterministic."""
        if self._crowd is None:
            self._crowd = [self._seat(scene_rng(self.name, self.seed, 3, i))[0] for i in range(self.n_photos)]
        n = self.n_photos if n is None else int(n)
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        if n <= self.n_photos:
            return list(self._crowd[:n])
        return list(self._crowd) + [
            self._seat(scene_rng(self.name, self.seed, 3, i))[0] for i in range(self.n_photos, n)
        ]

    def camera_model(self, i: int) -> CameraModel:
        """The phone model of crowd photo i."""
        return CAMERA_MODELS[self._seat(scene_rng(self.name, self.seed, 3, i))[1]]

    def bob_cameras(self, n: int, seed: int = 0) -> list[Camera]:
        """n extra seats in the crowd (not among the crowd photos), deterministic in seed."""
        return [self._seat(scene_rng(self.name, self.seed, 4, int(seed), i))[0] for i in range(int(n))]

    def reference_camera(self) -> Camera:
        """A wide virtual camera at the crowd's centre looking at the middle of the scene."""
        x0, x1, y0, y1 = self.crowd_area
        c = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 1.7])
        ty = max(float(np.mean([t.p0[1] for t in self.targets])), c[1] + 10)
        return look_at(c, np.array([c[0], ty, 4.0]), model_K(CAMERA_MODELS[-1]))

    # --- people -------------------------------------------------------------------------------------

    def people_quads(self, index: int, exclude_near: np.ndarray | None = None) -> QuadSet:
        """Body and head boxes of every person at moment `index` (people within 1.2 m of exclude_near,
        e.g. the camera centre, are left out). Surface ids of people start at 1,000,000."""
        if index not in self._people_cache:
            if len(self._people_cache) > 64:
                self._people_cache.clear()
            self._people_cache[index] = self._people_at(index)
        q, pos = self._people_cache[index]
        if exclude_near is not None and len(q):
            far = np.hypot(*(pos - np.asarray(exclude_near, float)[:2]).T) > 1.2
            keep = far[q.parent // 2 - 500_000]
            q = QuadSet(
                *(getattr(q, f)[keep] for f in ("origin", "u", "v", "tex", "region", "shade", "two_sided", "parent"))
            )
        return q

    def _people_at(self, index: int) -> tuple[QuadSet, np.ndarray]:
        """(quads of all people, their positions (P, 2)) at moment index; vectorised box building."""
        P = len(self.people)
        if P == 0:
            return QuadSet.empty(), np.zeros((0, 2))
        rng = scene_rng(self.name, self.seed, 5, int(index))
        x0, x1, y0, y1 = self.people_area
        base = np.array([p.base for p in self.people])
        mobile = np.array([p.mobile for p in self.people])
        pos = np.clip(base + rng.normal(0, 1, (P, 2)) * mobile[:, None], [x0, y0], [x1, y1])
        ang = rng.uniform(0, 2 * np.pi, P)
        fwd = np.c_[np.cos(ang), np.sin(ang)]
        side = np.c_[-fwd[:, 1], fwd[:, 0]]
        height = np.array([p.height for p in self.people])
        rows = []
        for part in (0, 1):  # body box, head box
            if part == 0:
                w = np.array([p.width for p in self.people])
                d = np.full(P, 0.28)
                z0, z1 = np.zeros(P), height * 0.86
                tex = np.array([p.body_tex for p in self.people])
            else:
                w, d = np.full(P, 0.2), np.full(P, 0.22)
                z0, z1 = height * 0.86, height
                tex = np.array([p.head_tex for p in self.people])
            hs, ws = w[:, None] / 2 * side, d[:, None] / 2 * fwd
            c = [pos - hs - ws, pos + hs - ws, pos + hs + ws, pos - hs + ws]  # ccw from above
            sizes = np.array([self.textures[t][0].shape[1::-1] for t in tex], float)  # (P, 2) w, h
            sid = 1_000_000 + 2 * np.arange(P) + part
            for k in range(4):
                p0, p1 = c[k], c[(k + 1) % 4]
                rows.append(
                    (
                        np.c_[p0, z1],
                        np.c_[p1 - p0, np.zeros(P)],
                        np.c_[np.zeros((P, 2)), -(z1 - z0)],
                        tex,
                        # each side shows its own quarter of the texture (no repeated patch)
                        np.c_[sizes[:, 0] * k / 4, np.zeros(P), sizes[:, 0] * (k + 1) / 4, sizes[:, 1]],
                        np.full(P, 0.85),
                        sid,
                    )
                )
            rows.append(
                (
                    np.c_[c[3], z1],
                    np.c_[c[2] - c[3], np.zeros(P)],
                    np.c_[c[0] - c[3], np.zeros(P)],
                    tex,
                    np.c_[np.zeros((P, 2)), sizes[:, 0], sizes[:, 1] * 0.2],
                    np.full(P, 0.9),
                    sid,
                )
            )
        cols = list(zip(*rows, strict=True))
        n = sum(len(r) for r in cols[3])
        q = QuadSet(
            np.concatenate(cols[0]),
            np.concatenate(cols[1]),
            np.concatenate(cols[2]),
            np.concatenate(cols[3]).astype(int),
            np.concatenate(cols[4]),
            np.concatenate(cols[5]),
            np.zeros(n, bool),
            np.concatenate(cols[6]).astype(int),
        )
        return q, pos

    # --- rendering -------------------------------------------------------------------------------------

    def quads(self, index: int | None, camera: Camera | None = None) -> QuadSet:
        """Static quads plus people at moment index (None: static scene only)."""
        if index is None:
            return self.static
        return QuadSet.concat([self.static, self.people_quads(index, None if camera is None else camera.center)])

    def render(
        self,
        camera: Camera,
        index: int = 0,
        people: bool = True,
        photometric: bool = True,
        model: CameraModel | None = None,
    ) -> Render:
        """Render camera at moment index. photometric=False gives the clean image (no exposure/noise/blur).

        model: phone model for blur/vignetting/noise (default: the model with the nearest focal length).
        """
        quads = self.quads(index if people else None, camera)
        fr = render_quads(camera, quads, self.textures)
        if photometric:
            img = self._photometric(fr, quads, index, nearest_model(camera) if model is None else model)
        else:
            img = shade_frame(fr)
        with np.errstate(divide="ignore"):
            depth = np.where(fr.inv_depth > 0, 1.0 / fr.inv_depth, np.inf).astype(np.float32)
        return Render(camera=camera, image=img, depth=depth, quad=fr.quad, parents=quads.parent)

    def _noise_bank(self) -> np.ndarray:
        """A fixed field of unit Gaussian noise, cropped at a random offset per photo."""
        if self._noise is None:
            rng = scene_rng(self.name, self.seed, 8)
            self._noise = rng.standard_normal((HEIGHT + 64, WIDTH + 64, 3), dtype=np.float32)
        return self._noise

    def _photometric(self, fr, quads: QuadSet, index: int, model: CameraModel) -> np.ndarray:
        """Exposure, white balance, vignetting, tone curve, blur, sensor noise -> (H, W, 3) uint8."""
        camera = fr.camera
        rng = scene_rng(self.name, self.seed, 6, int(index))
        exposure = float(np.exp(rng.normal(0, 0.2)))
        wb = tuple(float(v) for v in 1 + rng.normal(0, 0.04, 3))
        gamma = float(rng.uniform(0.85, 1.15))
        sigma = model.blur_sigma * float(rng.uniform(0.8, 1.3))
        h, w = fr.colour.shape[:2]
        xs = (np.arange(w, dtype=np.float32) - np.float32(camera.K[0, 2])) / np.float32(w / 2)
        ys = (np.arange(h, dtype=np.float32) - np.float32(camera.K[1, 2])) / np.float32(w / 2)
        vig = np.float32(exposure) - np.float32(exposure * model.vignetting * 0.5) * (
            xs[None, :] ** 2 + ys[:, None] ** 2
        )
        img = shade_frame(fr, gain=vig, wb=wb)
        lut = np.clip(255.0 * (np.arange(256) / 255.0) ** gamma + 0.5, 0, 255).astype(np.uint8)
        img = cv2.LUT(img, lut)
        img = cv2.GaussianBlur(img, (0, 0), sigma)
        bank = self._noise_bank()
        oy, ox = (int(v) for v in rng.integers(0, 64, 2))
        noise = (
            bank[oy : oy + h, ox : ox + w]
            if h <= HEIGHT and w <= WIDTH
            else rng.standard_normal((h, w, 3), dtype=np.float32)
        )
        return cv2.addWeighted(img, 1.0, noise, model.noise * np.sqrt(exposure), 0.0, dtype=cv2.CV_8U)

    def photo_jpeg(self, i: int, people: bool = True) -> tuple[bytes, Camera]:
        """Crowd photo i as the JPEG bytes its phone would share (model's quality range), and its camera."""
        if not 0 <= int(i) < self.n_photos:
            raise ValueError(f"photo index {i} out of range 0..{self.n_photos - 1} for {self.name}")
        cam = self.crowd_cameras()[i]
        model = self.camera_model(i)
        img = self.render(cam, index=i, people=people, model=model).image
        q = int(scene_rng(self.name, self.seed, 7, int(i)).integers(*model.jpeg_quality))
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])
        if not ok:
            raise ValueError("JPEG encoding failed")
        return buf.tobytes(), cam

    def photo(self, i: int, people: bool = True) -> tuple[np.ndarray, Camera]:
        """Crowd photo i: (image (H, W, 3) uint8 BGR after the JPEG round trip, camera)."""
        data, cam = self.photo_jpeg(i, people)
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cam

    # --- ground truth -----------------------------------------------------------------------------------

    def cast(
        self, origins: np.ndarray, dirs: np.ndarray, index: int | None = None, camera: Camera | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Nearest hits of rays (N, 3) with the scene (index: people at that moment; None = static).

        camera: when all rays start at this camera's centre inside its view, only the quads it can
        see are tested (faster, same result). Returns (points (N, 3) NaN where no hit, surface id (N,)
        or -1)."""
        # people right at the camera are left out, as in render()
        quads = self.quads(index, camera)
        if camera is not None:
            quads = subset(quads, visible_quads(camera, quads))
        if getattr(self, "_alpha_tex", None) is None or len(self._alpha_tex) != len(self.textures):
            self._alpha_tex = texture_has_alpha(self.textures)
        pts, _, q = ray_cast(origins, dirs, quads, self.textures, alpha_textures=self._alpha_tex)
        sid = np.where(q >= 0, quads.parent[np.maximum(q, 0)], -1)
        return pts, sid

    def point_at(self, camera: Camera, pixel, index: int | None = None) -> np.ndarray:
        """The 3D point(s) behind pixel(s) (2,) or (N, 2) of camera; NaN: sky; index None: static."""
        px = np.asarray(pixel, float)
        single = px.ndim == 1
        px2 = np.atleast_2d(px)
        inside = (
            (px2[:, 0] >= -0.5)
            & (px2[:, 0] <= camera.width - 0.5)
            & (px2[:, 1] >= -0.5)
            & (px2[:, 1] <= camera.height - 0.5)
        )
        pts = np.full((len(px2), 3), np.nan)
        if inside.any():
            pts[inside] = self.cast(camera.center[None], camera.rays(px2[inside]), index, camera)[0]
        if (~inside).any():  # pixels outside the image: test every quad
            pts[~inside] = self.cast(camera.center[None], camera.rays(px2[~inside]), index)[0]
        return pts[0] if single else pts

    def visible(self, camera: Camera, X: np.ndarray, index: int | None = None, tol: float = 0.02) -> np.ndarray:
        """Whether world points X (N, 3) are in camera's view and not occluded: (N,) bool.

        tol: allowed relative difference of distances (occluder check)."""
        X = np.atleast_2d(np.asarray(X, float))
        px, z = camera.project(X)
        inside = (
            (z > 0)
            & (px[:, 0] >= 0)
            & (px[:, 0] <= camera.width - 1)
            & (px[:, 1] >= 0)
            & (px[:, 1] <= camera.height - 1)
        )
        out = np.zeros(len(X), bool)
        if inside.any():
            c = camera.center
            d = X[inside] - c
            hit, _ = self.cast(c[None], d, index, camera)
            dist_hit = np.linalg.norm(hit - c, axis=1)
            dist = np.linalg.norm(d, axis=1)
            out[inside] = np.isfinite(dist_hit) & (dist_hit >= dist * (1 - tol))
        return out

    def overlap(
        self,
        a: Camera,
        b: Camera,
        grid: tuple[int, int] = (32, 18),
        index: int | None = None,
        ground: bool = False,
    ) -> float:
        """Share of a's view (grid of pixels) whose scene point b also sees unoccluded (0..1).

        ground=False leaves the ground out (most views share some pavement; the question is whether two
        people look at the same part of the scene)."""
        gx, gy = grid
        xs = (np.arange(gx) + 0.5) * a.width / gx
        ys = (np.arange(gy) + 0.5) * a.height / gy
        px = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
        X, sid = self.cast(a.center[None], a.rays(px), index, a)
        ok = np.isfinite(X[:, 0])
        if not ground:
            ok &= ~np.isin(sid, self.ground_ids)
        if not ok.any():
            return 0.0
        vis = self.visible(b, X[ok], index)
        return float(vis.sum() / len(X))

    def look_cases(
        self, n: int, seed: int = 0, min_angle_deg: float = 0.0, max_overlap: float | None = None, index: int = 0
    ) -> list[LookCase]:
        """n "have a look" cases with ground truth: Alice's view, Bob's seat and the target point.

        Alice and Bob are extra seats in the crowd (not crowd photos). The target P_T is the scene
        point behind the centre of Alice's view; Bob could see it unoccluded if he turned towards it.
        min_angle_deg: least rotation Bob needs; max_overlap: largest allowed overlap of Bob's view
        with Alice's (e.g. 0.0 for non-overlapping views). Deterministic in (world, seed).
        """
        cases: list[LookCase] = []
        alice = self.bob_cameras(40 * max(n, 1), seed=10_000 + int(seed))
        bob = self.bob_cameras(40 * max(n, 1), seed=20_000 + int(seed))
        for a, b in zip(alice, bob, strict=True):
            if len(cases) >= n:
                break
            X = self.point_at(a, a.K[:2, 2])
            if not np.isfinite(X[0]) or not self.visible(a, X[None], index)[0]:
                continue
            d = X - b.center
            ang = float(np.degrees(np.arccos(np.clip(b.R[2] @ d / np.linalg.norm(d), -1, 1))))
            if ang < min_angle_deg:
                continue
            turned = look_at(b.center, X, b.K)
            if not self.visible(turned, X[None], index)[0]:
                continue
            ov = self.overlap(b, a, grid=(16, 9), index=None)
            if max_overlap is not None and ov > max_overlap:
                continue
            cases.append(LookCase(alice=a, bob=b, target=X, angle_deg=ang, overlap=ov))
        return cases

    def true_order(
        self, X: np.ndarray, reference: Camera | None = None, mode: str = "azimuth"
    ) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth x and y order of world points X (N, 3) as normalised ranks in [0, 1] (0 = left/top).

        mode "azimuth": x = azimuth, y = elevation seen from the reference camera's centre, measured in
        its frame (works for scenes wider than 180 degrees); "project": pixel coordinates in the
        reference camera (points behind it get NaN). reference defaults to ``reference_camera()``.
        """
        ref = self.reference_camera() if reference is None else reference
        X = np.atleast_2d(np.asarray(X, float))
        Xc = X @ ref.R.T + ref.t
        if mode == "azimuth":
            kx = np.arctan2(Xc[:, 0], Xc[:, 2])
            ky = np.arctan2(Xc[:, 1], np.hypot(Xc[:, 0], Xc[:, 2]))
        elif mode == "project":
            px, z = ref.project(X)
            kx = np.where(z > 0, px[:, 0], np.nan)
            ky = np.where(z > 0, px[:, 1], np.nan)
        else:
            raise ValueError(f"mode must be 'azimuth' or 'project', got {mode!r}")
        return _ranks(kx), _ranks(ky)


def _ranks(k: np.ndarray) -> np.ndarray:
    out = np.full(len(k), np.nan)
    ok = np.isfinite(k)
    n = int(ok.sum())
    if n:
        order = np.argsort(k[ok], kind="stable")
        r = np.empty(n)
        r[order] = np.arange(n) / max(n - 1, 1)
        out[ok] = r
    return out


def nearest_model(camera: Camera) -> CameraModel:
    """The phone model whose focal length is closest to the camera's (for photometric defaults)."""
    f = float(camera.K[0, 0])
    return min(CAMERA_MODELS, key=lambda m: abs(model_K(m, camera.width, camera.height)[0, 0] - f))


def jpeg_round_trip(img: np.ndarray, quality: int) -> np.ndarray:
    """Encode and decode as JPEG at `quality` (as the photo a phone would send)."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def _cache_dir() -> Path | None:
    """Where built worlds are kept between processes: $HAVEALOOK_CACHE (empty or 0: no disk cache),
    default ~/.cache/havealook/worlds. Worlds are deterministic, so a cached one is the same world."""
    v = os.environ.get("HAVEALOOK_CACHE")
    if v is not None and v.strip() in ("", "0"):
        return None
    return Path(v) if v else Path.home() / ".cache" / "havealook" / "worlds"


# Bump when World.__init__, Person, QuadSet or QuadBuilder change what a built world holds: cached
# worlds are keyed by this and by the code of scenes.py and textures.py (geometry and textures).
WORLD_DATA_VERSION = 2


def _code_hash() -> str:
    """Hash of what decides a world's data: a change of it invalidates cached worlds."""
    h = hashlib.sha1(str(WORLD_DATA_VERSION).encode())
    here = Path(__file__).resolve().parent
    for f in ("scenes.py", "textures.py"):
        h.update((here / f).read_bytes())
    return h.hexdigest()[:16]


@lru_cache(maxsize=3)
def _cached_world(name: str, seed: int) -> World:
    d = _cache_dir()
    if d is None:
        return World(name, seed)
    path = d / f"{name}-{seed}-{_code_hash()}.pkl"
    if path.is_file():
        try:
            with open(path, "rb") as f:
                w = pickle.load(f)
            if isinstance(w, World) and w.name == name and w.seed == seed:
                return w
        except Exception:  # a truncated or stale file: rebuild it
            pass
    w = World(name, seed)
    try:
        d.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        with open(tmp, "wb") as f:
            pickle.dump(w, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)  # atomic: concurrent processes never read a half-written world
        for old in d.glob(f"{name}-{seed}-*.pkl"):  # worlds of older code are never read again
            if old != path:
                old.unlink(missing_ok=True)
    except OSError:
        pass
    return w


def make_world(name: str, seed: int = 0) -> World:
    """The world `name` (one of SCENES) for `seed`; the last few are cached (textures are big)."""
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}; known scenes: {', '.join(SCENES)}")
    return _cached_world(name, int(seed))


def stable_id(name: str) -> int:
    return zlib.crc32(name.encode())
