"""The paper's Table 2: guidance through SfM (pycolmap) beside ours on subsets of 20-120 crowd photos.

    python -m simulations.sfm_table --scene urban1 --sizes 20,40,60,80,100,120 --pairs 6 --out DIR

For each subset size n it runs, on the same photos:

* SfM guidance (paper section 3, "a direct way"): pycolmap SIFT extraction, exhaustive matching and
  incremental mapping of the n crowd photos together with Bob's initial views I^0 of all pairs
  (one model serves every pair); P_T is put on I_d's centre ray at the depth where a patch of I_d
  around the target is photo-consistent with the photos sharing the sparse points near it (a
  one-pixel plane sweep over those points' depth range; their median depth when no depth is
  consistent); Bob's camera is turned by the rotation that centres P_T in the recovered I^0 camera;
  success = P_T's true projection falls in the centre region of that view (the same
  region as ours; a perfect user, which favours SfM).
* Ours: SIFT of the n photos, the SOFA store built from them, and each pair in closed loop with the
  simulated user (GuidanceSession as simulations.evaluate runs it); success as in Experiment 1.

Subsets are nested (the n-subset holds the (n-20)-subset), chosen by ground truth to cover the
pairs' neighbourhood: the destinations I_d first, then, round robin over the pairs and over views
along Bob's rotation from I^0 to P_T, the crowd photo that sees most of that view; when no photo
sees the views any more, the rest in a seeded random order. The paper drew random subsets of park3;
random 20-photo subsets of 173 would leave both methods nothing to work with.

Timing: every worker runs in a child process with one thread (OMP/BLAS/OpenCV/COLMAP threads = 1)
under a wall-clock limit (a size that hits it is reported and larger sizes are not tried). Because
subsets are nested, SfM features and matches of the previous size stay in the database: COLMAP's
exhaustive matcher skips pairs already matched, so the time of size n is the sum of the extraction
and matching work done so far (per-image and per-pair work, as from scratch) plus a fresh mapping.
Our SIFT time is counted the same way (per photo, once).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from peer.features import extract_features
from peer.geometry.camera import Camera
from simulations.evaluate import EvalConfig, run_pair
from simulations.ground_truth import judge_direction
from simulations.pairs import Pair, PairConfig, choose_pairs, face_point
from simulations.photo_cache import PhotoCache, photo_id, remove_store_files
from simulations.rotating import RotatingCamera
from simulations.world import SCENES, make_world
from sofa_store import Store, StoreConfig

# pycolmap (the optional `sfm` extra) is imported inside the functions that drive it, so that the
# subset choice, the table and our side run without it (have_pycolmap says whether it is there).

ONE_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
}


@dataclass(frozen=True)
class SfmTableConfig:
    scene: str = "urban1"  # world (paper Table 2: park3)
    sizes: tuple[int, ...] = (20, 40, 60, 80, 100, 120)  # crowd photos per subset (paper: 20-120)
    pairs: int = 6  # initial/destination pairs judged per size (simulations.pairs.choose_pairs)
    seed: int = 0  # world, pair, user and subset seed
    max_features: int = 4000  # SIFT features per photo for COLMAP (= ours, peer.config.FeatureConfig)
    threads: int = 1  # threads of every worker (COLMAP and ours)
    time_limit_s: float = 2400.0  # wall-clock limit of one worker (one size's reconstruction / our runs)
    cache_root: str | None = None  # rendered photos + features (simulations.evaluate.PhotoCache); None: OUT/cache
    path_views: int = 5  # views along Bob's rotation from I^0 to P_T used to choose the subset
    min_view_overlap: float = 0.05  # a photo counts for a path view when it sees this share of it
    near_px: float = 40.0  # sparse points observed this close to I_d's target pixel fix P_T's depth
    far_px: float = 150.0  # ... or, when fewer than min_near_points are that close, the nearest within this
    min_near_points: int = 3  # sparse points needed for P_T's depth
    sweep_patch: int = 7  # half side of the patch compared along the target's ray (px): 15 x 15
    sweep_images: int = 6  # photos compared (those sharing most sparse points near the target)
    sweep_steps: int = 128  # depths tried (uniform in inverse depth)
    sweep_min_ncc: float = 0.5  # below this best score the sweep is not trusted (median depth instead)
    known_intrinsics: bool = True  # give COLMAP the phones' K and keep it fixed (ours gets K too)


# --- subset choice (ground truth) --------------------------------------------------------------


def path_cameras(initial: Camera, X: np.ndarray, k: int) -> list[Camera]:
    """k views of Bob's seat turning from `initial` to face world point X (3,): I^0 first, facing P_T last."""
    faced = face_point(initial, X)
    R_delta = np.asarray(faced.R) @ np.asarray(initial.R).T
    v = Rotation.from_matrix(R_delta).as_rotvec()
    fr = np.linspace(0.0, 1.0, max(int(k), 1)) if k > 1 else np.array([1.0])
    return [initial.rotated(Rotation.from_rotvec(v * f).as_matrix()) for f in fr]


