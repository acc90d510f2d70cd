"""Guidance on real photos (herz-jesus-p25): single-step transfer error against ground truth.

Virtual phones cut out of the calibrated photos (a crop keeps K but shifts the principal point, so
ground truth stays exact). For each case: Alice's destination view I_d is a crop of photo B around a
target pixel; P_T is triangulated from B and at least one other photo with the ground-truth cameras
(SIFT matches that pass the ground-truth epipolar test, reprojection under a pixel); Bob's initial
view I^0 is a crop of photo A placed so that P_T's true projection lies at least one view width (or
height) from its centre, so I^0 and I_d do not overlap. The store holds every photo but A. One
guidance step from I^0; figures: the share of answers that are P_T itself, the transfer error in
pixels (and share of the view width) of those, and the share with the right rotation direction
(same rule as ../shared/tools/guide_cases.py: (p - c) . (truth - c) > 0 and the same x side).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from peer.config import FeatureConfig
from peer.features import extract_features, read_image
from peer.geometry.camera import Camera, fundamental_from_cameras
from peer.guidance import GuidanceConfig, GuidanceSession
from simulations.evaluate import GUIDANCE_ERRORS
from simulations.photo_cache import feature_tag, load_features, remove_store_files, save_features
from sofa_store import Store

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RealConfig:
    crop: tuple[int, int] = (640, 360)  # virtual phone view (width, height), pixels of the photo
    initial_photos: tuple[str, ...] = ("0003.jpg", "0012.jpg", "0021.jpg")  # Bob's photos (one store each)
    cases_per_initial: int = 4  # cases per initial photo
    epipolar_px: float = 1.0  # ground-truth epipolar distance for a match to count
    reproj_px: float = 1.0  # reprojection error for a triangulated target to count
    seed: int = 0  # target and crop choice


@dataclass
class RealCase:
    initial_photo: str
    destination_photo: str
    target: tuple[float, float]  # target pixel in I_d (crop pixels)
    truth: tuple[float, float]  # P_T's true projection in I^0 (crop pixels; usually outside it)
    initial_offset: tuple[int, int]  # crop offset of I^0 in photo A
    destination_offset: tuple[int, int]  # crop offset of I_d in photo B
    observations: int  # photos P_T was triangulated from


@dataclass
class RealResult:
    case: int
    status: str
    final: bool
    point: tuple[float, float] | None
    truth: tuple[float, float]
    error_px: float  # |point - truth| when final (inf otherwise)
    error_share: float  # error_px / view width
    right_direction: bool
    seconds: float


def load_cameras(folder: Path) -> tuple[dict[str, Camera], Path]:
    """cameras.json of a photo set -> (name -> Camera, image folder)."""
    folder = Path(folder)
    p = folder / "cameras.json"
    if not p.is_file():
        raise ValueError(f"{p} not found")
    d = json.loads(p.read_text())
    cams = {name: Camera.from_json(c) for name, c in d["cameras"].items()}
    return cams, folder / d.get("image_dir", "images")


def epipolar_distance(F: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Symmetric-free distance (N,) of pb to the epipolar lines F pa (x_b^T F x_a = 0), pixels."""
    ha = np.c_[pa, np.ones(len(pa))]
    hb = np.c_[pb, np.ones(len(pb))]
    lines = ha @ F.T
    return np.abs(np.sum(lines * hb, axis=1)) / np.maximum(np.hypot(lines[:, 0], lines[:, 1]), 1e-12)


def triangulate(cams: list[Camera], pts: list[np.ndarray]) -> np.ndarray:
    """DLT triangulation of one point from >= 2 views: cams, pixels (2,) each -> X (3,)."""
    A = []
    for c, p in zip(cams, pts, strict=True):
        P = c.P
        A.append(p[0] * P[2] - P[0])
        A.append(p[1] * P[2] - P[1])
    _, _, Vt = np.linalg.svd(np.asarray(A))
    X = Vt[-1]
    return X[:3] / X[3]


