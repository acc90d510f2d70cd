"""A vectorised renderer of textured rectangles: camera -> image, depth, 3D point behind every pixel.

The scene is a list of planar rectangles ("quads"), each with a texture (BGRA, alpha tested, so
tree canopies have holes). Rendering draws quad by quad inside its projected bounding box:
the texture comes from one ``cv2.warpPerspective`` of the pre-filtered mip level that fits the
quad's footprint (no aliasing), and the inverse depth, which is affine in the pixel coordinates
for a plane, decides visibility against an inverse-depth buffer. Large quads are cut into tiles
so each tile picks its own mip level. ``ray_cast`` intersects arbitrary rays with the same quads
analytically (an independent path, used for ground truth and to test the renderer).

Conventions: pixel (x, y) has its centre at integer coordinates (OpenCV); cameras follow
peer.geometry.camera (x_pix ~ K (R X + t)); depth is the camera-frame z in world units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import cv2
import numpy as np

from peer.geometry.camera import Camera
from simulations.textures import sky_colour

NEAR = 0.05  # metres: nothing closer than this to the camera is drawn


@dataclass
class QuadSet:
    """Rectangles in the world; arrays with one row per quad (Q rows).

    origin: (Q, 3) world position of texel (region x0, y0), the top-left corner.
    u: (Q, 3) world vector along the texture's x over the region's width (metres).
    v: (Q, 3) world vector along the texture's y over the region's height (u is perpendicular to v).
    tex: (Q,) int index into the texture list.
    region: (Q, 4) float texel rectangle (x0, y0, x1, y1) of level 0 covered by the quad.
    shade: (Q,) float brightness factor (sun and ambient light), constant per quad.
    two_sided: (Q,) bool; one-sided quads are seen only from the side where u x v points away.
    parent: (Q,) int id of the surface the quad belongs to (tiles of one surface share it).
    """

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    tex: np.ndarray
    region: np.ndarray
    shade: np.ndarray
    two_sided: np.ndarray
    parent: np.ndarray

    def __len__(self) -> int:
        return len(self.tex)

    @staticmethod
    def empty() -> QuadSet:
        return QuadSet(
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            np.zeros(0, int),
            np.zeros((0, 4)),
            np.zeros(0),
            np.zeros(0, bool),
            np.zeros(0, int),
        )

    @staticmethod
    def concat(parts: list[QuadSet]) -> QuadSet:
        parts = [p for p in parts if len(p)]
        if not parts:
            return QuadSet.empty()
        return QuadSet(
            *(
                np.concatenate([getattr(p, f) for p in parts])
                for f in ("origin", "u", "v", "tex", "region", "shade", "two_sided", "parent")
            )
        )


class QuadBuilder:
    """Collects quads; ``add`` tiles a large rectangle so each tile can pick its own mip level."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []
        self.n_surfaces = 0

    def add(
        self,
        origin,
        u,
        v,
        tex: int,
        tex_size: tuple[int, int],
        shade: float = 1.0,
        two_sided: bool = False,
        tile_m: float = 6.0,
        region: tuple[float, float, float, float] | None = None,
        parent: int | None = None,
    ) -> int:
        """Add rectangle origin + a u + b v (a, b in [0, 1]) showing texture tex (size (w, h) texels).

        Returns the surface id. tile_m: largest tile side in metres.
        """
        origin, u, v = (np.asarray(a, float) for a in (origin, u, v))
        x0, y0, x1, y1 = region if region is not None else (0.0, 0.0, float(tex_size[0]), float(tex_size[1]))
        nu = max(1, int(np.ceil(np.linalg.norm(u) / tile_m)))
        nv = max(1, int(np.ceil(np.linalg.norm(v) / tile_m)))
        sid = self.n_surfaces if parent is None else parent
        if parent is None:
            self.n_surfaces += 1
        for i in range(nu):
            for j in range(nv):
                a0, a1, b0, b1 = i / nu, (i + 1) / nu, j / nv, (j + 1) / nv
                self.rows.append(
                    (
                        origin + a0 * u + b0 * v,
                        (a1 - a0) * u,
                        (b1 - b0) * v,
                        tex,
                        (x0 + a0 * (x1 - x0), y0 + b0 * (y1 - y0), x0 + a1 * (x1 - x0), y0 + b1 * (y1 - y0)),
                        shade,
                        two_sided,
                        sid,
                    )
                )
        return sid

    def build(self) -> QuadSet:
        if not self.rows:
            return QuadSet.empty()
        cols = list(zip(*self.rows, strict=True))
        return QuadSet(
            np.array(cols[0], float),
            np.array(cols[1], float),
            np.array(cols[2], float),
            np.array(cols[3], int),
            np.array(cols[4], float),
            np.array(cols[5], float),
            np.array(cols[6], bool),
            np.array(cols[7], int),
        )