def view_order(k: int) -> list[int]:
    """Order in which path views claim photos: both ends (I^0, facing P_T), then the middle, then the rest."""
    if k <= 2:
        return list(range(k))
    out = [0, k - 1, k // 2]
    out += [i for i in range(k) if i not in out]
    return out


def subset_order(world, pairs, n_photos: int, config: SfmTableConfig) -> list[int]:
    """All crowd photo indices in the order subsets take them (subset n = the first n).

    Destinations first; then round robin over (path view, pair) of the photo seeing most of that view
    (World.overlap >= min_view_overlap); then the rest in a seeded random order.
    """
    cams = world.crowd_cameras(n_photos)
    order: list[int] = []
    for p in pairs:
        if p.destination not in order:
            order.append(int(p.destination))
    ranked: dict[tuple[int, int], list[int]] = {}
    for pi, p in enumerate(pairs):
        for vi, v in enumerate(path_cameras(p.initial, p.target_array, config.path_views)):
            s = np.array([world.overlap(v, c, grid=(16, 9)) for c in cams])
            idx = [int(j) for j in np.argsort(-s, kind="stable") if s[j] >= config.min_view_overlap]
            ranked[(vi, pi)] = idx
    slots = [(vi, pi) for vi in view_order(config.path_views) for pi in range(len(pairs))]
    taken = set(order)
    while True:
        progressed = False
        for key in slots:
            lst = ranked[key]
            while lst and lst[0] in taken:
                lst.pop(0)
            if lst:
                j = lst.pop(0)
                order.append(j)
                taken.add(j)
                progressed = True
        if not progressed:
            break
    rest = [j for j in range(n_photos) if j not in taken]
    rng = np.random.default_rng(config.seed + 2)
    order += [rest[i] for i in rng.permutation(len(rest))]
    return order


# --- SfM guidance (pure geometry on a pycolmap reconstruction) -------------------------------------


def _pose(image) -> tuple[np.ndarray, np.ndarray]:
    """(R (3, 3), t (3,)) world -> camera of a registered pycolmap image."""
    pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
    M = np.asarray(pose.matrix(), float)
    return M[:, :3], M[:, 3]


def model_K(rec, image) -> np.ndarray:
    """K (3, 3) of a pycolmap image's camera in the reconstruction."""
    return np.asarray(rec.cameras[image.camera_id].calibration_matrix(), float)


def _grey(path: Path) -> np.ndarray | None:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    return None if img is None else img.astype(np.float32)


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / den) if den > 1e-6 else -1.0


