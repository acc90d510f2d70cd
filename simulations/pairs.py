"""Initial/destination pairs for the paper's Experiment 1, with ground truth.

A pair is Bob's initial view I^0 (a crowd seat that is not in the store, turned to some initial
heading) and Alice's destination photo I_d (a crowd photo). The target P_T is the 3D point behind
I_d's centre pixel (from the renderer's point map). Pairs are chosen so that I^0 and I_d do not
overlap, some need more than 100 degrees of rotation, and some have P_T occluded from Bob's seat
(tested with the renderer's depth when Bob faces P_T).

Pure geometry against ground truth apart from the renders the world gives; deterministic by seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from peer.geometry.camera import Camera

# Angle beyond which a pair counts as a "large gap" pair (paper 5: "over 100 degrees").
LARGE_ROTATION_DEG = 100.0


@dataclass(frozen=True)
class PairConfig:
    n_pairs: int = 12  # pairs per scene (paper: 12)
    n_large: int = 3  # at least this many pairs needing > LARGE_ROTATION_DEG (if the world allows)
    n_occluded: int = 2  # at least this many pairs with P_T occluded from Bob's seat (when the world allows)
    max_overlap: float = 0.0  # largest share of I_d's scene points that may fall inside I^0's frame
    min_rotation_deg: float = 30.0  # smallest rotation from I^0 to face P_T (smaller pairs would overlap)
    max_rotation_deg: float = 150.0  # largest rotation (Bob stays facing the scene's side)
    occlusion_tol: float = 0.02  # relative depth difference beyond which P_T counts as hidden
    n_seats: int = 48  # Bob seats drawn from the world (World.bob_cameras), each with its own aim
    heading_tries: int = 12  # seats tried per destination
    min_cover: int = 3  # store photos that must cover I^0 (else the pair tests the world, not guidance)
    cover_share: float = 0.3  # share of I^0's scene points a photo must frame to count as covering it
    min_centre_height: float = 0.5  # Bob's centre ray must hit the scene this high (m): not sky or floor
    overlap_grid: tuple[int, int] = (16, 9)  # pixel grid of the overlap test (World.overlap)
    # I_d's centre must see one static surface (static_centre): within +-centre_share of the photo's
    # size no sky, no passer-by of that photo's moment in front, no depth jump over centre_depth_jump
    centre_share: float = 0.05
    # a scene whose photos leave fewer than n_pairs pairs under that window (park2: 11 of 141 photos pass
    # it) fills the rest with destinations passing this narrower window, +-38 px at 1280 (park2: 25 pass)
    centre_share_fallback: float = 0.03
    centre_depth_jump: float = 0.15


@dataclass(frozen=True)
class Pair:
    scene: str  # world name
    index: int  # pair number within the scene
    seat: int  # index of Bob's seat in World.bob_cameras(n_seats, seed)
    initial: Camera  # Bob's camera for I^0 (seat centre, initial heading)
    destination: int  # crowd photo index of I_d
    target: tuple[float, float, float]  # P_T, world coordinates
    target_pixel_d: tuple[float, float]  # P_T's pixel in I_d (its centre pixel)
    rotation_deg: float  # angle between I^0's optical axis and the ray to P_T, degrees
    occluded: bool  # P_T hidden from Bob's seat (depth test when facing it)
    overlap: float  # share of I_d's scene points inside I^0's frame (0 = no overlap)
    tags: tuple[str, ...] = field(default_factory=tuple)  # "large", "occluded"

    @property
    def target_array(self) -> np.ndarray:
        return np.asarray(self.target, float)

    def to_json(self) -> dict:
        return {
            "scene": self.scene,
            "index": self.index,
            "seat": self.seat,
            "initial": self.initial.to_json(),
            "destination": self.destination,
            "target": list(self.target),
            "target_pixel_d": list(self.target_pixel_d),
            "rotation_deg": self.rotation_deg,
            "occluded": self.occluded,
            "overlap": self.overlap,
            "tags": list(self.tags),
        }

    @classmethod
    def from_json(cls, d: dict) -> Pair:
        return cls(
            scene=d["scene"],
            index=int(d["index"]),
            seat=int(d["seat"]),
            initial=Camera.from_json(d["initial"]),
            destination=int(d["destination"]),
            target=tuple(float(v) for v in d["target"]),
            target_pixel_d=tuple(float(v) for v in d["target_pixel_d"]),
            rotation_deg=float(d["rotation_deg"]),
            occluded=bool(d["occluded"]),
            overlap=float(d["overlap"]),
            tags=tuple(d.get("tags", ())),
        )


# --- pure geometry ---------------------------------------------------------------------------


def optical_axis(camera: Camera) -> np.ndarray:
    """Unit viewing direction through the principal point, world coordinates (3,)."""
    return camera.rays(np.asarray(camera.K, float)[:2, 2].reshape(1, 2))[0]


def centre_ray(camera: Camera) -> np.ndarray:
    """Unit viewing direction through the image centre ((W-1)/2, (H-1)/2), world (3,)."""
    c = np.array([[(camera.width - 1) / 2.0, (camera.height - 1) / 2.0]])
    return camera.rays(c)[0]


def rotation_to_face(camera: Camera, X: np.ndarray) -> float:
    """Degrees between the camera's centre ray and the ray from its centre to world point X (3,)."""
    d = np.asarray(X, float).reshape(3) - camera.center
    d = d / np.linalg.norm(d)
    return float(np.degrees(np.arccos(np.clip(centre_ray(camera) @ d, -1.0, 1.0))))


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation (3, 3) taking unit vector a to unit vector b (Rodrigues)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    s = np.linalg.norm(v)
    c = float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # Opposite: any perpendicular axis, half turn.
        p = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(p) < 1e-6:
            p = np.cross(a, [0.0, 1.0, 0.0])
        p /= np.linalg.norm(p)
        return 2.0 * np.outer(p, p) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * ((1 - c) / s**2)


