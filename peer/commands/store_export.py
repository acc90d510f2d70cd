"""`havealook store export --colmap DIR --db FILE`: the store's photos and known cameras as a COLMAP text model.

Writes DIR/cameras.txt (one SIMPLE_PINHOLE or PINHOLE camera per distinct K and image size),
DIR/images.txt (one image per photo with a K; NAME is the photo's file name when the store knows
it, else its id; the pose world-to-camera when the photo carries one, else the identity, marked by
a comment line) and an empty DIR/points3D.txt. Photos without K are not exported (COLMAP needs a
camera per image); the command says which. `peer --photos DIR --colmap DIR` reads such a model back.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def register(store_sub: argparse._SubParsersAction) -> None:
    """Add `export` to the actions of `havealook store`."""
    e = store_sub.add_parser("export", help="write the store's photos and known cameras as a COLMAP text model")
    e.add_argument(
        "--colmap", required=True, metavar="DIR", help="output folder (cameras.txt, images.txt, points3D.txt)"
    )
    e.add_argument("--db", required=True, help="SQLite store file")
    e.add_argument("--json", action="store_true", help="last stdout line: one JSON object of counts")
    e.set_defaults(func=run)


def export_photos(db: str | Path) -> tuple[list[Any], list[str]]:
    """(ExportPhoto per photo with a K, ids of photos without K) of the store at db, in ingest order."""
    # heavy imports here: they keep `havealook --help` fast
    from peer.intrinsics.camera_info import pose_from_meta
    from peer.intrinsics.colmap_write import ExportPhoto
    from sofa_store import Store

    if not Path(db).is_file():
        raise FileNotFoundError(f"store file not found: {db}")
    store = Store(db)
    try:
        view = store.snapshot()
        rows, no_k = [], []
        for pid in view.photo_ids():
            K = view.photo_K(pid)
            if K is None:
                no_k.append(pid)
                continue
            meta = view.photo_meta(pid) or {}
            f = view.features(pid)
            pose = pose_from_meta(meta)
            rows.append((pid, str(meta.get("file") or ""), int(f.width), int(f.height), K, pose))
    finally:
        store.close()
    files = [r[1] for r in rows]
    out = []
    for pid, file, w, h, K, pose in rows:
        # the file name is COLMAP's NAME when the store has it once; else the photo id (unique)
        name = file if file and files.count(file) == 1 and not any(c.isspace() for c in file) else pid
        R, t = pose if pose is not None else (None, None)
        out.append(ExportPhoto(name=name, width=w, height=h, K=K, R=R, t=t))
    return out, no_k


def _n(k: int, word: str) -> str:
    return f"{k} {word}" if k == 1 else f"{k} {word}s"


def run(args: argparse.Namespace) -> int:
    from peer.intrinsics.colmap_write import write_colmap_text

    photos, no_k = export_photos(args.db)
    if not photos:
        raise ValueError(
            f"no photo in {args.db} has intrinsics K: nothing to export ({_n(len(no_k), 'photo')} without K)"
        )
    counts = write_colmap_text(args.colmap, photos)
    line = (
        f"exported {_n(counts['images'], 'photo')} to {args.colmap}: {_n(counts['cameras'], 'camera')}, "
        f"{counts['posed']} with pose, {counts['identity']} without (identity written)"
    )
    if no_k:
        shown = ", ".join(no_k[:5]) + (" ..." if len(no_k) > 5 else "")
        line += f"; {_n(len(no_k), 'photo')} without K not exported: {shown}"
    print(line)
    if args.json:
        print(
            json.dumps({**counts, "without_K": len(no_k), "out": str(args.colmap), "db": str(args.db)}, sort_keys=True)
        )
    return 0
