"""Procedural, feature-rich textures for the synthetic worlds (no fetched photos).

Every function takes a ``numpy.random.Generator`` and returns a BGRA ``uint8`` array of shape
(H, W, 4) (alpha 255 = opaque). Detail is multi-scale on purpose, so that SIFT finds stable,
distinctive features at every viewing distance: layered value noise (several octaves), random
shapes, text-like marks, and repeated structure (windows, arches, paving) with per-instance
variation, as on real facades. ``mip_pyramid`` pre-filters a texture for anti-aliased sampling.
"""

from __future__ import annotations

import string

import cv2
import numpy as np

_FONTS = (
    cv2.FONT_HERSHEY_SIMPLEX,
    cv2.FONT_HERSHEY_DUPLEX,
    cv2.FONT_HERSHEY_COMPLEX,
    cv2.FONT_HERSHEY_TRIPLEX,
    cv2.FONT_HERSHEY_PLAIN,
)


def value_noise(
    shape: tuple[int, int],
    rng: np.random.Generator,
    octaves: int = 6,
    base_cells: float = 4.0,
    persistence: float = 0.55,
) -> np.ndarray:
    """Layered (fractal) value noise, float32 (H, W) in about [-1, 1].

    base_cells: number of noise cells across the larger side at the coarsest octave; each octave
    doubles it and multiplies the amplitude by ``persistence``. Built coarse to fine (upsample the
    sum by 2, add the next octave), so the cost is about one full-resolution resize.
    """
    h, w = shape
    gh = max(2, int(round(base_cells * h / max(h, w))) + 1)
    gw = max(2, int(round(base_cells * w / max(h, w))) + 1)
    acc = rng.random((gh, gw), dtype=np.float32) * 2 - 1
    amp, total = 1.0, 1.0
    for _ in range(octaves - 1):
        if 2 * acc.shape[0] > h or 2 * acc.shape[1] > w:
            break
        acc = cv2.resize(acc, (2 * acc.shape[1], 2 * acc.shape[0]), interpolation=cv2.INTER_CUBIC)
        amp *= persistence
        total += amp
        acc += amp * (rng.random(acc.shape, dtype=np.float32) * 2 - 1)
    out = cv2.resize(acc, (w, h), interpolation=cv2.INTER_CUBIC)
    return out / np.float32(max(total, 1e-6))


def _colour(rng: np.random.Generator, base: tuple[int, int, int], spread: int) -> tuple[int, int, int]:
    return tuple(int(np.clip(c + rng.integers(-spread, spread + 1), 0, 255)) for c in base)


def _u8(img: np.ndarray) -> np.ndarray:
    """Saturating float -> uint8 (fast)."""
    return cv2.convertScaleAbs(np.maximum(img, 0, dtype=np.float32))


def _rand_text(rng: np.random.Generator, n: int) -> str:
    letters = string.ascii_uppercase + string.digits
    return "".join(letters[i] for i in rng.integers(0, len(letters), n))


def _tint(gray: np.ndarray, colour: tuple[int, int, int], contrast: float) -> np.ndarray:
    """Colour image (H, W, 3) float32 = colour * (1 + contrast * gray)."""
    c = np.asarray(colour, np.float32).reshape(1, 1, 3)
    return c * (1.0 + contrast * gray[..., None])


def _finish(bgr: np.ndarray, alpha: np.ndarray | None = None) -> np.ndarray:
    """BGRA uint8 from a float or uint8 BGR image (saturated) and an optional alpha (default opaque)."""
    if bgr.dtype != np.uint8:
        bgr = cv2.convertScaleAbs(np.maximum(bgr, 0, dtype=np.float32))
    if alpha is None:
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA)
    return cv2.merge([*cv2.split(bgr), alpha])


