"""Guide cases for a real photo set with ground-truth cameras and a COLMAP model (lund-door), in the
format of the Strecha sets' ``guide-cases/`` (read by ../shared/tools/guide_cases.py and
simulations.real_eval.guide_case_claims).

Each case: Bob's initial view is a crop of photo A, Alice's destination view a crop of photo B
centred on a target pixel. The target is a COLMAP 3D point whose track holds A, B and at least
``min_track - 2`` other photos; its pixel in B is B's observation of it, and the truth in A's
crop is the point projected with A's ground-truth camera (cameras.json) and the model's radial
distortion, kept only when that lies within ``max_obs_px`` of A's own observation. A's crop puts
the truth at least one view width (or height) from its centre and within the photo by half a
view on every side, so that Bob can centre it by re-aiming inside A, as guide_cases.py does.
Sizes: the crops are ``crop_share`` of the photo's width and height (the Strecha cases: 0.4).

    python -m simulations.real_cases SET_DIR OUT_DIR [--cases 12] [--seed 0]

writes OUT_DIR/case_XX/{case.json, initial.jpg, destination.jpg} (never into the repository).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


@dataclass(frozen=True)
class CaseGenConfig:
    cases: int = 12  # cases written
    seed: int = 0  # pair, target and crop choice
    crop_share: float = 0.4  # crop width and height as shares of the photo's (Strecha cases: 614x408 of 1536x1024)
    min_track: int = 3  # photos observing the target in the model (A and B among them)
    max_reproj_px: float = 1.0  # the model's reprojection error of the point
    max_obs_px: float = 2.0  # the truth in A (projected) within this of A's observation
    jpeg_quality: int = 95  # crops as guide_cases.py writes its re-aimed crops


def read_colmap(model: Path) -> tuple[dict[int, str], dict[int, np.ndarray],
                                     list[tuple[np.ndarray, float, list]], float]:
    """COLMAP text model: (image id -> name, image id -> its 2D points (N, 2) px, points
    [(X (3,), reprojection error px, [(image id, point2D index), ...])], radial k of
    SIMPLE_RADIAL (0 for other models))."""
    names: dict[int, str] = {}
    pts2d: dict[int, np.ndarray] = {}
    lines = [ln for ln in (model / "images.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    for head, obs in zip(lines[0::2], lines[1::2], strict=True):
        f = head.split()
        iid = int(f[0])
        names[iid] = f[9]
        v = np.array(obs.split(), float).reshape(-1, 3) if obs.strip() else np.zeros((0, 3))
        pts2d[iid] = v[:, :2]
    points = []
    for ln in (model / "points3D.txt").read_text().splitlines():
        if not ln or ln.startswith("#"):
            continue
        f = ln.split()
        tr = np.array(f[8:], int).reshape(-1, 2)
        points.append((np.array(f[1:4], float), float(f[7]), [(int(a), int(b)) for a, b in tr]))
    k = 0.0
    for ln in (model / "cameras.txt").read_text().splitlines():
        f = ln.split()
        if f and not ln.startswith("#") and f[1] == "SIMPLE_RADIAL":
            k = float(f[7])
    return names, pts2d, points, k


def project(cam: dict, X: np.ndarray, k: float) -> tuple[np.ndarray, float]:
    """X (3,) world -> (pixel (2,) with radial distortion k, depth) by camera ``cam`` (cameras.json entry)."""
    K, R, t = np.asarray(cam["K"], float), np.asarray(cam["R"], float), np.asarray(cam["t"], float)
    Xc = R @ X + t
    xn = Xc[:2] / Xc[2]
    xd = xn * (1.0 + k * float(xn @ xn))
    return K[:2, :2] @ xd + K[:2, 2], float(Xc[2])


def make_guide_cases(set_dir: Path, out: Path, cfg: CaseGenConfig = CaseGenConfig()) -> list[dict]:
    """Write ``cfg.cases`` guide cases of the set in ``set_dir`` (cameras.json, images/,
    colmap_ground_truth/) into ``out``; returns their case.json dicts. Deterministic by seed."""
    set_dir, out = Path(set_dir), Path(out)
    cams = json.loads((set_dir / "cameras.json").read_text())
    img_dir = set_dir / cams.get("image_dir", "images")
    cams = cams["cameras"]
    names, pts2d, points, k = read_colmap(set_dir / "colmap_ground_truth")
    ids = {n: i for i, n in names.items()}
    photos = sorted(n for n in cams if n in ids)
    rng = np.random.default_rng(cfg.seed)
    # the points each (A, B) pair shares, with the model's observations
    good = [p for p in points if p[1] <= cfg.max_reproj_px and len({i for i, _ in p[2]}) >= cfg.min_track]
    cases: list[dict] = []
    used: set[tuple[str, str]] = set()
    tries = 0
    while len(cases) < cfg.cases and tries < 500:
        tries += 1
        a, b = (photos[i] for i in rng.choice(len(photos), 2, replace=False))
        if (a, b) in used:
            continue
        ca, cb = cams[a], cams[b]
        W, H = int(ca["width"]), int(ca["height"])
        w, h = int(round(cfg.crop_share * W)), int(round(cfg.crop_share * H))
        ia, ib = ids[a], ids[b]
        cand = []
        for X, _err, track in good:
            oa = [j for i, j in track if i == ia]
            ob = [j for i, j in track if i == ib]
            if not oa or not ob:
                continue
            pb = pts2d[ib][ob[0]]
            if not (w / 2 <= pb[0] <= cb["width"] - w / 2 and h / 2 <= pb[1] <= cb["height"] - h / 2):
                continue  # Alice centres her view on it
            pa, za = project(ca, X, k)
            if za <= 0 or np.linalg.norm(pa - pts2d[ia][oa[0]]) > cfg.max_obs_px:
                continue
            if not (w / 2 <= pa[0] <= W - w / 2 and h / 2 <= pa[1] <= H - h / 2):
                continue  # Bob can centre it inside A
            cand.append((pb, pa, len({i for i, _ in track})))
        if not cand:
            continue
        pb, pa, nobs = cand[int(rng.integers(len(cand)))]
        placed = None
        for _ in range(60):  # A's crop: the truth at least a view width (or height) from its centre
            x0, y0 = int(rng.integers(0, W - w + 1)), int(rng.integers(0, H - h + 1))
            if abs(pa[0] - (x0 + w / 2)) >= w or abs(pa[1] - (y0 + h / 2)) >= h:
                placed = (x0, y0)
                break
        if placed is None:
            continue
        used.add((a, b))
        xb, yb = int(round(pb[0] - w / 2)), int(round(pb[1] - h / 2))
        x0, y0 = placed
        Ka = np.asarray(ca["K"], float).copy()
        Ka[0, 2] -= x0
        Ka[1, 2] -= y0
        case = {"initial_photo": a, "destination_photo": b, "store": None,
                "target": [float(pb[0] - xb), float(pb[1] - yb)],
                "truth": [float(pa[0] - x0), float(pa[1] - y0)],
                "initial_size": [w, h], "initial_K": Ka.tolist(), "observations": int(nobs)}
        d = out / f"case_{len(cases):02d}"
        d.mkdir(parents=True, exist_ok=True)
        A, B = cv2.imread(str(img_dir / a)), cv2.imread(str(img_dir / b))
        q = [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality]
        cv2.imwrite(str(d / "initial.jpg"), A[y0:y0 + h, x0:x0 + w], q)
        cv2.imwrite(str(d / "destination.jpg"), B[yb:yb + h, xb:xb + w], q)
        (d / "case.json").write_text(json.dumps(case, indent=1))
        cases.append(case)
    return cases


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="guide cases from a set with cameras.json and a COLMAP model")
    ap.add_argument("set_dir", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--cases", type=int, default=CaseGenConfig.cases)
    ap.add_argument("--seed", type=int, default=CaseGenConfig.seed)
    args = ap.parse_args()
    made = make_guide_cases(args.set_dir, args.out, CaseGenConfig(cases=args.cases, seed=args.seed))
    for i, c in enumerate(made):
        print(f"case_{i:02d}: {c['initial_photo']} -> {c['destination_photo']}, truth "
              f"({c['truth'][0]:.0f}, {c['truth'][1]:.0f}) in {c['initial_size']}, {c['observations']} observations")