def _match(fa, fb, ratio: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    m = cv2.BFMatcher(cv2.NORM_L2).knnMatch(fa.descriptors_float(), fb.descriptors_float(), k=2)
    good = [a for a, b in (x for x in m if len(x) == 2) if a.distance < ratio * b.distance]
    ia = np.array([g.queryIdx for g in good], int)
    ib = np.array([g.trainIdx for g in good], int)
    return ia, ib


def make_cases(folder: Path, features: dict, config: RealConfig = RealConfig()) -> list[RealCase]:
    """Non-overlapping virtual-phone cases with triangulated ground truth (deterministic by seed)."""
    cams, _ = load_cameras(folder)
    names = sorted(cams)
    rng = np.random.default_rng(config.seed)
    w, h = config.crop
    cases: list[RealCase] = []
    for a in config.initial_photos:
        if a not in cams:
            raise ValueError(f"initial photo {a} not in {folder}")
        ca = cams[a]
        others = [n for n in names if n != a]
        made, tries = 0, 0
        while made < config.cases_per_initial and tries < 60:
            tries += 1
            b = others[int(rng.integers(len(others)))]
            cb = cams[b]
            # Triangulate candidate targets from B and its best partner C (never A).
            partners = [n for n in others if n != b]
            cand = None
            for c in sorted(partners, key=lambda n: np.linalg.norm(cams[n].center - cb.center))[:3]:
                ib, ic = _match(features[b], features[c])
                if len(ib) < 20:
                    continue
                pb = features[b].keypoints[ib].astype(float)
                pc = features[c].keypoints[ic].astype(float)
                ok = epipolar_distance(fundamental_from_cameras(cb, cams[c]), pb, pc) < config.epipolar_px
                if ok.sum() < 10:
                    continue
                # Alice centres her view on the target: keep keypoints her crop can be centred on.
                centred = ((pb[:, 0] >= w / 2) & (pb[:, 0] <= cb.width - w / 2)
                           & (pb[:, 1] >= h / 2) & (pb[:, 1] <= cb.height - h / 2))
                order = rng.permutation(np.flatnonzero(ok & centred))
                for k in order[:50]:
                    X = triangulate([cb, cams[c]], [pb[k], pc[k]])
                    errs = [np.linalg.norm(cam.project(X[None])[0][0] - p)
                            for cam, p in ((cb, pb[k]), (cams[c], pc[k]))]
                    if max(errs) > config.reproj_px or cb.project(X[None])[1][0] <= 0:
                        continue
                    pa, za = ca.project(X[None])
                    if za[0] <= 0:
                        continue
                    # B's crop around the target, inside B.
                    x0b = int(np.clip(round(pb[k][0] - w / 2), 0, cb.width - w))
                    y0b = int(np.clip(round(pb[k][1] - h / 2), 0, cb.height - h))
                    # A's crop: P_T at least one view width/height from its centre (no overlap).
                    placed = None
                    for _ in range(30):
                        x0a = int(rng.integers(0, ca.width - w + 1))
                        y0a = int(rng.integers(0, ca.height - h + 1))
                        dx = pa[0, 0] - (x0a + w / 2)
                        dy = pa[0, 1] - (y0a + h / 2)
                        if abs(dx) >= w or abs(dy) >= h:
                            placed = (x0a, y0a)
                            break
                    if placed is None:
                        continue
                    cand = RealCase(a, b, (float(pb[k][0] - x0b), float(pb[k][1] - y0b)),
                                    (float(pa[0, 0] - placed[0]), float(pa[0, 1] - placed[1])),
                                    placed, (x0b, y0b), 2)
                    break
                if cand is not None:
                    break
            if cand is not None:
                cases.append(cand)
                made += 1
    return cases


def right_direction(p: np.ndarray | None, truth: np.ndarray, w: int, h: int) -> bool:
    if p is None:
        return False
    c = np.array([w / 2.0, h / 2.0])
    d_gt, d_p = np.asarray(truth) - c, np.asarray(p) - c
    return bool(np.dot(d_gt, d_p) > 0 and np.sign(d_gt[0]) == np.sign(d_p[0]))


def evaluate_real(folder: Path | None = None, out: Path | None = None, config: RealConfig = RealConfig(),
                  progress=None, guidance_config=None) -> dict:
    """Run the cases; returns the figures (and writes real.json in out)."""
    say = progress or (lambda m: None)
    default = Path(__file__).resolve().parents[2] / "shared" / "data" / "herz-jesus-p25"
    folder = Path(folder) if folder else default
    out = Path(out) if out else Path("out/real")
    out.mkdir(parents=True, exist_ok=True)
    cams, img_dir = load_cameras(folder)
    images = {n: read_image(img_dir / n) for n in sorted(cams)}
    feats = {}
    for n, img in images.items():
        cache = out / f"{Path(n).stem}.features-{feature_tag(FeatureConfig())}.npz"
        if cache.is_file():
            feats[n] = load_features(cache)
        else:
            feats[n] = extract_features(img)
            save_features(cache, feats[n])
    cases = make_cases(folder, feats, config)
    say(f"real: {len(cases)} cases on {folder.name}")
    gcfg = guidance_config if guidance_config is not None else GuidanceConfig()
    w, h = config.crop
    results: list[RealResult] = []
    for a in sorted({c.initial_photo for c in cases}):
        db = out / f"store-without-{Path(a).stem}.sqlite"
        remove_store_files(db)
        store = Store(str(db))
        try:
            for n in sorted(cams):
                if n != a:
                    store.add_photo(Path(n).stem, feats[n], K=cams[n].K)
            store.rebuild()
            for i, case in enumerate(cases):
                if case.initial_photo != a:
                    continue
                x0, y0 = case.initial_offset
                I0 = np.ascontiguousarray(images[a][y0 : y0 + h, x0 : x0 + w])
                xb, yb = case.destination_offset
                Id = np.ascontiguousarray(images[case.destination_photo][yb : yb + h, xb : xb + w])
                K0 = cams[a].cropped(x0, y0, w, h).K
                t0 = time.perf_counter()
                try:
                    s = GuidanceSession(store, I0, K0, Id, target=case.target, config=gcfg)
                    r = s.step_result
                    status, final = str(r.status), bool(getattr(r, "final", False))
                    p = None if r.point is None else np.asarray(r.point, float).reshape(2)
                except GUIDANCE_ERRORS as exc:  # a failed case with its reason; the others go on
                    log.warning("real case %d: guidance raised %r", i, exc)
                    status, final, p = f"error:{type(exc).__name__}: {exc}", False, None
                dt = time.perf_counter() - t0
                truth = np.asarray(case.truth)
                err = float(np.linalg.norm(p - truth)) if (p is not None and final) else float("inf")
                res = RealResult(i, status, final, None if p is None else (float(p[0]), float(p[1])),
                                 case.truth, err, err / w, right_direction(p, truth, w, h), dt)
                results.append(res)
                say(f"real case {i} ({a} -> {case.destination_photo}): {status} final={final} "
                    f"error {err:.0f} px, direction {'right' if res.right_direction else 'wrong'}, "
                    f"{dt:.2f} s")
        finally:
            store.close()
    finals = [r.error_px for r in results if r.final and np.isfinite(r.error_px)]
    summary = {
        "set": folder.name,
        "cases": len(results),
        "view": f"{w}x{h}",
        "answered_target": int(sum(r.final for r in results)),
        "median_error_px": float(np.median(finals)) if finals else float("nan"),
        "median_error_share_of_width": float(np.median(finals) / w) if finals else float("nan"),
        "within_10pct_width": int(sum(e <= 0.1 * w for e in finals)),
        "right_direction": int(sum(r.right_direction for r in results)),
        "median_step_seconds": float(np.median([r.seconds for r in results])) if results else float("nan"),
        "statuses": {s: sum(r.status == s for r in results) for s in sorted({r.status for r in results})},
    }
    doc = {"summary": summary, "cases": [asdict(c) for c in cases], "results": [asdict(r) for r in results]}
    (out / "real.json").write_text(json.dumps(doc, indent=1, default=float))
    return summary


# --- the shared guide cases with the session's claims (../shared/tools/guide_cases.py's loop) ----------


@dataclass
class CaseClaims:
    case: str
    answered: bool  # the first step's answer is the target itself
    right_direction: bool  # the first step's point is on the side of the truth (guide_cases.py's rule)
    closed_error_share: float  # |final estimate - truth| / width after the re-aims (inf: no answer)
    outcomes: list[str]  # the session's outcome of each step ("" while it went on)
    false_centred: int  # steps whose session claimed success while the truth is not in the centre region
    unconfirmed_centred: int  # steps that ended "unconfirmed" while the truth is in the centre region
    steps: list[dict] = field(default_factory=list)  # per-step diagnostics (_guide_step)


def _store_db(cases: Path, photos: Path, work: Path, case: dict) -> Path:
    """The case's store as guide_cases.py builds it: `havealook store build` on every photo of the
    set but Bob's own (or the case's store folder); built once per work folder."""
    import subprocess

    store = case["store"] or "all_but_" + case["initial_photo"].rsplit(".", 1)[0]
    src = cases / store
    if not src.is_dir():
        src = work / store
        src.mkdir(exist_ok=True)
        for f in photos.iterdir():
            if f.name != case["initial_photo"] and not (src / f.name).exists():
                (src / f.name).symlink_to(f.resolve())
    db = work / f"{store}.db"
    if not db.exists():
        r = subprocess.run(["havealook", "store", "build", str(src), "--db", str(db), "--json"],
                           capture_output=True, text=True, check=False)
        if r.returncode:
            raise RuntimeError(f"store build failed for {src}: {(r.stderr or r.stdout).strip()[-300:]}")
    return db


def _guide_step(store: Store, dest: np.ndarray, tgt: np.ndarray, img: np.ndarray, truth: np.ndarray,
                w: int, h: int, gcfg, reencode: bool = True,
                truth_in: dict[str, np.ndarray] | None = None) -> tuple[np.ndarray | None, bool, str, bool, dict]:
    """One `havealook guide` step in process on crop ``img`` (BGR; JPEG'd as the tool's crops when
    ``reencode``):
    (point or None, final, the session's outcome or "", the truth (2,) px in the crop's centre region,
    diagnostics: status, error of the point against the truth (share of the width), the supporting
    photos and, with ``truth_in`` (store photo id -> P_T's true pixel there), how far the target's
    location in each of them is from the truth (px), and the confirmation's figures)."""
    from peer.live.overlay import in_centre_region

    frame = img
    if reencode:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        frame = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else img
    s = GuidanceSession(store, frame, None, dest, tgt, config=gcfg)
    r = s.step_result
    point = None if r.point is None else np.asarray(r.point, float)
    diag: dict = {"status": str(r.status), "final": bool(r.final),
                  "error_w": None if point is None else round(float(np.linalg.norm(point - truth)) / w, 4),
                  "support": list(r.support), "sigma_px": round(float(r.sigma_px), 1)
                  if np.isfinite(r.sigma_px) else None}
    if truth_in:
        pts = s._carrier.points()
        hops = {p: hh for p, (_loc, hh) in s._carrier.located.items()}
        diag["support_err_px"] = {p: [round(float(np.linalg.norm(np.asarray(pts[p][0]) - truth_in[p])), 1), hops.get(p)]
                                  for p in r.support if p in pts and p in truth_in}
        diag["held_err_px"] = {p: round(float(np.linalg.norm(np.asarray(v[0]) - truth_in[p])), 1)
                               for p, v in sorted(pts.items()) if p in truth_in}
    if "confirm" in r.extra:
        diag["confirm"] = r.extra["confirm"]
        cp = r.extra["confirm"].get("point")
        if cp is not None:  # the evidence's own location of the target, checked by ground truth
            diag["confirm_err_px"] = round(float(np.linalg.norm(np.asarray(cp, float) - truth)), 1)
    return point, bool(r.final), str(s.outcome or ""), in_centre_region(truth, w, h), diag


def _run_case(name: str, store: Store, dest: np.ndarray, tgt: np.ndarray, gt: np.ndarray, off: np.ndarray,
              A: np.ndarray, first: np.ndarray, size: tuple[int, int], gcfg, reaims: int,
              truth_in: dict[str, np.ndarray] | None = None) -> CaseClaims:
    """One guide case: the step from Bob's crop ``first`` (at ``off`` in his photo A), then up to
    ``reaims`` crops of A centred on each answer. ``gt``: the truth in the first crop's pixels."""
    w, h = size
    outcomes: list[str] = []
    steps: list[dict] = []
    false_c = unconf_c = 0
    answered = right = False
    est = None
    o = off
    img = first
    for k in range(reaims + 1):
        point, final, outcome, centred, diag = _guide_step(store, dest, tgt, img, gt + off - o, w, h, gcfg,
                                                           reencode=k > 0, truth_in=truth_in)
        outcomes.append(outcome)
        steps.append(dict(diag, outcome=outcome, truth_centred=bool(centred), offset=[int(o[0]), int(o[1])],
                          point=None if point is None else [round(float(v), 1) for v in point],
                          truth=[round(float(v), 1) for v in gt + off - o]))
        false_c += int(outcome == "success" and not centred)
        unconf_c += int(outcome == "unconfirmed" and centred)
        if k == 0:
            answered = bool(point is not None and final)
            right = bool(point is not None and right_direction(point, gt, w, h))
        if point is None:
            break
        est = point + o
        if k == reaims:
            break
        o = np.array([int(np.clip(est[0] - w / 2, 0, A.shape[1] - w)), int(np.clip(est[1] - h / 2, 0, A.shape[0] - h))],
                     float)
        img = np.ascontiguousarray(A[int(o[1]):int(o[1]) + h, int(o[0]):int(o[0]) + w])
    err = float("inf") if est is None else float(np.linalg.norm(est - (gt + off)) / w)
    return CaseClaims(name, answered, right, err, outcomes, false_c, unconf_c, steps)


def _truth_in_photos(photos: Path, case: dict, folder: Path, truth_a: np.ndarray, tgt: np.ndarray,
                     cams: dict[str, Camera] | None) -> dict[str, np.ndarray] | None:
    """Store photo id (file stem) -> P_T's true pixel (2,) there (diagnostics only; not occlusion
    aware): P_T triangulated from its truth in Bob's photo A (``truth_a``, px of A) and the target in
    Alice's photo B (her crop found in B by template matching), with the set's cameras.json."""
    if cams is None or case["initial_photo"] not in cams or case["destination_photo"] not in cams:
        return None
    B = cv2.imread(str(photos / case["destination_photo"]))
    crop = cv2.imread(str(folder / "destination.jpg"))
    ob = np.array(cv2.minMaxLoc(cv2.matchTemplate(B, crop, cv2.TM_SQDIFF))[2], float)
    X = triangulate([cams[case["initial_photo"]], cams[case["destination_photo"]]], [truth_a, tgt + ob])
    out = {}
    for n, cam in cams.items():
        px, z = cam.project(X[None])
        if z[0] > 0:
            out[Path(n).stem] = px[0]
    return out


def guide_case_claims(cases: Path, photos: Path, work: Path, guidance_config=None, progress=None,
                      reaims: int = 4, only: set[str] | None = None) -> dict:
    """The shared guide cases (``cases``/case_*/, photos of the set in ``photos``) run the way
    ../shared/tools/guide_cases.py runs them (one step from Bob's crop, then up to ``reaims``
    crops of his photo centred on each answer, each a new session as `havealook guide` makes one),
    in process, recording each session's outcome: how often it claimed success ("centred") while
    the true projection is outside the centre region of that crop (false centred), and how often
    it said "unconfirmed" while the truth is inside. Returns the figures; writes claims.json in work."""
    say = progress or (lambda m: None)
    cases, photos, work = Path(cases), Path(photos), Path(work)
    work.mkdir(parents=True, exist_ok=True)
    gcfg = guidance_config if guidance_config is not None else GuidanceConfig()
    rows: list[CaseClaims] = []
    stores: dict[Path, Store] = {}
    cams = load_cameras(photos.parent)[0] if (photos.parent / "cameras.json").is_file() else None
    try:
        for c in sorted(cases.glob("case_*")):
            if only and c.name not in only:
                continue
            case = json.loads((c / "case.json").read_text())
            w, h = case["initial_size"]
            gt, tgt = np.array(case["truth"], float), np.array(case["target"], float)
            db = _store_db(cases, photos, work, case)
            if db not in stores:
                stores[db] = Store(str(db))
            store = stores[db]
            dest = read_image(c / "destination.jpg")
            A = cv2.imread(str(photos / case["initial_photo"]))
            first = read_image(c / "initial.jpg")
            off = np.array(cv2.minMaxLoc(cv2.matchTemplate(A, first, cv2.TM_SQDIFF))[2], float)
            truth_in = _truth_in_photos(photos, case, c, gt + off, tgt, cams)
            row = _run_case(c.name, store, dest, tgt, gt, off, A, first, (w, h), gcfg, reaims, truth_in)
            rows.append(row)
            say(f"{cases.parent.name} {c.name}: answered {row.answered}, direction "
                f"{'right' if row.right_direction else 'wrong'}, closed loop {row.closed_error_share:.3f} W, "
                f"outcomes {row.outcomes}, false centred {row.false_centred}, "
                f"unconfirmed centred {row.unconfirmed_centred}")
    finally:
        for st in stores.values():
            st.close()
    summary = {
        "set": cases.parent.name, "cases": len(rows),
        "answered": sum(r.answered for r in rows), "right_direction": sum(r.right_direction for r in rows),
        "closed_within_10pct": sum(r.closed_error_share <= 0.1 for r in rows),
        "steps": sum(len(r.outcomes) for r in rows),
        "claimed_centred": sum(o == "success" for r in rows for o in r.outcomes),
        "false_centred": sum(r.false_centred for r in rows),
        "unconfirmed": sum(o == "unconfirmed" for r in rows for o in r.outcomes),
        "unconfirmed_centred": sum(r.unconfirmed_centred for r in rows),
        "cases_with_false_centred": sum(r.false_centred > 0 for r in rows),
    }
    (work / "claims.json").write_text(json.dumps({"summary": summary, "cases": [asdict(r) for r in rows]},
                                                 indent=1, default=float))
    return summary


if __name__ == "__main__":  # python -m simulations.real_eval CASES_DIR PHOTOS_DIR WORK_DIR
    import sys

    logging.basicConfig(level=logging.WARNING)
    if len(sys.argv) not in (4, 5):
        sys.exit("usage: python -m simulations.real_eval CASES_DIR PHOTOS_DIR WORK_DIR [case_00,case_03]")
    print(json.dumps(guide_case_claims(*map(Path, sys.argv[1:4]),
                                       progress=lambda m: print(m, file=sys.stderr, flush=True),
                                       only=set(sys.argv[4].split(",")) if len(sys.argv) == 5 else None)))