@dataclass
class Frame:
    """Raw render before shading and photometric effects.

    colour: (H, W, 3) uint8 BGR texture colour (black where nothing was hit). inv_depth: (H, W)
    float32, 0 where the ray hits nothing (sky). quad: (H, W) int32 quad index, -1 for sky.
    """

    camera: Camera
    colour: np.ndarray
    inv_depth: np.ndarray
    quad: np.ndarray
    shade: np.ndarray  # (H, W) uint8 per-quad shade x 255 (0 for sky)


@dataclass
class Render:
    """What a camera sees. image: (H, W, 3) uint8 BGR; depth: (H, W) float32 camera-frame z in
    metres (inf for sky); points: (H, W, 3) float32 world point behind each pixel (NaN for sky);
    surface: (H, W) int32 surface id (-1 sky)."""

    camera: Camera
    image: np.ndarray
    depth: np.ndarray
    quad: np.ndarray = field(repr=False)  # (H, W) int32 index of the quad drawn at each pixel, -1 sky
    parents: np.ndarray = field(repr=False)  # (Q,) surface id of each quad

    @cached_property
    def surface(self) -> np.ndarray:
        return np.r_[self.parents, -1].astype(np.int32)[self.quad]

    @cached_property
    def points(self) -> np.ndarray:
        return points_from_depth(self.camera, self.depth)


def pixel_rays_cam(camera: Camera) -> np.ndarray:
    """K^-1 [x, y, 1] for every pixel, (H, W, 3) float32 (camera frame, z = 1)."""
    Kinv = np.linalg.inv(camera.K)
    xs = np.arange(camera.width, dtype=np.float32)
    ys = np.arange(camera.height, dtype=np.float32)
    d = np.empty((camera.height, camera.width, 3), np.float32)
    d[..., 0] = Kinv[0, 0] * xs[None, :] + Kinv[0, 1] * ys[:, None] + Kinv[0, 2]
    d[..., 1] = Kinv[1, 1] * ys[:, None] + Kinv[1, 2]
    d[..., 2] = 1.0
    return d


def points_from_depth(camera: Camera, depth: np.ndarray) -> np.ndarray:
    """World points (H, W, 3) float32 from camera-frame depth (H, W); NaN where depth is not finite."""
    d = pixel_rays_cam(camera)
    z = np.where(np.isfinite(depth), depth, np.nan).astype(np.float32)
    Xc = d * z[..., None]
    Xw = (Xc - np.asarray(camera.t, np.float32).reshape(1, 1, 3)) @ np.asarray(camera.R, np.float32)
    return Xw.astype(np.float32)