def scatter_marks(
    img: np.ndarray,
    rng: np.random.Generator,
    n: int,
    size: tuple[int, int],
    palette: list[tuple[int, int, int]] | None = None,
    text: bool = True,
    base: tuple[int, int, int] | None = None,
) -> None:
    """Draw n random ellipses, rectangles, strokes and text-like marks in place on img (H, W, 3) uint8.

    size: (min, max) mark size in texels. These give corners and blobs at many scales. base: a
    material colour; most marks are then darker/lighter shades of it (stains, cracks, tags).
    All random numbers are drawn up front (vectorised); drawing is OpenCV.
    """
    h, w = img.shape[:2]
    if n <= 0 or h == 0 or w == 0:
        return
    lo, hi = max(1, int(size[0])), max(1, int(size[1]))
    xs = rng.integers(0, w, n)
    ys = rng.integers(0, h, n)
    ss = rng.integers(lo, hi + 1, n)
    kinds = rng.integers(0, 5 if text else 4, n)
    ths = rng.choice(np.array([-1, 1, 2, 3]), n)
    f1 = rng.uniform(0.3, 1.0, n)
    f2 = rng.uniform(0.3, 1.5, n)
    angs = rng.uniform(0, 180, n)
    if palette:
        cols = np.array(palette)[rng.integers(0, len(palette), n)]
    else:
        cols = rng.integers(0, 256, (n, 3))
        if base is not None:
            shade = np.asarray(base, float)[None] * rng.uniform(0.35, 1.5, (n, 1)) + rng.integers(-20, 21, (n, 3))
            use = rng.random(n) < 0.8
            cols[use] = np.clip(shade[use], 0, 255).astype(int)
    offs = rng.integers(-1000, 1001, (n, 7, 2)) / 1000.0
    nvert = rng.integers(3, 7, n)
    closed = rng.random(n) < 0.5
    fonts = rng.integers(0, len(_FONTS), n)
    letters = string.ascii_uppercase + string.digits
    chars = rng.integers(0, len(letters), (n, 6))
    nchar = rng.integers(2, 7, n)
    for k in range(n):
        x, y, s = int(xs[k]), int(ys[k]), int(ss[k])
        col = tuple(int(c) for c in cols[k])
        kind = kinds[k]
        th = int(ths[k])
        if kind == 0:
            cv2.ellipse(img, (x, y), (s, max(1, int(s * f1[k]))), float(angs[k]), 0, 360, col, th, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (x, y), (x + s, y + int(s * f2[k])), col, th)
        elif kind == 2:
            pts = (np.array([x, y]) + offs[k, : max(3, nvert[k] - 1)] * s).astype(np.int32)
            cv2.polylines(img, [pts], bool(closed[k]), col, max(1, th), cv2.LINE_AA)
        elif kind == 3:
            pts = (np.array([x, y]) + offs[k, : nvert[k]] * s).astype(np.int32)
            cv2.fillPoly(img, [pts], col, cv2.LINE_AA)
        else:
            scale = s / 22.0
            txt = "".join(letters[c] for c in chars[k, : nchar[k]])
            cv2.putText(img, txt, (x, y), _FONTS[fonts[k]], scale, col, max(1, int(scale * 1.5)), cv2.LINE_AA)


def plaster(
    shape: tuple[int, int], rng: np.random.Generator, colour: tuple[int, int, int], contrast: float = 0.25
) -> np.ndarray:
    """Weathered wall material, float32 (H, W, 3) BGR: layered noise + fine grain + stains."""
    h, w = shape
    n = value_noise(shape, rng, octaves=9, base_cells=max(3.0, w / 300.0), persistence=0.6)
    grain = rng.standard_normal((h, w)).astype(np.float32)
    grain = cv2.GaussianBlur(grain, (0, 0), 0.8)
    img = _tint(n + 0.25 * grain, colour, contrast)
    return img


