"""The six synthetic scenes standing in for the paper's (Table 1): urban1-3 and park1-3.

Each scene is a wide, U-shaped place seen by a crowd standing on ONE side (the open end of the
U, y < ~5 m): buildings (urban) or a stage with trees and kiosks (park) in front and on both
sides, so the crowd's headings span well over 100 degrees and many photo pairs do not overlap.
World axes: x east, y north (into the scene), z up; metres.

``build_scene(name, seed)`` returns a ``SceneBuilder`` filled with textured quads, the crowd's
standing area, the surfaces people photograph (targets) and where people walk.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from simulations import textures as tx
from simulations.render import QuadBuilder, QuadSet

# name -> number of crowd photos (paper Table 1)
SCENES: dict[str, int] = {
    "urban1": 173,
    "urban2": 197,
    "urban3": 235,
    "park1": 90,
    "park2": 141,
    "park3": 206,
}

SUN = np.array([0.45, -0.6, 0.66])  # direction towards the sun (world), for per-quad Lambert shading
SUN = SUN / np.linalg.norm(SUN)


def scene_rng(name: str, seed: int, *stream: int) -> np.random.Generator:
    """Deterministic generator for (scene name, seed, stream ids)."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(name.encode()), *[int(s) for s in stream]])


@dataclass
class Target:
    """A rectangle people photograph: vertical wall from ground point p0 to p1, z in [z0, z1]."""

    p0: np.ndarray
    p1: np.ndarray
    z0: float
    z1: float
    weight: float