@lru_cache(maxsize=4)
def _pixel_grids(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """x and y coordinate of every pixel, (H, W) float32 each (read-only, cached)."""
    x, y = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    x.flags.writeable = False
    y.flags.writeable = False
    return x, y


def _compare_scalar(a: np.ndarray, v: float, op: int) -> np.ndarray:
    """cv2.compare of (h, w) ``a`` with the scalar ``v``: a 0/255 uint8 mask of a's shape.

    OpenCV takes a one-element array for a scalar too: for a 1x1 ``a`` it answered a (4, 1) mask
    (a one-pixel quad crashed the renderer's copyTo), so there the scalar is an array of a's shape."""
    if a.size == 1:
        return cv2.compare(a, np.full(a.shape, v, a.dtype), op)
    return cv2.compare(a, v, op)


def _clip_near(P: np.ndarray, near: float) -> np.ndarray:
    """Clip a convex polygon (N, 3) in camera coordinates to z >= near (Sutherland-Hodgman)."""
    out = []
    n = len(P)
    for i in range(n):
        a, b = P[i], P[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def _major_scale(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Largest singular value of the Jacobian of homographies H (Q, 3, 3) at image points p (Q, M, 2)."""
    w = H[:, None, 2, 0] * p[..., 0] + H[:, None, 2, 1] * p[..., 1] + H[:, None, 2, 2]
    qx = (H[:, None, 0, 0] * p[..., 0] + H[:, None, 0, 1] * p[..., 1] + H[:, None, 0, 2]) / w
    qy = (H[:, None, 1, 0] * p[..., 0] + H[:, None, 1, 1] * p[..., 1] + H[:, None, 1, 2]) / w
    a = (H[:, None, 0, 0] - qx * H[:, None, 2, 0]) / w
    b = (H[:, None, 0, 1] - qx * H[:, None, 2, 1]) / w
    c = (H[:, None, 1, 0] - qy * H[:, None, 2, 0]) / w
    d = (H[:, None, 1, 1] - qy * H[:, None, 2, 1]) / w
    S = a * a + b * b + c * c + d * d
    det = a * d - b * c
    return np.sqrt(np.maximum((S + np.sqrt(np.maximum(S * S - 4 * det * det, 0))) / 2, 0))


MIP_BIAS = 0.4  # log2 units added to the footprint before rounding to a mip level: no texture moire


def render_quads(camera: Camera, quads: QuadSet, textures: list[list[np.ndarray]], mip_bias: float = MIP_BIAS) -> Frame:
    """Draw quads seen by camera. textures: per texture id its mip pyramid (list of BGRA levels).

    Returns a Frame: unshaded texture colour (uint8), inverse depth, quad index per pixel (-1: sky).
    """
    Wd, Hd = int(camera.width), int(camera.height)
    K, R, t = np.asarray(camera.K, float), np.asarray(camera.R, float), np.asarray(camera.t, float).reshape(3)
    colour = np.zeros((Hd, Wd, 4), np.uint8)  # BGRA while drawing: 4-channel masked copies are fast
    ibuf = np.zeros((Hd, Wd), np.float32)
    qbuf = np.full((Hd, Wd), -1, np.int32)
    sbuf = np.zeros((Hd, Wd), np.uint8)
    if not len(quads):
        return Frame(camera, colour[..., :3].copy(), ibuf, qbuf, sbuf)
    o_c = quads.origin @ R.T + t
    u_c = quads.u @ R.T
    v_c = quads.v @ R.T
    n_c = np.cross(u_c, v_c)
    dq = np.einsum("ij,ij->i", o_c, n_c)
    corners = np.stack([o_c, o_c + u_c, o_c + u_c + v_c, o_c + v_c], 1)  # (Q, 4, 3)
    zmin = corners[..., 2].min(1)
    zmax = corners[..., 2].max(1)
    keep = ((dq > 0) | quads.two_sided) & (zmax > NEAR) & (np.abs(dq) > 1e-12)
    # frustum test on the corners (only for quads fully in front; the others are clipped below)
    with np.errstate(divide="ignore", invalid="ignore"):
        pc = corners @ K.T
        pp = pc[..., :2] / pc[..., 2:3]  # (Q, 4, 2)
    front = zmin >= NEAR
    bx0 = np.floor(pp[..., 0].min(1))
    bx1 = np.ceil(pp[..., 0].max(1)) + 1
    by0 = np.floor(pp[..., 1].min(1))
    by1 = np.ceil(pp[..., 1].max(1)) + 1
    off = front & ((bx1 <= 0) | (bx0 >= Wd) | (by1 <= 0) | (by0 >= Hd))
    keep &= ~off
    idx = np.flatnonzero(keep)
    if not len(idx):
        return Frame(camera, colour[..., :3].copy(), ibuf, qbuf, sbuf)
    # texel (level 0) -> image homographies and their inverses, batched
    reg = quads.region[idx]
    sw = (reg[:, 2] - reg[:, 0])[:, None]
    sh = (reg[:, 3] - reg[:, 1])[:, None]
    uc, vc, oc = u_c[idx] / sw, v_c[idx] / sh, o_c[idx]
    # texel centres are at integer coordinates, so the quad spans texels [x0 - 0.5, x1 - 0.5]
    A = np.stack([uc, vc, oc + (0.5 - reg[:, :1]) * uc + (0.5 - reg[:, 1:2]) * vc], 2)  # columns
    H_i2t = np.linalg.inv(K[None] @ A)
    # inverse depth of each plane is affine in the pixel: 1/z = (K^-T n) . p / (n . o)
    G = np.linalg.solve(K.T, n_c[idx].T).T / dq[idx, None]
    # front to back: nearer quads fill the buffer first
    order = np.argsort(zmin[idx], kind="stable")
    xgrid, ygrid = _pixel_grids(Wd, Hd)
    qconst = np.empty((Hd, Wd), np.int32)
    sconst = np.empty((Hd, Wd), np.uint8)
    shade_u8 = np.clip(np.round(quads.shade * 255), 1, 255).astype(np.uint8)
    ppc = np.stack([np.clip(pp[idx, :, 0], 0, Wd - 1), np.clip(pp[idx, :, 1], 0, Hd - 1)], -1)
    scales = np.median(_major_scale(H_i2t, ppc), axis=1)
    for k in order:
        q = idx[k]
        if front[q]:
            x0, x1, y0, y1 = (
                int(max(bx0[q], 0)),
                int(min(bx1[q], Wd)),
                int(max(by0[q], 0)),
                int(min(by1[q], Hd)),
            )
            scale = scales[k]
        else:
            poly = _clip_near(corners[q], NEAR)
            if len(poly) < 3:
                continue
            pq = poly @ K.T
            pq = pq[:, :2] / pq[:, 2:3]
            x0 = max(0, int(np.floor(pq[:, 0].min())))
            x1 = min(Wd, int(np.ceil(pq[:, 0].max())) + 1)
            y0 = max(0, int(np.floor(pq[:, 1].min())))
            y1 = min(Hd, int(np.ceil(pq[:, 1].max())) + 1)
            pcl = np.stack([np.clip(pq[:, 0], 0, Wd - 1), np.clip(pq[:, 1], 0, Hd - 1)], -1)
            scale = float(np.median(_major_scale(H_i2t[k : k + 1], pcl[None])))
        if x1 <= x0 or y1 <= y0:
            continue
        pyr = textures[quads.tex[q]]
        level = int(min(max(round(math.log2(max(float(scale), 1e-6)) + mip_bias), 0), len(pyr) - 1))
        tex = pyr[level]
        f = 2.0**-level
        rx0, ry0, rx1, ry1 = reg[k]
        th, tw = tex.shape[:2]
        sx0 = max(0, int(rx0 * f) - 2)
        sy0 = max(0, int(ry0 * f) - 2)
        sx1 = min(tw, int(rx1 * f) + 3)
        sy1 = min(th, int(ry1 * f) + 3)
        if sx1 <= sx0 or sy1 <= sy0:
            continue
        Hk = H_i2t[k]
        # bbox pixel -> image pixel -> level-L texel of the slice
        M = np.empty((3, 3))
        M[0] = f * Hk[0] - sx0 * Hk[2]
        M[1] = f * Hk[1] - sy0 * Hk[2]
        M[2] = Hk[2]
        M[:, 2] += M[:, 0] * x0 + M[:, 1] * y0
        warped = cv2.warpPerspective(
            tex[sy0:sy1, sx0:sx1],
            M,
            (x1 - x0, y1 - y0),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        g = G[k]
        invz = cv2.addWeighted(xgrid[y0:y1, x0:x1], float(g[0]), ygrid[y0:y1, x0:x1], float(g[1]), float(g[2]))
        ib = ibuf[y0:y1, x0:x1]
        # masks as 0/255 uint8 with OpenCV (numpy masked copies are ~50x slower here)
        mask = _compare_scalar(cv2.extractChannel(warped, 3), 127, cv2.CMP_GT)
        mask = cv2.bitwise_and(mask, cv2.compare(invz, ib, cv2.CMP_GT))
        if not front[q]:
            mask = cv2.bitwise_and(mask, _compare_scalar(invz, 1.0 / NEAR, cv2.CMP_LT))
        cv2.copyTo(invz, mask, ib)
        cv2.copyTo(warped, mask, colour[y0:y1, x0:x1])
        qsrc = qconst[: y1 - y0, : x1 - x0]
        qsrc.fill(q)
        cv2.copyTo(qsrc, mask, qbuf[y0:y1, x0:x1])
        ssrc = sconst[: y1 - y0, : x1 - x0]
        ssrc.fill(shade_u8[q])
        cv2.copyTo(ssrc, mask, sbuf[y0:y1, x0:x1])
    return Frame(camera=camera, colour=cv2.cvtColor(colour, cv2.COLOR_BGRA2BGR), inv_depth=ibuf, quad=qbuf, shade=sbuf)


def sky_image(camera: Camera, step: int = 8) -> np.ndarray:
    """The smooth sky seen by camera, (H, W, 3) uint8 (computed coarsely and upsampled)."""
    Wd, Hd = int(camera.width), int(camera.height)
    xs = np.arange(0, Wd + step, step, dtype=np.float64)
    ys = np.arange(0, Hd + step, step, dtype=np.float64)
    P = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    d = camera.rays(P)
    col = sky_colour(d[:, 2]).reshape(len(ys), len(xs), 3)
    big = cv2.resize(col, (len(xs) * step, len(ys) * step), interpolation=cv2.INTER_LINEAR)
    return np.clip(big[:Hd, :Wd], 0, 255).astype(np.uint8)


def shade_frame(
    frame: Frame, gain: np.ndarray | float = 1.0, wb: tuple[float, float, float] = (1.0, 1.0, 1.0)
) -> np.ndarray:
    """Final colour (H, W, 3) uint8: texture colour x per-quad shade x gain ((H, W) float32 or scalar)
    x white balance wb (per BGR channel); the smooth sky is drawn where nothing was hit."""
    col = frame.colour
    shade = frame.shade
    sky = cv2.compare(frame.inv_depth, 0.0, cv2.CMP_LE)
    if cv2.countNonZero(sky):
        col = col.copy()
        cv2.copyTo(sky_image(frame.camera), sky, col)
        shade = shade.copy()
        shade[sky > 0] = 255
    if np.isscalar(gain):
        m = shade.astype(np.float32) * np.float32(float(gain) / 255.0)
    else:
        m = cv2.multiply(shade, np.asarray(gain, np.float32), scale=1.0 / 255.0, dtype=cv2.CV_32F)
    chans = [cv2.multiply(c, m, scale=float(w), dtype=cv2.CV_8U) for c, w in zip(cv2.split(col), wb, strict=True)]
    return cv2.merge(chans)


def ray_cast(
    origins: np.ndarray,
    dirs: np.ndarray,
    quads: QuadSet,
    textures: list[list[np.ndarray]],
    chunk: int = 2048,
    alpha_textures: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of rays with the quads (analytic, alpha tested at level 0).

    origins, dirs: (N, 3) world (dirs need not be unit). alpha_textures: (T,) bool, which textures
    have transparent texels (computed when not given). Returns (points (N, 3) with NaN for no hit,
    ray parameter s (N,) with X = o + s d (inf for no hit), quad index (N,) or -1).
    """
    origins = np.atleast_2d(np.asarray(origins, float))
    dirs = np.atleast_2d(np.asarray(dirs, float))
    if len(origins) == 1 and len(dirs) > 1:
        origins = np.repeat(origins, len(dirs), 0)
    N = len(dirs)
    best_s = np.full(N, np.inf)
    best_q = np.full(N, -1, int)
    if len(quads) == 0 or N == 0:
        return np.full((N, 3), np.nan), best_s, best_q
    if alpha_textures is None:
        alpha_textures = texture_has_alpha(textures)
    n = np.cross(quads.u, quads.v)  # (Q, 3)
    uu = np.einsum("ij,ij->i", quads.u, quads.u)
    vv = np.einsum("ij,ij->i", quads.v, quads.v)
    n_o = np.einsum("qj,qj->q", n, quads.origin)
    u_o = np.einsum("qj,qj->q", quads.u, quads.origin)
    v_o = np.einsum("qj,qj->q", quads.v, quads.origin)
    q_alpha = alpha_textures[quads.tex]
    for s0 in range(0, N, chunk):
        o = origins[s0 : s0 + chunk]
        d = dirs[s0 : s0 + chunk]
        nd = _dot3(d, n)  # (n, Q)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (n_o[None, :] - _dot3(o, n)) / nd
            # one-sided quads are hit only from the front (ray direction along u x v)
            ok = (s > 1e-9) & np.isfinite(s) & ((nd > 0) | quads.two_sided[None, :])
            # texture coordinates of the hit, from dot products only (no (n, Q, 3) arrays)
            a = (_dot3(o, quads.u) - u_o[None, :] + s * _dot3(d, quads.u)) / uu
            b = (_dot3(o, quads.v) - v_o[None, :] + s * _dot3(d, quads.v)) / vv
        ok &= (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
        # alpha test, only for quads whose texture has holes
        ii, qq = np.nonzero(ok & q_alpha[None, :])
        if len(ii):
            rx0, ry0, rx1, ry1 = (quads.region[qq, k] for k in range(4))
            tx = rx0 + a[ii, qq] * (rx1 - rx0) - 0.5
            ty = ry0 + b[ii, qq] * (ry1 - ry0) - 0.5
            for tid in np.unique(quads.tex[qq]):
                sel = quads.tex[qq] == tid
                tex0 = textures[tid][0]
                xi = np.clip(np.round(tx[sel]).astype(int), 0, tex0.shape[1] - 1)
                yi = np.clip(np.round(ty[sel]).astype(int), 0, tex0.shape[0] - 1)
                transparent = tex0[yi, xi, 3] <= 127
                ok[ii[sel][transparent], qq[sel][transparent]] = False
        s = np.where(ok, s, np.inf)
        j = np.argmin(s, axis=1)
        sj = s[np.arange(len(s)), j]
        best_s[s0 : s0 + chunk] = sj
        best_q[s0 : s0 + chunk] = np.where(np.isfinite(sj), j, -1)
    pts = origins + np.where(np.isfinite(best_s), best_s, np.nan)[:, None] * dirs
    return pts, best_s, best_q


def _dot3(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A (n, 3) . B (Q, 3) -> (n, Q) without BLAS (K = 3 gains nothing from it; threads only contend)."""
    return A[:, 0:1] * B[None, :, 0] + A[:, 1:2] * B[None, :, 1] + A[:, 2:3] * B[None, :, 2]


def visible_quads(camera: Camera, quads: QuadSet) -> np.ndarray:
    """Indices of quads that can appear in camera's image (facing it, in front, inside the frustum)."""
    if not len(quads):
        return np.zeros(0, int)
    K, R, t = np.asarray(camera.K, float), np.asarray(camera.R, float), np.asarray(camera.t, float).reshape(3)
    o_c = quads.origin @ R.T + t
    u_c = quads.u @ R.T
    v_c = quads.v @ R.T
    dq = np.einsum("ij,ij->i", o_c, np.cross(u_c, v_c))
    corners = np.stack([o_c, o_c + u_c, o_c + u_c + v_c, o_c + v_c], 1)
    z = corners[..., 2]
    keep = ((dq > 0) | quads.two_sided) & (z.max(1) > NEAR)
    front = z.min(1) >= NEAR
    with np.errstate(divide="ignore", invalid="ignore"):
        pc = corners @ K.T
        pp = pc[..., :2] / pc[..., 2:3]
    off = front & (
        (pp[..., 0].max(1) < -1)
        | (pp[..., 0].min(1) > camera.width)
        | (pp[..., 1].max(1) < -1)
        | (pp[..., 1].min(1) > camera.height)
    )
    return np.flatnonzero(keep & ~off)


def subset(quads: QuadSet, idx: np.ndarray) -> QuadSet:
    """The quads at indices idx (keeps their parent surface ids)."""
    return QuadSet(
        *(getattr(quads, f)[idx] for f in ("origin", "u", "v", "tex", "region", "shade", "two_sided", "parent"))
    )


def texture_has_alpha(textures: list[list[np.ndarray]]) -> np.ndarray:
    """(T,) bool: which textures have transparent texels (alpha <= 127) at level 0."""
    return np.array([bool((p[0][..., 3] <= 127).any()) for p in textures], bool)
