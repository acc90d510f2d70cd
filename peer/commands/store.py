"""`havealook store`: build a SOFA store from a folder of photos, or describe one.

    havealook store build PHOTOS_DIR --db FILE [--json] [--max-features N] [--t-k T] [--cameras FILE] [--strict]
    havealook store info --db FILE [--json]

``build`` skips the photos already in the store (same file content: nothing extracted again),
extracts SIFT/RootSIFT features of the others (a progress bar on stderr), ingests them, rebuilds
the dictionary and ranks when something was added, and prints a summary. A file that is no image,
cannot be decoded or has no features is skipped with a warning line (--strict: stop with an error
instead). With --json the last stdout line is one JSON object: photos, features, words,
multi_view_words, added, already_stored, skipped, build_s (ingest + dictionary + ranks, excluding
feature extraction), extract_s, kendall_x, kendall_y and more store figures. If a cameras.json
(../shared/data format) lies in PHOTOS_DIR or its parent (or is given with --cameras), each
photo's intrinsics K are stored with it (only K: R and t are never used by the store).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import re
import time
from pathlib import Path
from typing import TYPE_CHECKING

from peer import logs, progress
from peer.config import FeatureConfig

if TYPE_CHECKING:
    import numpy as np

    from sofa_store import Store

# the same list as peer.features.IMAGE_SUFFIXES (checked by a test), here so that listing a folder
# needs no cv2/numpy import
IMAGE_SUFFIXES: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
log = logs.status("store")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("store", help="build or describe a SOFA store (visual words + global x/y orders)")
    ssub = p.add_subparsers(dest="store_command", metavar="ACTION")
    b = ssub.add_parser("build", help="extract features of a photo folder, ingest, build dictionary and ranks")
    b.add_argument("photos_dir", metavar="PHOTOS_DIR", help="folder of images (jpg, png, ...)")
    b.add_argument("--db", required=True, help="SQLite store file (created if missing, else extended)")
    b.add_argument("--json", action="store_true", help="last stdout line: one JSON object of figures")
    b.add_argument("--max-features", type=int, default=FeatureConfig.max_features, metavar="N",
                   help="SIFT features per photo (peer.config.FeatureConfig.max_features)")
    # None: sofa_store's StoreConfig default (importing sofa_store here would make --help slow)
    b.add_argument("--t-k", type=float, default=None, metavar="T",
                   help="dictionary size factor t_k, k = t_k * w (default: StoreConfig.t_k, 0.9 in the paper)")
    b.add_argument("--aggregator", choices=("lsq", "markov"), default=None,
                   help="SOFA rank aggregation: lsq (sparse least squares) or markov (the paper's chain) "
                   "(default: StoreConfig.aggregator)")
    b.add_argument("--cameras", default=None, metavar="FILE",
                   help="cameras.json with K per file name (default: PHOTOS_DIR/cameras.json or ../cameras.json)")
    b.add_argument("--strict", action="store_true",
                   help="stop at the first bad file (no image, undecodable, no features) instead of skipping it")
    b.add_argument("--no-progress", action="store_true", help="no progress bar on stderr (also with -q)")
    b.set_defaults(func=cmd_build)
    i = ssub.add_parser("info", help="figures of an existing store")
    i.add_argument("--db", required=True, help="SQLite store file (from `havealook store build`)")
    i.add_argument("--json", action="store_true", help="last stdout line: one JSON object of figures")
    i.set_defaults(func=cmd_info)
    from peer.commands.store_export import register as register_export  # `store export` (light module)
    register_export(ssub)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def photo_id_from_name(name: str) -> str:
    """A file name -> photo id in [A-Za-z0-9_-] (usable in Zenoh keys)."""
    stem = Path(name).stem
    pid = re.sub(r"[^A-Za-z0-9_-]", "_", stem)
    if not pid:
        raise ValueError(f"cannot make a photo id from file name {name!r}")
    return pid


def _find_cameras(photos_dir: Path, given: str | None) -> dict[str, np.ndarray]:
    from peer.intrinsics.cameras_json import known_K  # the one cameras.json reader (peer --photos uses it too)

    return known_K(photos_dir, given)


def _figures(store: Store) -> dict:
    """The store's figures with non-finite floats as None (valid JSON)."""
    st = store.stats()
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in st.items()}


def file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes (hex): a photo file already stored is known before extraction."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _stored_already(store: Store, stored: set[str], pid: str, name: str, sha: str) -> bool | None:
    """True: this file is stored under ``pid`` (same SHA-256, or a store built before the SHA was
    kept that holds ``pid`` from the same file name); None: ``pid`` is free; False: ``pid`` holds
    another file's photo."""
    if pid not in stored:
        return None
    meta = store.photo_meta(pid) or {}
    if "sha256" in meta:
        return meta["sha256"] == sha
    return meta.get("file", name) == name


def _skip(args: argparse.Namespace, name: str, reason: str, skipped: list[dict]) -> None:
    """A bad file: a warning line and on to the next one (--strict: stop with the error)."""
    if args.strict:
        raise ValueError(f"{name}: {reason} (without --strict such a file is skipped)")
    log.warning("skipped %s: %s", name, reason)
    skipped.append({"file": name, "reason": reason})


def cmd_build(args: argparse.Namespace) -> int:
    # heavy imports here, not at the top: they keep `havealook --help` fast
    from peer.features import extract_features, read_image
    from sofa_store import Store, StoreConfig

    photos_dir = Path(args.photos_dir)
    if not photos_dir.is_dir():
        raise FileNotFoundError(f"photo folder not found: {photos_dir}")
    files = sorted(p for p in photos_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not files:
        raise ValueError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {photos_dir}")
    ids = [photo_id_from_name(f.name) for f in files]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise ValueError(f"file names give the same photo id: {sorted(dup)}")
    if args.max_features < 1:
        raise ValueError(f"--max-features must be at least 1, got {args.max_features}")
    Ks = _find_cameras(photos_dir, args.cameras)
    fcfg = dataclasses.replace(FeatureConfig(), max_features=args.max_features)
    base = StoreConfig()
    cfg = dataclasses.replace(base, t_k=base.t_k if args.t_k is None else args.t_k,
                              aggregator=args.aggregator or base.aggregator)
    show = not args.no_progress and args.verbosity >= 0
    skipped: list[dict] = []
    # ingest everything first, then one rebuild (a build-as-you-go would rebuild repeatedly)
    store = Store(args.db, dataclasses.replace(cfg, min_photos_to_build=10**9, auto_rebuild=False))
    try:
        todo = []
        already = 0
        stored = set(store.photo_ids())
        for f, pid in zip(files, ids, strict=True):
            sha = file_digest(f)
            known = _stored_already(store, stored, pid, f.name, sha)
            if known:
                already += 1
            elif known is False:
                _skip(args, f.name, f"photo id {pid!r} is already stored from another file", skipped)
            else:
                todo.append((f, pid, sha))
        if already:
            log.info("%d of %d photos already stored in %s: not extracted again", already, len(files), args.db)
        t0 = time.perf_counter()
        c0 = time.process_time()
        feats = []
        for f, pid, sha in progress.bar(todo, desc="features", enabled=show and bool(todo)):
            try:
                ft = extract_features(read_image(f), fcfg)
            except (OSError, ValueError) as exc:  # not an image, truncated, too small
                _skip(args, f.name, str(exc), skipped)
                continue
            if len(ft) == 0:
                _skip(args, f.name, "no features found (a blank or featureless image)", skipped)
                continue
            feats.append((f, pid, sha, ft))
        extract_s = time.perf_counter() - t0
        extract_cpu_s = time.process_time() - c0
        if not feats and not stored:
            raise ValueError(f"no usable photos in {photos_dir} ({len(skipped)} skipped)")
        t1 = time.perf_counter()
        c1 = time.process_time()
        added = 0
        for f, pid, sha, ft in feats:
            try:
                added += store.add_photo(pid, ft, K=Ks.get(f.name), meta={"file": f.name, "sha256": sha})
            except ValueError as exc:  # same id with other content, bad K
                _skip(args, f.name, str(exc), skipped)
        store.config = cfg
        if added or store.tree is None:
            store.rebuild()
        build_s = time.perf_counter() - t1
        build_cpu_s = time.process_time() - c1
        fig = _figures(store)
    finally:
        store.close()
    # wall times depend on the machine's load; CPU times of this process less so
    fig.update(
        {
            "added": added,
            "already_stored": already,
            "skipped": skipped,
            "build_s": round(build_s, 3),
            "extract_s": round(extract_s, 3),
            "build_cpu_s": round(build_cpu_s, 3),
            "extract_cpu_s": round(extract_cpu_s, 3),
            "db": str(args.db),
        }
    )
    print(
        f"store {args.db}: {fig['photos']} photos ({added} added, {already} already stored, {len(skipped)} "
        f"skipped), {fig['features']} features, {fig['multi_view_words']} multi-view words, "
        f"Kendall x {_num(fig['kendall_x'])} y {_num(fig['kendall_y'])}; "
        f"extract {extract_s:.1f} s, build {build_s:.1f} s"
    )
    if args.json:
        print(json.dumps(fig, sort_keys=True))
    return 0


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.4f}"


def cmd_info(args: argparse.Namespace) -> int:
    if not Path(args.db).is_file():
        raise FileNotFoundError(f"store file not found: {args.db}")
    from sofa_store import Store  # here, not at the top: keeps `havealook --help` fast

    store = Store(args.db)
    try:
        fig = _figures(store)
        fig["schema_version"] = store.db.schema_version()
        fig["integrity"] = store.integrity_check()
        fig["db"] = str(args.db)
    finally:
        store.close()
    print(
        f"store {args.db}: {fig['photos']} photos, {fig['features']} features, {fig['words']} words, "
        f"{fig['multi_view_words']} multi-view words, Kendall x {_num(fig['kendall_x'])} y {_num(fig['kendall_y'])}"
    )
    if args.json:
        print(json.dumps(fig, sort_keys=True))
    return 0