def face_point(camera: Camera, X: np.ndarray) -> Camera:
    """The camera turned by the smallest rotation that puts world point X (3,) at its image centre."""
    d_world = np.asarray(X, float).reshape(3) - camera.center
    d_world = d_world / np.linalg.norm(d_world)
    # New camera-frame coordinates are R_delta @ old: R_delta must take the ray to X onto the centre ray.
    c_cam = np.asarray(camera.R, float) @ centre_ray(camera)
    x_cam = np.asarray(camera.R, float) @ d_world
    return camera.rotated(_rotation_between(x_cam, c_cam))


def in_frame(camera: Camera, X: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Boolean (N,): world points X (N, 3) in front of the camera and inside its frame."""
    px, z = camera.project(np.atleast_2d(X))
    with np.errstate(invalid="ignore"):
        return (
            (z > 0)
            & (px[:, 0] >= -margin)
            & (px[:, 0] <= camera.width - 1 + margin)
            & (px[:, 1] >= -margin)
            & (px[:, 1] <= camera.height - 1 + margin)
        )


def overlap_share(camera: Camera, points: np.ndarray) -> float:
    """Share of the scene points (N, 3) (finite ones) that fall inside camera's frame.

    Occlusion is ignored, so this is an upper bound of the true overlap: 0 means surely no overlap.
    """
    P = np.asarray(points, float).reshape(-1, 3)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) == 0:
        return 0.0
    return float(np.mean(in_frame(camera, P)))


def grid_points(point_map: np.ndarray, n: int) -> np.ndarray:
    """An n x n grid of the point map (H, W, 3) -> (n*n, 3); background (non-finite) rows kept as NaN."""
    H, W = point_map.shape[:2]
    ys = np.linspace(0, H - 1, n).round().astype(int)
    xs = np.linspace(0, W - 1, n).round().astype(int)
    return point_map[np.ix_(ys, xs)].reshape(-1, 3)


def centre_pixel(camera: Camera) -> tuple[int, int]:
    """Integer pixel at the image centre (x, y)."""
    return (camera.width - 1) // 2, (camera.height - 1) // 2


def is_occluded(depth_map: np.ndarray, camera: Camera, X: np.ndarray, tol: float) -> bool:
    """Whether world point X (3,) is hidden in a render of `camera` with depth map (H, W).

    Depth maps hold the camera-frame z of the nearest surface (inf/nan = background). X is hidden
    when the surface at its pixel is nearer than X by more than tol * depth(X). A point outside the
    frame or behind the camera counts as hidden (it cannot be seen).
    """
    px, z = camera.project(np.asarray(X, float).reshape(1, 3))
    if z[0] <= 0 or not in_frame(camera, X)[0]:
        return True
    u, v = int(round(px[0, 0])), int(round(px[0, 1]))
    H, W = depth_map.shape[:2]
    u, v = min(max(u, 0), W - 1), min(max(v, 0), H - 1)
    # Use the nearest surface in a small window: the target pixel sits on a thin structure at worst.
    win = depth_map[max(v - 1, 0) : v + 2, max(u - 1, 0) : u + 2].astype(float)
    win = win[np.isfinite(win)]
    if len(win) == 0:
        return False
    return bool(np.median(win) < z[0] * (1.0 - tol))


def heading_camera(seat: Camera, yaw_deg: float, pitch_deg: float) -> Camera:
    """The seat camera turned by a yaw (about its own y axis) then a pitch (about its x axis)."""
    a, b = np.radians(yaw_deg), np.radians(pitch_deg)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return seat.rotated(Rx @ Ry)


# --- selection in a world --------------------------------------------------------------------


@dataclass
class _Candidate:
    seat: int
    camera: Camera
    dest: int
    X: np.ndarray
    px_d: tuple[float, float]
    rot: float
    overlap: float
    occluded: bool | None = None


def static_centre(world, cam: Camera, people_index: int | None, share: float = 0.05,
                  depth_jump: float = 0.15) -> bool:
    """Whether a photo's centre and a 5 x 5 grid within +-share of its size around it see one static
    surface: no sky, no person of that photo's moment (people_index) in front, and no depth edge
    (every grid point within depth_jump of the centre's distance). On a depth edge (a pole's side,
    a skyline) P_T is ill-defined: a pixel moves it metres, and the ground truth with it; a passer-by
    at the centre hides P_T in I_d itself (the photo shows the person, not the scene point)."""
    g = np.linspace(-share, share, 5)
    px = np.array([(cam.width * (0.5 + u), cam.height * (0.5 + v)) for u in g for v in g])
    static = world.point_at(cam, px)
    if not np.all(np.isfinite(static)):
        return False
    if people_index is not None:
        moment = world.point_at(cam, px, index=people_index)
        if not (np.all(np.isfinite(moment)) and np.allclose(static, moment, atol=1e-6)):
            return False
    dist = np.linalg.norm(static - cam.center, axis=1)
    return bool(np.all(np.abs(dist - dist[len(dist) // 2]) <= depth_jump * dist[len(dist) // 2]))


def target_of(world, camera: Camera) -> tuple[np.ndarray, tuple[float, float]]:
    """P_T (3,) behind the centre pixel of a crowd photo (static scene: people move) and that pixel."""
    u, v = camera.width / 2.0, camera.height / 2.0
    return np.asarray(world.point_at(camera, np.array([u, v]), None), float), (u, v)


def target_occluded(world, camera: Camera, X: np.ndarray, tol: float) -> bool:
    """Whether P_T is hidden from Bob's seat: facing it, the static scene hides it (trees, poles, walls)."""
    facing = face_point(camera, X)
    return not bool(world.visible(facing, np.asarray(X, float)[None], None, tol)[0])


def views_overlap(world, a: Camera, b: Camera, grid: tuple[int, int] = (16, 9)) -> float:
    """Largest of the two overlap shares (a's view points seen by b and the reverse), static scene."""
    ab = float(world.overlap(a, b, grid=grid, index=None))
    return max(ab, float(world.overlap(b, a, grid=grid, index=None)))


def _try_destination(world, config: PairConfig, crowd: list[Camera], seats: list[Camera], seat_ok: list[int],
                     rng: np.random.Generator, di: int, share: float, pool: list[_Candidate]) -> None:
    """Add one candidate pair for destination crowd photo di to pool, when a covered seat suits it."""
    if share != config.centre_share and static_centre(world, crowd[di], di, config.centre_share,
                                                      config.centre_depth_jump):
        return  # the fallback window adds only destinations the strict window refused
    X, px_d = target_of(world, crowd[di])
    if not np.all(np.isfinite(X)):
        return  # I_d's centre sees the sky: no target
    if not static_centre(world, crowd[di], di, share, config.centre_depth_jump):
        return  # P_T ill-defined (depth edge) or hidden by a passer-by in I_d (crowd photo i: people i)
    for si in rng.permutation(seat_ok)[: config.heading_tries]:
        cam = seats[int(si)]
        rot = rotation_to_face(cam, X)
        if not (config.min_rotation_deg <= rot <= config.max_rotation_deg):
            continue
        if overlap_share(cam, X[None]) > 0:
            continue  # P_T itself inside I^0: not the hard case
        ov = views_overlap(world, cam, crowd[di], config.overlap_grid)
        if ov > config.max_overlap:
            continue
        pool.append(_Candidate(int(si), cam, di, X, px_d, rot, ov))
        return


def choose_pairs(world, scene: str, seed: int = 0, config: PairConfig = PairConfig(),
                 n_photos: int | None = None) -> list[Pair]:
    """Choose config.n_pairs pairs in `world` (simulations.world.World), deterministic by seed.

    Destinations are crowd photos among the first n_photos (those the store holds). Bob's initial
    camera is a seat from World.bob_cameras (not a crowd photo) turned to a random heading; the
    pair is kept when I^0 and I_d do not overlap (World.overlap both ways, static scene), Bob sees
    scene (not sky) at his centre, I_d's centre sees one static surface (static_centre) and the
    rotation to face P_T lies in the configured range. The set
    holds at least config.n_large pairs needing > 100 degrees and config.n_occluded pairs whose
    P_T is hidden from Bob's seat, when the world offers them.
    """
    rng = np.random.default_rng(seed)
    crowd = world.crowd_cameras(n_photos)
    seats = world.bob_cameras(config.n_seats, seed)
    if not crowd or not seats:
        raise ValueError(f"{scene}: the world has no crowd photos or no Bob seats")

    # Bob's seats look where crowds look (World.bob_cameras aims them at photographed surfaces),
    # so the store covers I^0 as it would at a real event. Keep seats the store really covers:
    # at least min_cover photos see >= cover_share of I^0's scene points (projection test).
    def coverage(cam: Camera) -> int:
        gx, gy = config.overlap_grid
        xs = (np.arange(gx) + 0.5) * cam.width / gx
        ys = (np.arange(gy) + 0.5) * cam.height / gy
        pts = world.point_at(cam, np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2), None)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) < 0.3 * gx * gy:
            return 0
        # Projection (cheap) first, then the occlusion-aware World.overlap on the candidates.
        cands = [c for c in crowd if np.mean(in_frame(c, pts)) >= config.cover_share]
        n = 0
        for c in cands:
            n += world.overlap(cam, c, grid=config.overlap_grid, index=None) >= config.cover_share
            if n >= config.min_cover:
                break
        return int(n)

    seat_ok = []
    for si in rng.permutation(len(seats)):
        cam = seats[int(si)]
        Xc = world.point_at(cam, np.array([cam.width / 2.0, cam.height / 2.0]), None)
        if not np.all(np.isfinite(Xc)) or Xc[2] < config.min_centre_height:
            continue
        if coverage(cam) >= config.min_cover:
            seat_ok.append(int(si))
    if not seat_ok:
        raise ValueError(f"{scene}: no Bob seat is covered by the store's photos")

    pool: list[_Candidate] = []
    order_d = rng.permutation(len(crowd))
    target_pool = 5 * config.n_pairs
    # the strict centre window first; the narrower fallback window only when the strict one leaves
    # too few pairs, and only for destinations the strict window refused (scenes with enough pairs
    # keep exactly the pairs of the strict rule)
    fallback = 0 < config.centre_share_fallback < config.centre_share
    for share in (config.centre_share, config.centre_share_fallback) if fallback else (config.centre_share,):
        if share != config.centre_share and len(pool) >= config.n_pairs:
            break
        for k in range(len(order_d) * 3):
            if len(pool) >= target_pool:
                break
            di = int(order_d[k % len(order_d)])
            _try_destination(world, config, crowd, seats, seat_ok, rng, di, share, pool)

    if len(pool) < config.n_pairs:
        raise ValueError(f"{scene}: found only {len(pool)} valid pairs of {config.n_pairs} (seed {seed})")

    def occluded(c: _Candidate) -> bool:
        if c.occluded is None:
            c.occluded = target_occluded(world, c.camera, c.X, config.occlusion_tol)
        return c.occluded

    chosen: list[int] = []
    # Large rotations first (largest first), then occluded targets, then the rest in pool order.
    for i in sorted(range(len(pool)), key=lambda i: -pool[i].rot):
        if sum(pool[j].rot > LARGE_ROTATION_DEG for j in chosen) >= config.n_large:
            break
        if pool[i].rot > LARGE_ROTATION_DEG and len(chosen) < config.n_pairs:
            chosen.append(i)
    for i in range(len(pool)):
        if sum(occluded(pool[j]) for j in chosen) >= config.n_occluded or len(chosen) >= config.n_pairs:
            break
        if i not in chosen and occluded(pool[i]):
            chosen.append(i)
    for i in range(len(pool)):
        if len(chosen) >= config.n_pairs:
            break
        if i not in chosen:
            chosen.append(i)

    pairs = []
    for k, i in enumerate(chosen):
        c = pool[i]
        occ = occluded(c)
        tags = tuple(t for t, on in (("large", c.rot > LARGE_ROTATION_DEG), ("occluded", occ)) if on)
        pairs.append(
            Pair(
                scene=scene,
                index=k,
                seat=c.seat,
                initial=c.camera,
                destination=c.dest,
                target=tuple(float(v) for v in c.X),
                target_pixel_d=c.px_d,
                rotation_deg=float(c.rot),
                occluded=bool(occ),
                overlap=float(c.overlap),
                tags=tags,
            )
        )
    return pairs