def sweep_depth(rec, im_d, target_px, depths_near: np.ndarray, point_ids: list[int], image_dir: Path,
                config: SfmTableConfig, exclude: tuple[str, ...] = ()) -> tuple[float | None, dict]:
    """Depth (model units, I_d's camera z) of the target pixel by photo-consistency along its ray.

    A (2h+1)^2 patch of I_d around the target, on a fronto-parallel plane at depth z, is projected into
    the registered photos that share most of the sparse points near the target (point_ids); z sweeps
    inverse-uniformly over [min/2, 2 max] of the nearby sparse depths; the score is the mean NCC of the
    better half of the photos. A one-pixel plane sweep (what an SfM pipeline's dense step would give).
    """
    h = int(config.sweep_patch)
    Kd = model_K(rec, im_d)
    Rd, td = _pose(im_d)
    gd = _grey(Path(image_dir) / im_d.name)
    if gd is None:
        return None, {"note": f"cannot read {im_d.name}"}
    u, v = float(target_px[0]), float(target_px[1])
    ys, xs = np.mgrid[-h:h + 1, -h:h + 1].astype(np.float32)
    ref = cv2.remap(gd, xs + u, ys + v, cv2.INTER_LINEAR)
    pix = np.stack([xs.ravel() + u, ys.ravel() + v, np.ones(xs.size)], 0)
    rays = np.linalg.solve(Kd, pix)  # (3, P), z = 1
    counts: dict[int, int] = {}
    for pid in point_ids:
        for el in rec.points3D[pid].track.elements:
            if el.image_id != im_d.image_id:
                counts[el.image_id] = counts.get(el.image_id, 0) + 1
    others = [rec.images[i] for i, _ in sorted(counts.items(), key=lambda kv: -kv[1])
              if rec.images[i].name not in exclude][: config.sweep_images]
    if not others:
        return None, {"note": "no other photo sees the target's neighbourhood"}
    views = []
    for im in others:
        g = _grey(Path(image_dir) / im.name)
        if g is not None:
            views.append((g, model_K(rec, im), *_pose(im)))
    lo, hi = 0.5 * float(depths_near.min()), 2.0 * float(depths_near.max())
    zs = 1.0 / np.linspace(1.0 / lo, 1.0 / hi, config.sweep_steps)
    scores = []
    for z in zs:
        Xw = Rd.T @ (rays * z - td[:, None])  # (3, P) world points of the patch at depth z
        per = []
        for g, K, R, t in views:
            Xc = R @ Xw + t[:, None]
            if np.any(Xc[2] <= 0):
                continue
            q = K @ Xc
            qx, qy = (q[0] / q[2]).astype(np.float32), (q[1] / q[2]).astype(np.float32)
            if qx.min() < 0 or qy.min() < 0 or qx.max() > g.shape[1] - 1 or qy.max() > g.shape[0] - 1:
                continue
            patch = cv2.remap(g, qx.reshape(xs.shape), qy.reshape(xs.shape), cv2.INTER_LINEAR)
            per.append(_ncc(ref, patch))
        if len(per) < 1:
            scores.append(-np.inf)
            continue
        per = np.sort(per)[::-1]
        scores.append(float(np.mean(per[: max(1, (len(per) + 1) // 2)])))
    scores = np.array(scores)
    if not np.isfinite(scores).any():
        return None, {"note": "the target's patch projects into no photo"}
    k = int(np.argmax(scores))
    return float(zs[k]), {"sweep_score": float(scores[k]), "sweep_views": len(views)}


def target_from_model(rec, dest_name: str, target_px, config: SfmTableConfig = SfmTableConfig(),
                      image_dir: Path | None = None, exclude: tuple[str, ...] = ()
                      ) -> tuple[np.ndarray | None, dict]:
    """P_T (3,) in the model's frame, on I_d's ray through target_px.

    Its depth: with image_dir (the photos), a photo-consistency sweep along the ray (sweep_depth) over
    the depth range of the sparse points I_d observes near the pixel, in the photos that share them
    (names in `exclude` are left out: Bob's views, which may not see P_T); without, or when the sweep
    finds no consistent depth (best NCC < sweep_min_ncc), the median depth of those sparse points.
    Returns (P_T or None, info with 'near_points', 'depth_from', 'note').
    """
    im = rec.find_image_with_name(dest_name)
    if im is None or not im.has_pose:
        return None, {"note": "I_d not registered"}
    R, t = _pose(im)
    xy, depth, ids = [], [], []
    for p2d in im.points2D:
        if p2d.has_point3D():
            X = np.asarray(rec.points3D[p2d.point3D_id].xyz, float)
            z = (R @ X + t)[2]
            if z > 0:
                xy.append(np.asarray(p2d.xy, float))
                depth.append(z)
                ids.append(int(p2d.point3D_id))
    if not xy:
        return None, {"note": "I_d has no 3D points"}
    xy, depth = np.array(xy), np.array(depth)
    d = np.linalg.norm(xy - np.asarray(target_px, float), axis=1)
    near = d <= config.near_px
    if near.sum() < config.min_near_points:
        near = np.zeros(len(d), bool)
        near[np.argsort(d)[: config.min_near_points]] = True
        near &= d <= config.far_px
    if near.sum() < config.min_near_points:
        return None, {"note": f"fewer than {config.min_near_points} 3D points within {config.far_px:.0f} px "
                              f"of the target", "near_points": int(near.sum())}
    z = float(np.median(depth[near]))
    info: dict = {"near_points": int(near.sum()), "median_depth": z, "depth_from": "median", "note": ""}
    if image_dir is not None:
        wide = d <= config.far_px
        zs, sinfo = sweep_depth(rec, im, target_px, depth[wide], [i for i, w in zip(ids, wide, strict=True) if w],
                                Path(image_dir), config, exclude)
        info.update(sinfo)
        if zs is not None and sinfo.get("sweep_score", -1.0) >= config.sweep_min_ncc:
            z = zs
            info.update(sweep_depth=zs, depth_from="sweep")
    ray_cam = np.linalg.solve(model_K(rec, im), np.array([target_px[0], target_px[1], 1.0]))
    X_cam = ray_cam * (z / ray_cam[2])
    P = R.T @ (X_cam - t)
    return P, info


def direction_in_initial(rec, initial_name: str, P: np.ndarray) -> np.ndarray | None:
    """Unit direction (3,) from I^0's recovered centre to P in I^0's camera frame (similarity invariant)."""
    im = rec.find_image_with_name(initial_name)
    if im is None or not im.has_pose:
        return None
    R, t = _pose(im)
    d = R @ np.asarray(P, float) + t
    return d / np.linalg.norm(d)


def best_model_for(models: list, names: tuple[str, str]):
    """The reconstruction holding both images with the most registered images, or None."""
    best = None
    for rec in models:
        ims = [rec.find_image_with_name(n) for n in names]
        if all(i is not None and i.has_pose for i in ims):
            if best is None or rec.num_reg_images() > best.num_reg_images():
                best = rec
    return best


# --- pycolmap reconstruction -----------------------------------------------------------------------


def have_pycolmap() -> bool:
    """Whether the optional pycolmap (the `sfm` extra) can be imported."""
    try:
        import pycolmap  # noqa: F401  (optional dependency: only probed here)
    except ImportError:
        return False
    return True


def reconstruct(workdir: Path, images: dict[str, str], intrinsics: dict[str, np.ndarray] | None,
                config: SfmTableConfig = SfmTableConfig()) -> tuple[list, dict]:
    """Add `images` (name -> file path) to workdir's database, match exhaustively, map afresh.

    intrinsics: name -> K (3, 3), given to COLMAP as fixed PINHOLE cameras (None: COLMAP estimates).
    Images already in the database keep their features and matches (nested subsets). Returns
    (reconstructions sorted by size, times: extract_s/match_s/map_s wall and *_cpu_s process CPU).
    """
    import pycolmap

    workdir = Path(workdir)
    img_dir = workdir / "images"
    img_dir.mkdir(parents=True, exist_ok=True)
    db_path = workdir / "database.db"
    known: set[str] = set()
    if db_path.is_file():
        db = pycolmap.Database.open(str(db_path))
        known = {im.name for im in db.read_all_images()}
        db.close()
    new = [n for n in images if n not in known]
    for n in new:
        dst = img_dir / n
        if not dst.exists():
            os.symlink(os.path.abspath(images[n]), dst)
    th = int(config.threads)
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = th
    ext.sift.max_num_features = int(config.max_features)
    times: dict[str, float] = {}
    w0, c0 = time.perf_counter(), time.process_time()
    groups: dict[tuple, list[str]] = {}
    for n in new:
        key = tuple(np.round(np.asarray(intrinsics[n], float).ravel(), 3)) if intrinsics else ()
        groups.setdefault(key, []).append(n)
    for key, names in groups.items():
        reader = pycolmap.ImageReaderOptions()
        if key:
            K = np.asarray(intrinsics[names[0]], float)
            reader.camera_model = "PINHOLE"
            reader.camera_params = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
        pycolmap.extract_features(db_path, img_dir, image_names=names, camera_mode=pycolmap.CameraMode.PER_IMAGE,
                                  reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu)
    times["extract_s"], times["extract_cpu_s"] = time.perf_counter() - w0, time.process_time() - c0
    w0, c0 = time.perf_counter(), time.process_time()
    mopt = pycolmap.FeatureMatchingOptions()
    mopt.num_threads = th
    ver = pycolmap.TwoViewGeometryOptions()
    ver.ransac.random_seed = int(config.seed)
    pycolmap.match_exhaustive(db_path, matching_options=mopt, verification_options=ver, device=pycolmap.Device.cpu)
    times["match_s"], times["match_cpu_s"] = time.perf_counter() - w0, time.process_time() - c0
    opts = _mapping_options(config, known_intrinsics=bool(intrinsics))
    sparse = workdir / "sparse"
    shutil.rmtree(sparse, ignore_errors=True)
    sparse.mkdir()
    w0, c0 = time.perf_counter(), time.process_time()
    maps = pycolmap.incremental_mapping(db_path, img_dir, sparse, options=opts)
    times["map_s"], times["map_cpu_s"] = time.perf_counter() - w0, time.process_time() - c0
    models = sorted(maps.values(), key=lambda r: -r.num_reg_images())
    return models, times


def _mapping_options(config: SfmTableConfig, known_intrinsics: bool):
    import pycolmap

    th = int(config.threads)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = th
    opts.random_seed = int(config.seed)
    opts.mapper.num_threads = th
    if known_intrinsics:
        # Calibrated phones: keep K fixed, as our guidance uses the known K.
        opts.ba_refine_focal_length = False
        opts.ba_refine_extra_params = False
        opts.ba_refine_principal_point = False
        opts.mapper.abs_pose_refine_focal_length = False
        opts.mapper.abs_pose_refine_extra_params = False
    return opts


def relative_rotation_errors(models: list, cameras: dict[str, Camera]) -> list[float]:
    """Degrees between recovered and true relative rotations R_i R_j^T, image pairs of the largest model."""
    if not models:
        return []
    rec = models[0]
    names = [n for n in cameras if (im := rec.find_image_with_name(n)) is not None and im.has_pose]
    Rs = {n: _pose(rec.find_image_with_name(n))[0] for n in names}
    errs = []
    for a_i, a in enumerate(names):
        for b in names[a_i + 1:]:
            Rr = Rs[a] @ Rs[b].T
            Rt = np.asarray(cameras[a].R) @ np.asarray(cameras[b].R).T
            c = (np.trace(Rr.T @ Rt) - 1) / 2
            errs.append(float(np.degrees(np.arccos(np.clip(c, -1, 1)))))
    return errs


# --- workers (child processes) -----------------------------------------------------------------


def _world_and_pairs(config: SfmTableConfig, out: Path):
    world = make_world(config.scene, seed=config.seed)
    n_all = len(world.crowd_cameras())
    p = out / "pairs.json"
    if p.is_file():
        pairs = [Pair.from_json(d) for d in json.loads(p.read_text())]
    else:
        pairs = choose_pairs(world, config.scene, seed=config.seed, config=PairConfig(n_pairs=config.pairs),
                             n_photos=n_all)
        p.write_text(json.dumps([x.to_json() for x in pairs], indent=1))
    return world, pairs, n_all


def initial_image(world, pair, seed: int) -> np.ndarray:
    """Bob's I^0 exactly as our closed loop captures it (RotatingCamera, same moment, JPEG)."""
    return RotatingCamera(world, pair.initial, seed=seed * 1000 + pair.index).capture()


def sfm_worker(config: SfmTableConfig, out: Path, size: int) -> dict:
    """One size: extend the SfM database, map, judge every pair. Writes out/sfm/size-N.json."""
    cv2.setNumThreads(1)
    world, pairs, n_all = _world_and_pairs(config, out)
    order = json.loads((out / "subset_order.json").read_text())
    cache = PhotoCache(_cache_root(config, out), world, config.scene, config.seed)
    images, Ks = {}, {}
    for j in order[:size]:
        _, cam = cache.image(j)  # renders (and caches) if absent
        images[f"{j:04d}.png"] = str(cache.dir / f"{j:04d}.png")
        Ks[f"{j:04d}.png"] = cam.K
    bob_dir = out / "sfm" / "bob"
    bob_dir.mkdir(parents=True, exist_ok=True)
    for p in pairs:
        f = bob_dir / f"initial{p.index:02d}.png"
        if not f.is_file():
            cv2.imwrite(str(f), initial_image(world, p, config.seed))
        images[f.name] = str(f)
        Ks[f.name] = p.initial.K
    models, times = reconstruct(out / "sfm" / "work", images, Ks if config.known_intrinsics else None, config)
    saved = out / "sfm" / "work" / f"sparse-{size}"
    shutil.rmtree(saved, ignore_errors=True)
    shutil.copytree(out / "sfm" / "work" / "sparse", saved)  # kept: the pairs can be judged again
    return {"size": size, "images": len(images), "bob_views": len(pairs), **judge_pairs(
        models, pairs, [f"{j:04d}.png" for j in order[:size]], out / "sfm" / "work" / "images", config),
        "times": times}


def judge_pairs(models: list, pairs, crowd_names: list[str], image_dir: Path, config: SfmTableConfig) -> dict:
    """SfM guidance for every pair from the reconstructions; registration counts and per-pair rows."""
    def registered(n: str) -> bool:
        return any((im := r.find_image_with_name(n)) is not None and im.has_pose for r in models)

    bob = tuple(f"initial{p.index:02d}.png" for p in pairs)
    reg_crowd = max((sum(1 for n in crowd_names if (im := r.find_image_with_name(n)) is not None and im.has_pose)
                     for r in models), default=0)
    rows = []
    for p in pairs:
        n0, nd = f"initial{p.index:02d}.png", f"{p.destination:04d}.png"
        rec = best_model_for(models, (n0, nd))
        if rec is None:
            reg = [registered(n0), registered(nd)]
            note = ("I^0 and I_d in different models" if all(reg) else
                    "I^0 not registered" if not reg[0] else "I_d not registered")
            rows.append({"pair": p.index, "success": False, "angle_error_deg": float("inf"), "note": note})
            continue
        w0 = time.perf_counter()
        P, info = target_from_model(rec, nd, p.target_pixel_d, config, image_dir=image_dir, exclude=bob)
        d = direction_in_initial(rec, n0, P) if P is not None else None
        guide_s = time.perf_counter() - w0
        ok, err = judge_direction(p.initial, d, p.target_array)
        rows.append({"pair": p.index, "success": bool(ok), "angle_error_deg": err, "guide_s": guide_s, **info})
    return {"models": len(models), "registered_crowd": int(reg_crowd),
            "registered_bob": sum(registered(n) for n in bob),
            "registered_largest": int(models[0].num_reg_images()) if models else 0, "pairs": rows}


def load_models(sparse: Path) -> list:
    """The reconstructions pycolmap wrote under sparse/ (0, 1, ...), largest first."""
    import pycolmap

    models = [pycolmap.Reconstruction(str(d)) for d in sorted(Path(sparse).iterdir()) if d.is_dir()]
    return sorted(models, key=lambda r: -r.num_reg_images())


def remap(out: Path, config: SfmTableConfig, size: int) -> dict:
    """Map `size`'s images again from the nested database (image_names restricts the mapper to them)
    into sparse-N, for a size whose model was not kept; returns the new mapping's times."""
    import pycolmap

    _, pairs, _ = _world_and_pairs(config, out)
    order = json.loads((out / "subset_order.json").read_text())
    work = out / "sfm" / "work"
    names = [f"{j:04d}.png" for j in order[:size]] + [f"initial{p.index:02d}.png" for p in pairs]
    opts = _mapping_options(config, known_intrinsics=config.known_intrinsics)
    opts.image_names = names
    saved = work / f"sparse-{size}"
    shutil.rmtree(saved, ignore_errors=True)
    saved.mkdir()
    w0, c0 = time.perf_counter(), time.process_time()
    pycolmap.incremental_mapping(work / "database.db", work / "images", saved, options=opts)
    return {"remap_s": time.perf_counter() - w0, "remap_cpu_s": time.process_time() - c0}


def rejudge(out: Path, config: SfmTableConfig, size: int) -> bool:
    """Judge the pairs again on the saved model of `size` (times kept); False when it was not saved."""
    res_p = out / "sfm" / f"size-{size}.json"
    saved = out / "sfm" / "work" / f"sparse-{size}"
    if not res_p.is_file() or not saved.is_dir():
        return False
    _, pairs, _ = _world_and_pairs(config, out)
    order = json.loads((out / "subset_order.json").read_text())
    res = json.loads(res_p.read_text())
    res.update(judge_pairs(load_models(saved), pairs, [f"{j:04d}.png" for j in order[:size]],
                           out / "sfm" / "work" / "images", config))
    res_p.write_text(json.dumps(res, indent=1, default=_json_default))
    return True


def _cache_root(config: SfmTableConfig, out: Path) -> Path:
    return Path(config.cache_root) if config.cache_root else Path(out) / "cache"


def ours_worker(config: SfmTableConfig, out: Path, size: int) -> dict:
    """One size: our SIFT (per photo, once over all sizes), store build, closed-loop guidance per pair."""
    cv2.setNumThreads(1)
    world, pairs, n_all = _world_and_pairs(config, out)
    order = json.loads((out / "subset_order.json").read_text())[:size]
    cache = PhotoCache(_cache_root(config, out), world, config.scene, config.seed)
    tpath = out / "ours" / "sift_times.json"
    tpath.parent.mkdir(parents=True, exist_ok=True)
    sift_t = json.loads(tpath.read_text()) if tpath.is_file() else {}
    feats, Ks = [], []
    for j in order:
        img, cam = cache.image(j)
        if str(j) not in sift_t:
            w0, c0 = time.perf_counter(), time.process_time()
            f = extract_features(img)
            sift_t[str(j)] = [time.perf_counter() - w0, time.process_time() - c0]
        else:
            f = cache.features(j)  # the same FeatureConfig: identical features
        feats.append(f)
        Ks.append(cam.K)
    tpath.write_text(json.dumps(sift_t))
    db = out / "ours" / f"store-{size}.sqlite"
    remove_store_files(db)
    store = Store(str(db), config=replace(StoreConfig(), min_photos_to_build=size + 1))
    w0, c0 = time.perf_counter(), time.process_time()
    for j, f, K in zip(order, feats, Ks, strict=True):
        store.add_photo(photo_id(config.scene, j), f, K=K)
    store.rebuild()
    build = (time.perf_counter() - w0, time.process_time() - c0)
    ecfg = EvalConfig(seed=config.seed)
    rows = []
    try:
        for p in pairs:  # the closed loop of Experiment 1, same seeds and defaults
            res, _run = run_pair(world, store, p, None, ecfg)
            rows.append({"pair": p.index, "outcome": res.outcome, "centred": bool(res.centred),
                         "success": bool(res.success), "intermediate_views": res.intermediate_views,
                         "guidance_s": res.guidance_seconds, "guidance_cpu_s": res.guidance_cpu_seconds})
    finally:
        store.close()
    sw = float(sum(sift_t[str(j)][0] for j in order))
    sc = float(sum(sift_t[str(j)][1] for j in order))
    return {"size": size, "photos": len(order), "sift_s": sw, "sift_cpu_s": sc, "build_s": build[0],
            "build_cpu_s": build[1], "pairs": rows}


def run_worker(kind: str, config: SfmTableConfig, out: Path, size: int, limit_s: float) -> dict:
    """Run one worker in a child process (one thread, wall-clock limit); its result or {'timeout': ...}."""
    res_p = out / kind / f"size-{size}.json"
    res_p.parent.mkdir(parents=True, exist_ok=True)
    res_p.unlink(missing_ok=True)
    cfg_p = out / kind / f"config-{size}.json"
    cfg_p.write_text(json.dumps(asdict(config)))
    env = {**os.environ, **ONE_THREAD_ENV}
    cmd = [sys.executable, "-m", "simulations.sfm_table", "--worker", kind, "--worker-config", str(cfg_p),
           "--out", str(out), "--worker-size", str(size)]
    log = open(out / kind / f"size-{size}.log", "w")
    w0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    status, ru = None, None
    while True:
        pid, st, ru_ = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            status, ru = st, ru_
            break
        if time.perf_counter() - w0 > limit_s:
            os.killpg(proc.pid, signal.SIGKILL)  # our own child's process group
            _, status, ru = os.wait4(proc.pid, 0)
            log.close()
            return {"size": size, "timeout": True, "wall_s": time.perf_counter() - w0,
                    "cpu_s": ru.ru_utime + ru.ru_stime}
        time.sleep(1.0)
    log.close()
    wall = time.perf_counter() - w0
    if not res_p.is_file():
        tail = (out / kind / f"size-{size}.log").read_text()[-2000:]
        return {"size": size, "error": f"worker exited with status {status}", "log_tail": tail, "wall_s": wall}
    res = json.loads(res_p.read_text())
    res["worker_wall_s"] = wall
    res["worker_cpu_s"] = ru.ru_utime + ru.ru_stime
    return res


# --- the table -----------------------------------------------------------------------------------


def _cumulative_sfm(rows: list[dict]) -> list[dict]:
    """SfM time of each size: extraction + matching done so far (nested database) + its own mapping."""
    ext_w = ext_c = 0.0
    out = []
    for r in rows:
        if "times" not in r:
            out.append(r)
            continue
        t = r["times"]
        ext_w += t["extract_s"] + t["match_s"]
        ext_c += t["extract_cpu_s"] + t["match_cpu_s"]
        out.append({**r, "sfm_wall_s": ext_w + t["map_s"], "sfm_cpu_s": ext_c + t["map_cpu_s"]})
    return out


def summarize(sfm_rows: list[dict], ours_rows: list[dict], n_pairs: int) -> list[dict]:
    table = []
    ours_by = {r["size"]: r for r in ours_rows}
    sfm_by = {r["size"]: r for r in _cumulative_sfm(sfm_rows)}
    for size in sorted(set(ours_by) | set(sfm_by)):
        s = sfm_by.get(size, {"size": size, "error": "not run"})
        o = ours_by.get(size, {})
        row = {"size": size}
        if s.get("timeout") or s.get("error"):
            row["sfm"] = "time limit" if s.get("timeout") else s["error"]
        else:
            row.update(images=s["images"], registered_crowd=s["registered_crowd"],
                       registered_bob=s.get("registered_bob", sum(
                           "I^0" not in p.get("note", "") for p in s["pairs"])),
                       sfm_wall_s=s["sfm_wall_s"], sfm_cpu_s=s["sfm_cpu_s"],
                       map_s=s["times"]["map_s"],
                       sfm_success=sum(p["success"] for p in s["pairs"]),
                       sfm_errors=[p["angle_error_deg"] for p in s["pairs"]],
                       sfm_notes=[p.get("note", "") for p in s["pairs"]])
        if o and "pairs" in o:
            gw = sum(p["guidance_s"] for p in o["pairs"])
            gc = sum(p["guidance_cpu_s"] for p in o["pairs"])
            row.update(ours_success=sum(p["success"] for p in o["pairs"]), ours_sift_s=o["sift_s"],
                       ours_build_s=o["build_s"], ours_guidance_s=gw,
                       ours_wall_s=o["sift_s"] + o["build_s"] + gw,
                       ours_cpu_s=o["sift_cpu_s"] + o["build_cpu_s"] + gc,
                       ours_outcomes=[p["outcome"] for p in o["pairs"]])
            if "sfm_wall_s" in row:
                row["ratio_wall"] = row["sfm_wall_s"] / row["ours_wall_s"]
                row["ratio_cpu"] = row["sfm_cpu_s"] / row["ours_cpu_s"]
        elif o:
            row["ours"] = "time limit" if o.get("timeout") else o.get("error", "?")
        row["pairs"] = n_pairs
        table.append(row)
    return table


def _f(v, nd=0):
    return "-" if v is None else f"{v:.{nd}f}"


def table_lines(table: list[dict], n_pairs: int) -> list[str]:
    lines = ["| crowd photos | registered (crowd, Bob's I^0) | SfM time wall / CPU (s) | SfM success "
             "| ours time wall / CPU (s) | ours success | speed ratio SfM / ours (wall, CPU) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in table:
        if "sfm" in r:
            sfm = f"| {r['size']} | - | {r['sfm']} | - "
        else:
            sfm = (f"| {r['size']} | {r['registered_crowd']}/{r['size']}, {r['registered_bob']}/{n_pairs} "
                   f"| {_f(r['sfm_wall_s'])} / "
                   f"{_f(r['sfm_cpu_s'])} | {r['sfm_success']}/{n_pairs} ")
        if "ours_wall_s" in r:
            ours = (f"| {_f(r['ours_wall_s'])} / {_f(r['ours_cpu_s'])} | {r['ours_success']}/{n_pairs} "
                    f"| {_f(r.get('ratio_wall'), 1)}, {_f(r.get('ratio_cpu'), 1)} |")
        else:
            ours = f"| {r.get('ours', '-')} | - | - |"
        lines.append(sfm + ours)
    return lines


def write_report(out: Path, config: SfmTableConfig, order: list[int], sfm_rows: list[dict],
                 ours_rows: list[dict], pairs, commandline: str) -> Path:
    table = summarize(sfm_rows, ours_rows, len(pairs))
    lines = [f"# Guidance through SfM beside ours (paper Table 2), scene {config.scene}", "",
             "Commands run into this folder (a rerun continues: finished sizes are kept):", "",
             *[f"    {c}" for c in _commands(out, commandline)], "",
             *table_lines(table, len(pairs)), "",
             f"Pairs: {len(pairs)} (simulations.pairs.choose_pairs, seed {config.seed}): "
             + ", ".join(f"#{p.index} I_d={p.destination} {p.rotation_deg:.0f} deg"
                         f"{' occluded' if p.occluded else ''}" for p in pairs) + ".", "",
             "- SfM: pycolmap " + _pycolmap_version() + f", SIFT <= {config.max_features} features per photo "
             "(= ours), exhaustive matching, incremental mapping, "
             + ("known intrinsics (PINHOLE, fixed in BA)" if config.known_intrinsics else "intrinsics estimated")
             + f", {config.threads} thread. Each model also holds Bob's {len(pairs)} initial views I^0 "
             "(one model serves all pairs). SfM time = extraction + matching done so far on the nested "
             "database + this size's mapping.",
             "- SfM success: P_T on I_d's centre ray at its photo-consistent depth (15x15 patch NCC over "
             f"{config.sweep_steps} depths in the photos sharing the sparse points near it; their median depth "
             "as fallback), Bob turned to centre it with the recovered I^0 pose, a perfect user; success when "
             "P_T's true projection lands in the central 20% of width and height.",
             "- Ours: SIFT of the subset's photos + SOFA store build + the closed loop of every pair with the "
             "simulated user (guidance step time only, no rendering/turning/tracker); success as Experiment 1.",
             "- Ratio: SfM time / our time for all pairs on the same photos.",
             f"- Time limit per worker: {config.time_limit_s:.0f} s wall.", "",
             "## Per pair", "",
             "SfM: angle between the direction SfM gives and the true ray to P_T from Bob's seat (deg), or why "
             "it gave none. Ours: the session's outcome and whether P_T's true projection is centred.", "",
             "| photos | " + " | ".join(f"pair {p.index} SfM / ours" for p in pairs) + " |",
             "| --- |" + " --- |" * len(pairs)]
    sfm_by = {r["size"]: r for r in sfm_rows}
    ours_by = {r["size"]: r for r in ours_rows}
    for size in sorted(set(sfm_by) | set(ours_by)):
        cells = []
        for p in pairs:
            a = next((x for x in sfm_by.get(size, {}).get("pairs", []) if x["pair"] == p.index), None)
            b = next((x for x in ours_by.get(size, {}).get("pairs", []) if x["pair"] == p.index), None)
            ta = "-" if a is None else (f"{a['angle_error_deg']:.1f} deg {'ok' if a['success'] else 'no'}"
                                        if np.isfinite(a["angle_error_deg"]) else a.get("note") or "none")
            tb = "-" if b is None else f"{b['outcome']}{', centred' if b['centred'] else ', not centred'}"
            cells.append(f"{ta} / {tb}")
        lines.append(f"| {size} | " + " | ".join(cells) + " |")
    lines += ["", "## Per size (all figures)", ""]
    for r in table:
        lines.append(f"- {r['size']} photos: " + json.dumps({k: v for k, v in r.items() if k != "size"},
                                                            default=_json_default))
    lines += ["", f"Subset order (first 40): {order[:40]}"]
    rep = out / "report.md"
    rep.write_text("\n".join(lines) + "\n")
    (out / "results.json").write_text(json.dumps({"config": asdict(config), "command": commandline,
                                                  "table": table, "sfm": sfm_rows, "ours": ours_rows,
                                                  "subset_order": order}, indent=1, default=_json_default))
    return rep


def _commands(out: Path, commandline: str) -> list[str]:
    """The command lines run into `out`, oldest first (commands.txt), this one added once."""
    p = out / "commands.txt"
    cmds = p.read_text().splitlines() if p.is_file() else []
    if not cmds or cmds[-1] != commandline:
        cmds.append(commandline)
        p.write_text("\n".join(cmds) + "\n")
    return cmds


def _json_default(o):
    if isinstance(o, float | np.floating):
        return float(o) if np.isfinite(o) else str(o)
    if isinstance(o, np.integer):
        return int(o)
    raise TypeError(type(o))


def _pycolmap_version() -> str:
    if not have_pycolmap():
        return "(not installed)"
    import pycolmap  # optional dependency, present (have_pycolmap)

    return str(pycolmap.__version__)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m simulations.sfm_table", description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n", 2)[2])
    d = SfmTableConfig()
    ap.add_argument("--scene", default=d.scene, help=f"world (default {d.scene})")
    ap.add_argument("--sizes", default=",".join(map(str, d.sizes)), help="crowd photos per subset, ascending")
    ap.add_argument("--pairs", type=int, default=d.pairs, help=f"pairs judged per size (default {d.pairs})")
    ap.add_argument("--seed", type=int, default=d.seed)
    ap.add_argument("--max-features", type=int, default=d.max_features, help="COLMAP SIFT features per photo")
    ap.add_argument("--time-limit", type=float, default=d.time_limit_s, help="wall seconds per worker")
    ap.add_argument("--cache", default=d.cache_root, help="photo/feature cache root (PhotoCache; default OUT/cache)")
    ap.add_argument("--estimate-intrinsics", action="store_true", help="let COLMAP estimate K (default: known K)")
    ap.add_argument("--only", choices=("sfm", "ours", "both"), default="both", help="which side to run")
    ap.add_argument("--rejudge", action="store_true",
                    help="judge the pairs again on the kept models of finished sizes (re-mapping those not kept "
                         "from the database), then rewrite the report; times are kept")
    ap.add_argument("--out", required=True, help="output folder (report.md, results.json, work files)")
    ap.add_argument("--worker", choices=("sfm", "ours"), help=argparse.SUPPRESS)
    ap.add_argument("--worker-config", help=argparse.SUPPRESS)
    ap.add_argument("--worker-size", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    out = Path(a.out)
    if a.worker:
        raw = json.loads(Path(a.worker_config).read_text())
        raw["sizes"] = tuple(raw["sizes"])
        cfg = SfmTableConfig(**raw)
        fn = sfm_worker if a.worker == "sfm" else ours_worker
        res = fn(cfg, out, a.worker_size)
        (out / a.worker / f"size-{a.worker_size}.json").write_text(json.dumps(res, indent=1, default=_json_default))
        return 0
    try:
        sizes = tuple(sorted({int(s) for s in a.sizes.split(",") if s.strip()}))
    except ValueError as exc:
        raise SystemExit(f"--sizes must be comma-separated integers: {exc}") from exc
    if a.scene not in SCENES:
        raise SystemExit(f"unknown scene {a.scene!r}; known: {', '.join(SCENES)}")
    if not sizes or sizes[0] < 2 or sizes[-1] > SCENES[a.scene]:
        raise SystemExit(f"--sizes must lie in 2..{SCENES[a.scene]} for {a.scene}")
    cfg = SfmTableConfig(scene=a.scene, sizes=sizes, pairs=a.pairs, seed=a.seed, max_features=a.max_features,
                         time_limit_s=a.time_limit, cache_root=a.cache, known_intrinsics=not a.estimate_intrinsics)
    if a.only in ("sfm", "both"):
        if not have_pycolmap():
            print("pycolmap is not installed (pip install '.[sfm]'): SfM side skipped", file=sys.stderr)
            a.only = "ours" if a.only == "both" else None
            if a.only is None:
                return 1
    out.mkdir(parents=True, exist_ok=True)
    commandline = "python -m simulations.sfm_table " + " ".join(argv if argv is not None else sys.argv[1:])
    world, pairs, n_all = _world_and_pairs(cfg, out)
    op = out / "subset_order.json"
    if op.is_file():
        order = json.loads(op.read_text())
    else:
        order = subset_order(world, pairs, n_all, cfg)
        op.write_text(json.dumps(order))
    print(f"{cfg.scene}: {len(pairs)} pairs; subset order starts {order[:20]}", file=sys.stderr, flush=True)
    if a.rejudge:
        for size in sizes:
            res_p = out / "sfm" / f"size-{size}.json"
            if not res_p.is_file() or "pairs" not in json.loads(res_p.read_text()):
                continue
            extra = {}
            if not (out / "sfm" / "work" / f"sparse-{size}").is_dir():
                extra = remap(out, cfg, size)
            rejudge(out, cfg, size)
            if extra:
                res = json.loads(res_p.read_text())
                res["times"].update(extra)
                res_p.write_text(json.dumps(res, indent=1, default=_json_default))
            print(f"{cfg.scene} sfm {size} judged again: " + _one_line("sfm", json.loads(res_p.read_text())),
                  file=sys.stderr, flush=True)
        a.only = "none"
    sfm_rows, ours_rows = load_rows(out, "sfm", sizes), load_rows(out, "ours", sizes)
    sfm_dead = ours_dead = False
    for size in sizes:
        procs = []
        if a.only in ("sfm", "both") and not sfm_dead and not _done(sfm_rows, size):
            procs.append("sfm")
        if a.only in ("ours", "both") and not ours_dead and not _done(ours_rows, size):
            procs.append("ours")
        with cf.ThreadPoolExecutor(max_workers=2) as ex:
            futs = {k: ex.submit(run_worker, k, cfg, out, size, cfg.time_limit_s) for k in procs}
            for k, fut in futs.items():
                r = fut.result()
                rows = sfm_rows if k == "sfm" else ours_rows
                rows[:] = [x for x in rows if x["size"] != size] + [r]
                rows.sort(key=lambda x: x["size"])
                if r.get("timeout") or r.get("error"):
                    if k == "sfm":
                        sfm_dead = True
                    else:
                        ours_dead = True
                print(f"{cfg.scene} {k} {size}: " + _one_line(k, r), file=sys.stderr, flush=True)
        write_report(out, cfg, order, sfm_rows, ours_rows, pairs, commandline)
    rep = write_report(out, cfg, order, sfm_rows, ours_rows, pairs, commandline)
    print("\n".join(table_lines(summarize(sfm_rows, ours_rows, len(pairs)), len(pairs))))
    print(f"report: {rep}")
    return 0


def _done(rows: list[dict], size: int) -> bool:
    return any(r["size"] == size and "pairs" in r for r in rows)


def load_rows(out: Path, kind: str, sizes) -> list[dict]:
    """Results of sizes finished by an earlier run of the same command (a rerun continues)."""
    rows = []
    for s in sizes:
        p = out / kind / f"size-{s}.json"
        if p.is_file():
            rows.append(json.loads(p.read_text()))
    return rows


def _one_line(kind: str, r: dict) -> str:
    if r.get("timeout"):
        return f"time limit after {r['wall_s']:.0f} s"
    if r.get("error"):
        return f"{r['error']}: {r.get('log_tail', '')[-300:]}"
    succ = sum(p["success"] for p in r["pairs"])
    if kind == "sfm":
        t = r["times"]
        return (f"registered {r['registered_crowd']}/{r['size']} crowd, models {r['models']}, extract "
                f"{t['extract_s']:.0f} s, match {t['match_s']:.0f} s, map {t['map_s']:.0f} s; success {succ}/"
                f"{len(r['pairs'])}; {[p.get('note') or round(p['angle_error_deg'], 1) for p in r['pairs']]}")
    return (f"sift {r['sift_s']:.0f} s, build {r['build_s']:.0f} s, guidance "
            f"{sum(p['guidance_s'] for p in r['pairs']):.0f} s; success {succ}/{len(r['pairs'])}; "
            f"{[p['outcome'] for p in r['pairs']]}")


if __name__ == "__main__":
    raise SystemExit(main())