@dataclass
class SceneBuilder:
    """Geometry and textures of a scene under construction (see module docstring)."""

    name: str
    seed: int
    textures: list[np.ndarray] = field(default_factory=list)  # BGRA level-0 textures
    quads: QuadBuilder = field(default_factory=QuadBuilder)
    targets: list[Target] = field(default_factory=list)
    crowd_area: tuple[float, float, float, float] = (-20, 20, -12, 4)  # x0, x1, y0, y1 where the crowd stands
    people_area: tuple[float, float, float, float] = (-25, 25, -12, 20)  # where people walk
    n_people: int = 40
    obstacles: list[tuple[float, float, float]] = field(default_factory=list)  # (x, y, radius): keep cameras out
    ground_ids: list[int] = field(default_factory=list)  # surface ids of the ground

    def texture(self, img: np.ndarray) -> int:
        self.textures.append(img)
        return len(self.textures) - 1

    def shade(self, normal_towards_viewer: np.ndarray) -> float:
        n = normal_towards_viewer / np.linalg.norm(normal_towards_viewer)
        return float(0.55 + 0.45 * max(0.0, n @ SUN))

    def wall(
        self,
        p0,
        p1,
        z0: float,
        z1: float,
        tex: int,
        region=None,
        two_sided: bool = False,
        target: bool | float = False,
        tile_m: float = 6.0,
    ) -> int:
        """Vertical rectangle from ground point p0 (left, seen from the front) to p1, z in [z0, z1]."""
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        u = np.r_[p1 - p0, 0.0]
        v = np.array([0.0, 0.0, -(z1 - z0)])
        front = -np.cross(u, v)
        h, w = self.textures[tex].shape[:2]
        sid = self.quads.add(np.r_[p0, z1], u, v, tex, (w, h), self.shade(front), two_sided, tile_m, region)
        if target:
            # people photograph walls by their length more than by their height; target may scale it
            weight = float(np.linalg.norm(p1 - p0) * min(z1 - z0, 6.0)) * float(target)
            self.targets.append(Target(p0, p1, z0, min(z1, z0 + 12.0), weight))
        return sid

    def horizontal(
        self,
        x0: float,
        x1: float,
        y0: float,
        y1: float,
        z: float,
        tex: int,
        region=None,
        tile_m: float = 6.0,
        from_below: bool = False,
    ) -> int:
        """Horizontal rectangle at height z, seen from above (or from below)."""
        h, w = self.textures[tex].shape[:2]
        if from_below:
            return self.quads.add(
                (x0, y0, z), (x1 - x0, 0, 0), (0, y1 - y0, 0), tex, (w, h), 0.6, False, tile_m, region
            )
        return self.quads.add(
            (x0, y1, z),
            (x1 - x0, 0, 0),
            (0, y0 - y1, 0),
            tex,
            (w, h),
            self.shade(np.r_[0, 0, 1.0]),
            False,
            tile_m,
            region,
        )

    def box(
        self,
        x0: float,
        x1: float,
        y0: float,
        y1: float,
        z0: float,
        z1: float,
        texs: list[int],
        top: int | None = None,
        target_sides: tuple[bool | float, ...] = (False,) * 4,
    ) -> None:
        """Axis-aligned box; texs: textures of the south, east, north, west faces (outward visible)."""
        c = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        for k in range(4):
            self.wall(c[k], c[(k + 1) % 4], z0, z1, texs[k % len(texs)], target=target_sides[k])
        if top is not None:
            self.horizontal(x0, x1, y0, y1, z1, top)

    def prism(
        self,
        x: float,
        y: float,
        radius: float,
        z0: float,
        z1: float,
        tex: int,
        sides: int = 6,
        phase: float = 0.0,
    ) -> None:
        """Vertical prism (pole, trunk): `sides` outward walls, texture wrapped around."""
        h, w = self.textures[tex].shape[:2]
        ang = phase + np.arange(sides + 1) * 2 * np.pi / sides
        pts = np.c_[x + radius * np.cos(ang), y + radius * np.sin(ang)]
        for k in range(sides):
            self.wall(pts[k], pts[k + 1], z0, z1, tex, region=(k * w / sides, 0, (k + 1) * w / sides, h))

    def tree(
        self,
        rng: np.random.Generator,
        x: float,
        y: float,
        height: float,
        crown: float,
        bark_tex: int | None = None,
        leaf_texs: list[int] | None = None,
    ) -> None:
        """Trunk prism and a canopy of three crossed two-sided alpha-tested quads.

        Without bark_tex/leaf_texs every tree gets its own bark and leaves (real trees differ: shared
        textures would make features repeat exactly in other places and mislead matching)."""
        if bark_tex is None:
            bark_tex = self.texture(tx.bark((96, 256), rng, tx._colour(rng, (40, 60, 85), 15)))
        self.prism(x, y, 0.12 + 0.03 * height, 0, height * 0.65, bark_tex, sides=7, phase=rng.uniform(0, 1))
        zc0, zc1 = height * 0.35, height
        a0 = rng.uniform(0, np.pi)
        for k in range(3):
            a = a0 + k * np.pi / 3
            d = np.array([np.cos(a), np.sin(a)]) * crown / 2
            if leaf_texs is None:
                leaf = self.texture(tx.foliage((192, 192), rng, tx._colour(rng, (40, 115, 70), 20)))
            else:
                leaf = leaf_texs[int(rng.integers(len(leaf_texs)))]
            self.wall((x, y) - d, (x, y) + d, zc0, zc1, leaf, two_sided=True)
        self.obstacles.append((x, y, 0.8))

    def lamp(
        self,
        x: float,
        y: float,
        pole_tex: int | None,
        head_tex: int,
        height: float = 5.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        """A lamp post (own scratched paint when rng is given) with a lamp box on top."""
        if rng is not None:
            pole_tex = self.texture(tx.bark((40, 256), rng, tx._colour(rng, (60, 60, 60), 20)))
        self.prism(x, y, 0.07, 0, height, pole_tex, sides=5)
        self.box(x - 0.25, x + 0.25, y - 0.25, y + 0.25, height, height + 0.5, [head_tex], top=head_tex)
        self.obstacles.append((x, y, 0.5))

    def sign(
        self, rng: np.random.Generator, x: float, y: float, pole_tex: int | None = None, texel: float = 0.01
    ) -> None:
        """A post with a two-sided panel of text and symbols."""
        if pole_tex is None:
            pole_tex = self.texture(tx.bark((24, 128), rng, tx._colour(rng, (70, 70, 70), 20)))
        self.prism(x, y, 0.04, 0, 2.6, pole_tex, sides=4)
        img = tx.poster_wall((0.8, 0.6), texel, rng)
        t = self.texture(img)
        a = rng.uniform(-0.6, 0.6)
        d = np.array([np.cos(a), np.sin(a)]) * 0.4
        self.wall((x, y) - d, (x, y) + d, 2.0, 2.6, t, two_sided=True)
        self.obstacles.append((x, y, 0.4))

    def build_quads(self) -> QuadSet:
        return self.quads.build()


def _common_small(b: SceneBuilder, rng: np.random.Generator):
    """Textures shared by small objects: the poles of the stage truss and lamp heads."""
    pole = b.texture(tx.bark((64, 256), rng, (60, 60, 60)))
    head = b.texture(tx.bark((32, 32), rng, (200, 210, 220)))
    return pole, head


def _skyline(b: SceneBuilder, rng: np.random.Generator, x0: float, x1: float, y: float) -> None:
    """A distant row of tall buildings behind the scene (features at large depth)."""
    x = x0
    while x < x1:
        w = rng.uniform(15, 35)
        h = rng.uniform(25, 60)
        t = b.texture(tx.facade((w, h), 0.10, rng, style=int(rng.integers(0, 3))))
        b.wall((x, y), (x + w, y), 0, h, t, tile_m=40)
        x += w + rng.uniform(0, 8)


def _urban(b: SceneBuilder, width: float, depth: float, style0: int, n_people: int) -> None:
    """A U-shaped square: building boxes along the back (y ~ depth) and both sides (x ~ +-width/2)."""
    rng = scene_rng(b.name, b.seed, 1)
    texel = 0.02
    W2 = width / 2
    pole, head = _common_small(b, rng)
    # ground
    gx0, gx1, gy0, gy1 = -W2 - 12, W2 + 12, -25, depth + 12
    g = b.texture(tx.ground((gx1 - gx0, gy1 - gy0), 0.025, rng, "paving"))
    b.ground_ids.append(b.horizontal(gx0, gx1, gy0, gy1, 0.0, g))

    def row(p_start: np.ndarray, p_end: np.ndarray, inward: np.ndarray, style: int) -> None:
        """Building boxes along the segment p_start -> p_end (left to right as seen from inside)."""
        L = float(np.linalg.norm(p_end - p_start))
        along = (p_end - p_start) / L
        s = 0.0
        k = 0
        while s < L - 1:
            bw = min(L - s, rng.uniform(12, 24))
            setback = rng.uniform(0, 3.5)
            h = rng.uniform(12, 22)
            bd = 12.0
            front0 = p_start + along * s - inward * setback
            front1 = front0 + along * bw
            back0, back1 = front0 - inward * bd, front1 - inward * bd
            ft = b.texture(tx.facade((bw, h), texel, rng, style=style + k))
            side_t = b.texture(tx.facade((bd, h), texel, rng, style=style + k + 1))
            b.wall(front0, front1, 0, h, ft, target=True)
            side_t2 = b.texture(tx.facade((bd, h), texel, rng, style=style + k + 2))
            b.wall(front1, back1, 0, h, side_t, target=False)
            b.wall(back0, front0, 0, h, side_t2, target=False)
            s += bw + (rng.uniform(3, 6) if rng.random() < 0.25 else 0.0)  # sometimes a side street
            k += 1

    row(np.array([-W2, depth]), np.array([W2, depth]), np.array([0.0, -1.0]), style0)
    row(np.array([-W2, -8.0]), np.array([-W2, depth - 1]), np.array([1.0, 0.0]), style0 + 1)
    row(np.array([W2, depth - 1]), np.array([W2, -8.0]), np.array([-1.0, 0.0]), style0 + 2)
    _skyline(b, rng, -W2 - 40, W2 + 40, depth + 70)
    # street furniture in the square: lamps, signs, trees, kiosks (different depths, thin occluders)
    for _ in range(int(width / 8)):
        b.lamp(rng.uniform(-W2 + 4, W2 - 4), rng.uniform(6, depth - 5), None, head, rng=rng)
    for _ in range(int(width / 14)):
        b.sign(rng, rng.uniform(-W2 + 4, W2 - 4), rng.uniform(5, depth - 6))
    for _ in range(int(width / 20)):
        b.tree(
            rng,
            rng.uniform(-W2 + 6, W2 - 6),
            rng.uniform(8, depth - 8),
            rng.uniform(6, 9),
            rng.uniform(3, 5),
        )
    for _ in range(2):
        x, y = rng.uniform(-W2 + 10, W2 - 10), rng.uniform(12, depth - 10)
        kt = [b.texture(tx.poster_wall((3, 2.6), texel, rng)) for _ in range(4)]
        b.box(
            x - 1.5,
            x + 1.5,
            y - 1.2,
            y + 1.2,
            0,
            2.6,
            kt,
            top=kt[0],
            target_sides=(True, False, False, False),
        )
        b.obstacles.append((x, y, 2.5))
    b.crowd_area = (-0.35 * width, 0.35 * width, -14.0, 3.0)
    b.people_area = (-W2 + 3, W2 - 3, -14.0, depth - 4)
    b.n_people = n_people


def _park(b: SceneBuilder, width: float, depth: float, stage_w: float, n_trees: int, n_people: int) -> None:
    """A park with a stage at the back, trees, hedges and kiosks on the sides, buildings behind."""
    rng = scene_rng(b.name, b.seed, 1)
    texel = 0.02
    W2 = width / 2
    pole, head = _common_small(b, rng)
    gx0, gx1, gy0, gy1 = -W2 - 15, W2 + 15, -25, depth + 25
    g = b.texture(tx.ground((gx1 - gx0, gy1 - gy0), 0.03, rng, "grass"))
    b.ground_ids.append(b.horizontal(gx0, gx1, gy0, gy1, 0.0, g))
    # stage: platform, backdrop, speaker towers, truss
    s2 = stage_w / 2
    front_t = b.texture(tx.poster_wall((stage_w, 1.2), texel, rng))
    side_t = b.texture(tx.poster_wall((8, 1.2), texel, rng))
    floor_t = b.texture(tx.bark((512, 256), rng, (50, 70, 90)))
    b.box(
        -s2,
        s2,
        depth - 8,
        depth,
        0,
        1.2,
        [
            front_t,
            side_t,
            b.texture(tx.poster_wall((stage_w, 1.2), texel, rng)),
            b.texture(tx.poster_wall((8, 1.2), texel, rng)),
        ],
        top=floor_t,
        target_sides=(True, False, False, False),
    )
    back_t = b.texture(tx.poster_wall((stage_w, 9), texel, rng))
    b.wall((-s2, depth), (s2, depth), 1.2, 10.2, back_t, target=True)
    for sx in (-s2 - 2.2, s2 + 0.6):
        sp = [b.texture(tx.poster_wall((1.6, 6), texel, rng)) for _ in range(4)]
        b.box(
            sx,
            sx + 1.6,
            depth - 6,
            depth - 4.4,
            0,
            6,
            sp,
            top=sp[0],
            target_sides=(True, False, False, False),
        )
        b.obstacles.append((sx + 0.8, depth - 5.2, 1.5))
    for x in np.linspace(-s2, s2, 4):
        b.prism(x, depth - 7.8, 0.12, 1.2, 10, pole, sides=4)
    truss = b.texture(tx.bark((512, 32), rng, (150, 150, 150)))
    b.box(-s2, s2, depth - 8, depth - 7.6, 10, 10.6, [truss], top=truss)
    # buildings behind the park
    x = -W2 - 30
    while x < W2 + 30:
        w = rng.uniform(14, 26)
        h = rng.uniform(14, 30)
        t = b.texture(tx.facade((w, h), 0.04, rng, style=int(rng.integers(0, 3))))
        b.wall((x, depth + 20), (x + w, depth + 20), 0, h, t, target=0.3, tile_m=12)
        x += w + rng.uniform(0, 4)
    # sides: kiosks and tents with posters (targets), hedges, trees
    for side in (-1, 1):
        y = -14.0  # from beside the crowd: people turn far to photograph them (> 100 degree turns)
        while y < depth - 6:
            kw = rng.uniform(3, 6)
            kh = rng.uniform(2.5, 4)
            xk = side * (W2 - rng.uniform(0, 3))
            t_front = b.texture(tx.poster_wall((kw, kh), texel, rng))
            t_side = b.texture(tx.poster_wall((3, kh), texel, rng))
            x0, x1 = (xk, xk + 3) if side > 0 else (xk - 3, xk)
            faces = [
                t_side,
                t_front,
                b.texture(tx.poster_wall((3, kh), texel, rng)),
                b.texture(tx.poster_wall((kw, kh), texel, rng)),
            ]
            tsides = (1.0, 2.0 * (side < 0), 0.0, 2.0 * (side > 0))  # inward faces weigh double
            b.box(x0, x1, y, y + kw, 0, kh, faces, top=t_side, target_sides=tsides)
            b.obstacles.append(((x0 + x1) / 2, y + kw / 2, kw))
            y += kw + rng.uniform(3, 8)
        hx = side * (W2 - 5)
        ht = b.texture(tx.hedge((depth - 4, 1.3), texel, rng))
        p0, p1 = (hx, depth - 4), (hx, 0)
        if side < 0:
            p0, p1 = p1, p0
        b.wall(p0, p1, 0, 1.3, ht)
        b.wall(p1, p0, 0, 1.3, ht)
    for _ in range(n_trees):
        side = rng.choice([-1, 1])
        b.tree(
            rng,
            side * rng.uniform(W2 * 0.55, W2 + 8),
            rng.uniform(-5, depth + 10),
            rng.uniform(7, 12),
            rng.uniform(4, 7),
        )
    for _ in range(max(3, n_trees // 3)):
        b.tree(
            rng,
            rng.uniform(-W2, W2),
            rng.uniform(depth + 3, depth + 15),
            rng.uniform(8, 13),
            rng.uniform(5, 7),
        )
    for _ in range(int(width / 8)):
        b.lamp(rng.uniform(-W2 + 3, W2 - 3), rng.uniform(4, depth - 10), None, head, height=4.0, rng=rng)
    for _ in range(int(width / 18)):
        b.sign(rng, rng.uniform(-W2 + 3, W2 - 3), rng.uniform(4, depth - 10))
    b.crowd_area = (-0.35 * width, 0.35 * width, -12.0, 4.0)
    b.people_area = (-W2 + 5, W2 - 5, -12.0, depth - 9)
    b.n_people = n_people


def build_scene(name: str, seed: int) -> SceneBuilder:
    """Geometry, textures and crowd areas of scene `name` (one of SCENES) for `seed`."""
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}; known scenes: {', '.join(SCENES)}")
    b = SceneBuilder(name=name, seed=int(seed))
    if name == "urban1":
        _urban(b, width=80, depth=40, style0=0, n_people=45)
    elif name == "urban2":
        _urban(b, width=100, depth=34, style0=1, n_people=55)
    elif name == "urban3":
        _urban(b, width=72, depth=48, style0=2, n_people=60)
    elif name == "park1":
        _park(b, width=70, depth=40, stage_w=18, n_trees=14, n_people=50)
    elif name == "park2":
        _park(b, width=84, depth=44, stage_w=22, n_trees=20, n_people=60)
    else:
        _park(b, width=96, depth=50, stage_w=26, n_trees=26, n_people=70)
    return b