def bricks(
    shape: tuple[int, int],
    rng: np.random.Generator,
    colour: tuple[int, int, int],
    brick: tuple[int, int],
    mortar: tuple[int, int, int] = (170, 175, 180),
) -> np.ndarray:
    """Brick or stone-block wall, float32 (H, W, 3): per-block colour, mortar lines, noise.

    Built from a one-texel-per-block image scaled up (nearest), joints drawn by slicing, every other
    course shifted by half a block.
    """
    h, w = shape
    bw, bh = max(2, int(brick[0])), max(2, int(brick[1]))
    rows = h // bh + 1
    cols = w // bw + 2
    # mostly brightness variation per block, a little hue variation
    lum = rng.integers(-30, 31, (rows, cols, 1))
    hue = rng.integers(-8, 9, (rows, cols, 3))
    table = np.clip(np.asarray(colour, np.int32) + lum + hue, 0, 255).astype(np.uint8)
    big = np.repeat(np.repeat(table, bh, axis=0), bw, axis=1)  # (rows*bh, cols*bw, 3)
    b5 = big.reshape(rows, bh, cols, bw, 3)
    b5[:, :, :, 0] = mortar
    b5[:, :, :, bw - 1] = mortar
    b5[:, 0] = mortar
    b5[:, bh - 1] = mortar
    b4 = big.reshape(rows, bh, cols * bw, 3)
    b4[1::2] = np.roll(b4[1::2], bw // 2, axis=2)
    img = big[:h, :w].astype(np.float32)
    n = value_noise(shape, rng, octaves=8, base_cells=max(3.0, w / 200.0), persistence=0.6)
    img *= (1.0 + 0.18 * n)[..., None]
    return img


def facade(size_m: tuple[float, float], texel_m: float, rng: np.random.Generator, style: int = 0) -> np.ndarray:
    """A building facade, BGRA (H, W, 4), covering size_m = (width, height) metres at texel_m.

    Repeated windows in floors (with per-window curtains, frames, reflections), ground-floor
    arches or shop fronts with signs, cornices, posters and stains. style picks materials.
    """
    wm, hm = size_m
    w, h = int(round(wm / texel_m)), int(round(hm / texel_m))
    px = 1.0 / texel_m  # texels per metre
    wall_cols = [(150, 180, 205), (120, 150, 190), (175, 185, 190), (110, 130, 160), (140, 165, 175)]
    wall = wall_cols[(style + int(rng.integers(0, 5))) % len(wall_cols)]
    if style % 3 == 1:
        img = bricks((h, w), rng, (60, 80, 150), (int(0.25 * px), int(0.08 * px) + 1))
    elif style % 3 == 2:
        img = bricks((h, w), rng, wall, (int(0.9 * px), int(0.45 * px)), mortar=(120, 125, 130))
    else:
        img = plaster((h, w), rng, wall)
    img = _u8(img)
    floor_h = rng.uniform(3.0, 3.8)
    n_floors = max(1, int(hm / floor_h))
    bay = rng.uniform(2.6, 3.6)  # window spacing, metres
    n_bays = max(1, int(wm / bay))
    win_w, win_h = rng.uniform(1.0, 1.5), rng.uniform(1.4, 2.0)
    frame = tuple(int(v) for v in rng.integers(20, 240, 3))
    shop_palette = [tuple(int(v) for v in rng.integers(0, 256, 3)) for _ in range(8)]
    for f in range(n_floors):
        y_floor = hm - (f + 1) * floor_h  # top of this floor, metres from the top
        if f == 0:
            # ground floor: arches or shop fronts, with signs (text) above
            for b in range(n_bays):
                cx = (b + 0.5) * wm / n_bays
                x0, x1 = int((cx - 0.45 * bay) * px), int((cx + 0.45 * bay) * px)
                y1 = int(hm * px) - 1
                y0 = int((y_floor + 0.5) * px)
                if style % 2 == 0:  # arches
                    r = (x1 - x0) // 2
                    dark = tuple(int(v) for v in rng.integers(15, 60, 3))
                    cv2.rectangle(img, (x0, y0 + r), (x1, y1), dark, -1)
                    cv2.ellipse(img, ((x0 + x1) // 2, y0 + r), (r, r), 0, 180, 360, dark, -1, cv2.LINE_AA)
                    cv2.ellipse(
                        img,
                        ((x0 + x1) // 2, y0 + r),
                        (r, r),
                        0,
                        180,
                        360,
                        frame,
                        max(2, int(0.12 * px)),
                        cv2.LINE_AA,
                    )
                    scatter_marks(img[y0 + r : y1, x0:x1], rng, 6, (int(0.1 * px), int(0.5 * px)), text=False)
                else:  # shop front with a sign
                    glass = tuple(int(v) for v in rng.integers(30, 110, 3))
                    cv2.rectangle(img, (x0, y0 + int(0.8 * px)), (x1, y1), glass, -1)
                    sub = img[y0 + int(0.8 * px) : y1, x0:x1]
                    scatter_marks(sub, rng, 25, (int(0.05 * px), int(0.35 * px)), palette=shop_palette)
                    sign = shop_palette[int(rng.integers(len(shop_palette)))]
                    cv2.rectangle(img, (x0, y0), (x1, y0 + int(0.7 * px)), sign, -1)
                    cv2.putText(
                        img,
                        _rand_text(rng, int(rng.integers(3, 8))),
                        (x0 + int(0.1 * px), y0 + int(0.55 * px)),
                        _FONTS[int(rng.integers(len(_FONTS)))],
                        0.014 * px,
                        (255 - sign[0], 255 - sign[1], 255 - sign[2]),
                        max(1, int(0.03 * px)),
                        cv2.LINE_AA,
                    )
            continue
        # cornice between floors
        yc = int((y_floor + floor_h) * px)
        cv2.rectangle(img, (0, yc - int(0.12 * px)), (w, yc), tuple(int(v * 0.8) for v in wall), -1)
        cv2.line(img, (0, yc - int(0.12 * px)), (w, yc - int(0.12 * px)), (235, 235, 235), max(1, int(0.03 * px)))
        for b in range(n_bays):
            if rng.random() < 0.06:
                continue  # a bay without a window breaks the perfect repetition
            cx = (b + 0.5) * wm / n_bays
            x0, x1 = int((cx - win_w / 2) * px), int((cx + win_w / 2) * px)
            y0 = int((y_floor + 0.7) * px)
            y1 = y0 + int(win_h * px)
            glass = np.array([70, 60, 50]) + rng.integers(-25, 40, 3)
            sub = img[y0:y1, x0:x1]
            if sub.size == 0:
                continue
            # glass with a reflection gradient and noise (sky, other buildings)
            gy = np.linspace(1.2, 0.6, sub.shape[0], dtype=np.float32)[:, None, None]
            refl = value_noise(sub.shape[:2], rng, octaves=4, base_cells=3)[..., None]
            sub[:] = np.clip(glass * gy * (1 + 0.5 * refl), 0, 255).astype(np.uint8)
            kind = rng.random()
            if kind < 0.45:  # curtains
                cc = tuple(int(v) for v in rng.integers(40, 250, 3))
                cw = int(sub.shape[1] * rng.uniform(0.2, 0.5))
                cv2.rectangle(sub, (0, 0), (cw, sub.shape[0]), cc, -1)
                if rng.random() < 0.5:
                    cv2.rectangle(sub, (sub.shape[1] - cw, 0), (sub.shape[1], sub.shape[0]), cc, -1)
            elif kind < 0.6:  # blinds
                for yy in range(0, int(sub.shape[0] * rng.uniform(0.2, 0.9)), max(2, int(0.06 * px))):
                    cv2.line(sub, (0, yy), (sub.shape[1], yy), (200, 200, 200), 1)
            elif kind < 0.75:  # something on the sill (pots, objects)
                scatter_marks(sub[int(sub.shape[0] * 0.6) :], rng, 4, (int(0.05 * px), int(0.2 * px)), text=False)
            th = max(2, int(0.06 * px))
            cv2.rectangle(img, (x0, y0), (x1, y1), frame, th)
            cv2.line(img, ((x0 + x1) // 2, y0), ((x0 + x1) // 2, y1), frame, max(1, th // 2))
            cv2.line(img, (x0, y0 + (y1 - y0) // 3), (x1, y0 + (y1 - y0) // 3), frame, max(1, th // 2))
            # sill and lintel
            cv2.rectangle(img, (x0 - th, y1), (x1 + th, y1 + 2 * th), (200, 205, 210), -1)
            if rng.random() < 0.3:  # balcony railing
                cv2.rectangle(img, (x0 - 3 * th, y1 - int(0.6 * px)), (x1 + 3 * th, y1 + 2 * th), (40, 40, 40), th)
                for xx in range(x0 - 3 * th, x1 + 3 * th, max(3, int(0.12 * px))):
                    cv2.line(img, (xx, y1 - int(0.6 * px)), (xx, y1 + 2 * th), (40, 40, 40), max(1, th // 2))
    # posters, graffiti, stains: distinctive marks breaking the repetition
    scatter_marks(img, rng, int(wm * hm * 0.8), (int(0.05 * px), int(0.6 * px)), base=wall)
    stains = value_noise((h, w), rng, octaves=5, base_cells=wm / 4)
    img = np.clip(img.astype(np.float32) * (1 + 0.12 * stains[..., None]), 0, 255)
    return _finish(img)


def ground(size_m: tuple[float, float], texel_m: float, rng: np.random.Generator, kind: str = "paving") -> np.ndarray:
    """Ground, BGRA (H, W, 4) for size_m = (x extent, y extent) metres: paving stones or grass with paths."""
    wm, hm = size_m
    w, h = int(round(wm / texel_m)), int(round(hm / texel_m))
    px = 1.0 / texel_m
    if kind == "paving":
        img = bricks((h, w), rng, (120, 130, 140), (int(0.6 * px), int(0.4 * px)), mortar=(70, 75, 80))
        img = _u8(img)
        # painted lines, manholes, drain covers
        for _ in range(int(wm * hm / 30)):
            x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
            r = int(rng.uniform(0.3, 0.6) * px)
            cv2.circle(img, (x, y), r, (50, 55, 60), -1, cv2.LINE_AA)
            for k in range(-r, r, max(2, int(0.08 * px))):
                cv2.line(img, (x + k, y - r), (x + k, y + r), (90, 95, 100), 1)
        scatter_marks(img, rng, int(wm * hm * 0.6), (int(0.04 * px), int(0.4 * px)), base=(110, 120, 130))
        n = value_noise((h, w), rng, octaves=5, base_cells=wm / 5)
        img = img.astype(np.float32) * (1 + 0.2 * n[..., None])
    else:
        n = value_noise((h, w), rng, octaves=9, base_cells=wm / 3, persistence=0.65)
        g2 = value_noise((h, w), rng, octaves=6, base_cells=wm / 1.5)
        img = np.empty((h, w, 3), np.float32)
        img[..., 0] = 40 + 25 * n
        img[..., 1] = 120 + 55 * n + 20 * g2
        img[..., 2] = 70 + 35 * g2
        img = _u8(img)
        # gravel paths
        for _ in range(max(2, int(wm / 15))):
            pts = np.c_[rng.uniform(0, w, 4), rng.uniform(0, h, 4)].astype(np.int32)
            cv2.polylines(img, [pts], False, (150, 175, 190), int(rng.uniform(1.5, 3) * px), cv2.LINE_AA)
        # flowers, leaves, stones
        scatter_marks(img, rng, int(wm * hm * 1.5), (int(0.03 * px), int(0.25 * px)), text=False, base=(50, 120, 80))
        img = img.astype(np.float32)
    return _finish(img)


def foliage(
    size_px: tuple[int, int], rng: np.random.Generator, colour: tuple[int, int, int] = (40, 120, 60)
) -> np.ndarray:
    """Tree canopy with holes, BGRA (H, W, 4): many leaf clusters; alpha 0 in the gaps."""
    w, h = size_px
    alpha = np.zeros((h, w), np.uint8)
    img = np.zeros((h, w, 3), np.uint8)
    cx, cy = w / 2, h / 2
    for _ in range(int(w * h / 90)):
        r = rng.uniform(0, 1) ** 0.6
        a = rng.uniform(0, 2 * np.pi)
        x, y = int(cx + r * np.cos(a) * cx * 0.95), int(cy + r * np.sin(a) * cy * 0.95)
        s = int(rng.integers(2, max(3, w // 25)))
        col = _colour(rng, colour, 35)
        cv2.ellipse(img, (x, y), (s, max(1, s // 2)), float(rng.uniform(0, 180)), 0, 360, col, -1, cv2.LINE_AA)
        cv2.ellipse(alpha, (x, y), (s, max(1, s // 2)), float(rng.uniform(0, 180)), 0, 360, 255, -1)
    n = value_noise((h, w), rng, octaves=6, base_cells=6)
    img = img.astype(np.float32) * (1 + 0.4 * n[..., None])
    return _finish(img, alpha)


def bark(size_px: tuple[int, int], rng: np.random.Generator, colour: tuple[int, int, int] = (40, 60, 80)) -> np.ndarray:
    """Tree bark or painted metal (poles), BGRA (H, W, 4): vertical streaks and knots."""
    w, h = size_px
    streak = value_noise((h, max(2, w // 1)), rng, octaves=7, base_cells=8)
    ridge = cv2.resize(
        rng.random((max(2, h // 12), w), dtype=np.float32) * 2 - 1, (w, h), interpolation=cv2.INTER_CUBIC
    )
    img = _tint(0.6 * streak + 0.5 * ridge, colour, 0.5)
    img = _u8(img)
    scatter_marks(img, rng, max(3, w * h // 800), (2, max(3, w // 3)), text=False, base=colour)
    return _finish(img)


def clothing(size_px: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A person's clothes, BGRA (H, W, 4): shirt/trousers colours, stripes or prints, a face at the top."""
    w, h = size_px
    img = np.zeros((h, w, 3), np.uint8)
    shirt = tuple(int(v) for v in rng.integers(0, 256, 3))
    trousers = tuple(int(v) for v in rng.integers(10, 140, 3))
    split = int(h * 0.5)
    img[:split] = shirt
    img[split:] = trousers
    if rng.random() < 0.5:
        for y in range(0, split, max(2, int(rng.integers(3, 10)))):
            cv2.line(img, (0, y), (w, y), tuple(int(v) for v in rng.integers(0, 256, 3)), 1)
    scatter_marks(img[:split], rng, 6, (2, max(3, w // 4)))
    n = value_noise((h, w), rng, octaves=4, base_cells=3)
    return _finish(img.astype(np.float32) * (1 + 0.25 * n[..., None]))


def face(size_px: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A head, BGRA (H, W, 4): skin, hair, eyes."""
    w, h = size_px
    skin = _colour(rng, (110, 150, 200), 50)
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = skin
    hair = tuple(int(v) for v in rng.integers(0, 90, 3))
    img[: int(h * rng.uniform(0.2, 0.45))] = hair
    cv2.circle(img, (w // 3, h // 2), max(1, w // 12), (30, 30, 30), -1)
    cv2.circle(img, (2 * w // 3, h // 2), max(1, w // 12), (30, 30, 30), -1)
    return _finish(img.astype(np.float32))


def poster_wall(size_m: tuple[float, float], texel_m: float, rng: np.random.Generator) -> np.ndarray:
    """A stage backdrop or kiosk side, BGRA: big coloured panels, logos, text, lights."""
    wm, hm = size_m
    w, h = int(round(wm / texel_m)), int(round(hm / texel_m))
    px = 1.0 / texel_m
    img = np.clip(plaster((h, w), rng, tuple(int(v) for v in rng.integers(20, 120, 3)), 0.4), 0, 255).astype(np.uint8)
    palette = [tuple(int(v) for v in rng.integers(0, 256, 3)) for _ in range(10)]
    for _ in range(int(wm * hm / 6)):
        # a poster: its own colour gradient and noise ("a picture"), marks and text in shades of it
        x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
        pw, ph = int(rng.uniform(0.8, 3) * px), int(rng.uniform(0.8, 3) * px)
        sub = img[y0 : y0 + ph, x0 : x0 + pw]
        if sub.shape[0] < 4 or sub.shape[1] < 4:
            continue
        c0 = np.array(palette[int(rng.integers(len(palette)))], np.float32)
        c1 = rng.integers(0, 256, 3).astype(np.float32)
        g = np.linspace(0, 1, sub.shape[1], dtype=np.float32)[None, :, None]
        pic = c0 * (1 - g) + c1 * g
        pic = pic * (1 + 0.35 * value_noise(sub.shape[:2], rng, octaves=6, base_cells=4)[..., None])
        sub[:] = _u8(pic)
        scatter_marks(sub, rng, 14, (int(0.05 * px), int(0.4 * px)), base=tuple(int(v) for v in c0))
    # a row of lights (repeated structure)
    for x in range(int(0.5 * px), w, int(1.2 * px)):
        cv2.circle(img, (x, int(0.4 * px)), int(0.15 * px), (230, 240, 250), -1, cv2.LINE_AA)
        cv2.circle(img, (x, int(0.4 * px)), int(0.2 * px), (20, 20, 20), max(1, int(0.03 * px)), cv2.LINE_AA)
    scatter_marks(img, rng, int(wm * hm * 0.5), (int(0.05 * px), int(0.5 * px)))
    return _finish(img)


def hedge(size_m: tuple[float, float], texel_m: float, rng: np.random.Generator) -> np.ndarray:
    """Hedge or bushes, BGRA: dense leaves, opaque."""
    wm, hm = size_m
    w, h = int(round(wm / texel_m)), int(round(hm / texel_m))
    f = foliage((w, h), rng, (35, 100, 50))
    base = np.clip(_tint(value_noise((h, w), rng, octaves=7, base_cells=wm), (25, 70, 35), 0.5), 0, 255)
    a = f[..., 3:4].astype(np.float32) / 255
    img = f[..., :3] * a + base * (1 - a)
    return _finish(img)


def sky_colour(elevation: np.ndarray) -> np.ndarray:
    """Smooth sky (no features: it is at infinity), BGR float32 (..., 3) for elevation sin in [-1, 1]."""
    e = np.clip(elevation, 0, 1)[..., None].astype(np.float32)
    horizon = np.array([235, 220, 200], np.float32)
    zenith = np.array([200, 140, 80], np.float32)
    return horizon * (1 - e) + zenith * e


def mip_pyramid(tex: np.ndarray, min_side: int = 4) -> list[np.ndarray]:
    """Pre-filtered levels for anti-aliased sampling: level L is 2^-L the size (pyrDown, Gaussian).

    Texel x at level L is texel x * 2^L at level 0 (pyrDown keeps even samples), so geometry stays
    consistent across levels.
    """
    levels = [np.ascontiguousarray(tex)]
    while min(levels[-1].shape[:2]) >= 2 * min_side:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels
