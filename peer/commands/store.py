"""`havealook store`: build a SOFA store from a folder of photos, or describe one.

    havealook store build PHOTOS_DIR --db FILE [--json] [--max-features N] [--t-k T] [--cameras FILE]
    havealook store info --db FILE [--json]

``build`` extracts SIFT/RootSIFT features of every image in PHOTOS_DIR (progress bar on stderr),
ingests them (photos already in the store with the same content are skipped), rebuilds the
dictionary and ranks, and prints a summary. With --json the last stdout line is one JSON object:
photos, features, words, multi_view_words, build_s (ingest + dictionary + ranks, excluding
feature extraction), extract_s, kendall_x, kendall_y and more store figures. If a cameras.json
(../shared/data format) lies in PHOTOS_DIR or its parent (or is given with --cameras), each
photo's intrinsics K are stored with it (only K: R and t are never used by the store).
"""

from __future__ import annotations

import os

# numpy's OpenBLAS threads spin against each other on a busy 2-core machine (lsqr's vector norms
# became 100x slower in measurements here); one BLAS thread per process unless the user says so.
# This module is the first command module peer.cli imports, before anything imports numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from peer.config import FeatureConfig  # noqa: E402
from peer.features import IMAGE_SUFFIXES, extract_features, read_image  # noqa: E402
from sofa_store import Store, StoreConfig  # noqa: E402


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("store", help="build or describe a SOFA store (visual words + global x/y orders)")
    ssub = p.add_subparsers(dest="store_command", metavar="ACTION")
    b = ssub.add_parser("build", help="extract features of a photo folder, ingest, build dictionary and ranks")
    b.add_argument("photos_dir", metavar="PHOTOS_DIR", help="folder of images (jpg, png, ...)")
    b.add_argument("--db", required=True, help="SQLite store file (created if missing, else extended)")
    b.add_argument("--json", action="store_true", help="last stdout line: one JSON object of figures")
    b.add_argument("--max-features", type=int, default=FeatureConfig().max_features, help="SIFT features per photo")
    b.add_argument("--t-k", type=float, default=StoreConfig().t_k, help="dictionary size factor t_k (k = t_k * w)")
    b.add_argument("--aggregator", choices=("lsq", "markov"), default=StoreConfig().aggregator)
    b.add_argument("--cameras", default=None, help="cameras.json with K per file name (default: auto-detect)")
    b.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    b.set_defaults(func=cmd_build)
    i = ssub.add_parser("info", help="figures of an existing store")
    i.add_argument("--db", required=True, help="SQLite store file")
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


def _progress(i: int, n: int, t0: float, label: str, enabled: bool) -> None:
    if not enabled:
        return
    width = 30
    done = int(width * i / max(n, 1))
    el = time.perf_counter() - t0
    eta = el / i * (n - i) if i else float("nan")
    eta_s = f"{eta:5.1f}s" if math.isfinite(eta) else "  ?  "
    sys.stderr.write(f"\r{label} [{'#' * done}{'.' * (width - done)}] {i}/{n} {el:5.1f}s eta {eta_s}")
    if i >= n:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _find_cameras(photos_dir: Path, given: str | None) -> dict[str, np.ndarray]:
    from peer.intrinsics.cameras_json import known_K  # the one cameras.json reader (peer --photos uses it too)

    return known_K(photos_dir, given)


def _figures(store: Store) -> dict:
    st = store.stats()
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in st.items()}


def cmd_build(args: argparse.Namespace) -> int:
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
    Ks = _find_cameras(photos_dir, args.cameras)
    fcfg = dataclasses.replace(FeatureConfig(), max_features=args.max_features)
    show = not args.no_progress
    t0 = time.perf_counter()
    c0 = time.process_time()
    feats = []
    for n, f in enumerate(files):
        _progress(n, len(files), t0, "features", show)
        feats.append(extract_features(read_image(f), fcfg))
    _progress(len(files), len(files), t0, "features", show)
    extract_s = time.perf_counter() - t0
    extract_cpu_s = time.process_time() - c0
    empty = [f.name for f, ft in zip(files, feats, strict=True) if len(ft) == 0]
    if empty:
        raise ValueError(f"no features found in: {', '.join(empty)}")
    # ingest everything first, then one rebuild (a build-as-you-go would rebuild repeatedly)
    cfg = StoreConfig(t_k=args.t_k, aggregator=args.aggregator)
    t1 = time.perf_counter()
    c1 = time.process_time()
    store = Store(args.db, dataclasses.replace(cfg, min_photos_to_build=10**9, auto_rebuild=False))
    try:
        added = 0
        for f, pid, ft in zip(files, ids, feats, strict=True):
            added += store.add_photo(pid, ft, K=Ks.get(f.name), meta={"file": f.name})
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
            "build_s": round(build_s, 3),
            "extract_s": round(extract_s, 3),
            "build_cpu_s": round(build_cpu_s, 3),
            "extract_cpu_s": round(extract_cpu_s, 3),
            "db": str(args.db),
        }
    )
    print(
        f"store {args.db}: {fig['photos']} photos, {fig['features']} features, "
        f"{fig['multi_view_words']} multi-view words, Kendall x {fig['kendall_x']} y {fig['kendall_y']}; "
        f"extract {extract_s:.1f} s, build {build_s:.1f} s"
    )
    if args.json:
        print(json.dumps(fig, sort_keys=True))
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    if not Path(args.db).is_file():
        raise FileNotFoundError(f"store file not found: {args.db}")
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
        f"{fig['multi_view_words']} multi-view words, Kendall x {fig['kendall_x']} y {fig['kendall_y']}"
    )
    if args.json:
        print(json.dumps(fig, sort_keys=True))
    return 0
