"""`havealook world ...`: render a synthetic crowd's photos, make contact sheets.

    havealook world render --scene urban1 [--seed S] [--photos N] --out DIR [--sheet]
    havealook world sheet DIR [--out PNG]
    havealook world list

`render` writes DIR/images/NNNN.jpg and DIR/cameras.json in the convention of ../shared/data
(x_pix ~ K (R X + t), R, t world-to-camera), progress on stderr.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

# `havealook` loads this module for every command: the world code (scenes, textures, renderer) is
# imported by the functions that render, only when a world command runs.

CONVENTION = (
    "x_pix ~ K (R X_world + t); R,t world-to-camera; principal point in pixel coords of the stored image"
)


def write_photo_set(scene: str, seed: int, photos: int | None, out: Path, quiet: bool = False) -> Path:
    """Render the first `photos` crowd photos of scene/seed into out (images/ + cameras.json)."""
    from simulations.world import SCENES, make_world

    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; known scenes: {', '.join(SCENES)}")
    n = SCENES[scene] if photos is None else int(photos)
    if not 1 <= n <= SCENES[scene]:
        raise ValueError(f"--photos must be between 1 and {SCENES[scene]} for {scene}, got {n}")
    t0 = time.perf_counter()
    if not quiet:
        print(f"building world {scene} (seed {seed}) ...", file=sys.stderr, flush=True)
    w = make_world(scene, seed)
    img_dir = out / "images"
    img_dir.mkdir(parents=True, exist_ok=True)
    cams = {}
    t1 = time.perf_counter()
    for i in range(n):
        data, cam = w.photo_jpeg(i)  # the phone's JPEG bytes: the file decodes exactly to w.photo(i)
        name = f"{i:04d}.jpg"
        (img_dir / name).write_bytes(data)
        cams[name] = cam.to_json()
        if not quiet and (i + 1 == n or (i + 1) % 10 == 0 or i < 3):
            dt = (time.perf_counter() - t1) / (i + 1)
            print(f"  rendered {i + 1}/{n} photos ({dt:.2f} s each)", file=sys.stderr, flush=True)
    meta = {
        "convention": CONVENTION,
        "image_dir": "images",
        "cameras": cams,
        "world": {"scene": scene, "seed": int(seed), "photos": n},
    }
    (out / "cameras.json").write_text(json.dumps(meta, indent=1))
    if not quiet:
        print(
            f"wrote {n} photos and cameras.json to {out} in {time.perf_counter() - t0:.1f} s", file=sys.stderr
        )
    return out


def contact_sheet(
    folder: Path, out: Path | None = None, cols: int = 6, thumb_w: int = 320, max_photos: int = 48
) -> Path:
    """A PNG grid of the photos of a folder with cameras.json (or images/*.jpg), labelled by name."""
    folder = Path(folder)
    meta_path = folder / "cameras.json"
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
        img_dir = folder / meta.get("image_dir", ".")
        names = sorted(meta["cameras"])
    else:
        img_dir = folder / "images" if (folder / "images").is_dir() else folder
        names = sorted(p.name for p in img_dir.glob("*.jpg"))
    if not names:
        raise ValueError(f"no photos found in {folder}")
    names = names[:max_photos]
    thumbs = []
    for nm in names:
        img = cv2.imread(str(img_dir / nm), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"cannot read {img_dir / nm}")
        h = int(round(img.shape[0] * thumb_w / img.shape[1]))
        t = cv2.resize(img, (thumb_w, h), interpolation=cv2.INTER_AREA)
        cv2.putText(t, nm, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(t, nm, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
        thumbs.append(t)
    th = max(t.shape[0] for t in thumbs)
    cols = min(cols, len(thumbs))
    rows = (len(thumbs) + cols - 1) // cols
    sheet = np.full((rows * (th + 4) + 4, cols * (thumb_w + 4) + 4, 3), 40, np.uint8)
    for k, t in enumerate(thumbs):
        r, c = divmod(k, cols)
        y, x = 4 + r * (th + 4), 4 + c * (thumb_w + 4)
        sheet[y : y + t.shape[0], x : x + thumb_w] = t
    out = folder / "sheet.png" if out is None else Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), sheet):
        raise ValueError(f"cannot write {out}")
    return out


def _render(args) -> int:
    out = Path(args.out)
    write_photo_set(args.scene, args.seed, args.photos, out, quiet=args.quiet)
    if args.sheet:
        path = contact_sheet(out)
        print(f"contact sheet: {path}", file=sys.stderr)
    print(str(out))
    return 0


def _sheet(args) -> int:
    path = contact_sheet(Path(args.folder), None if args.out is None else Path(args.out))
    print(str(path))
    return 0


def _list(args) -> int:
    from simulations.world import SCENES

    for name, n in SCENES.items():
        print(f"{name}\t{n} photos")
    return 0


def register(sub) -> None:
    p = sub.add_parser("world", help="synthetic worlds with ground truth: render a crowd's photos")
    wsub = p.add_subparsers(dest="world_command", metavar="ACTION")
    r = wsub.add_parser("render", help="render a scene's crowd photos as JPEG + cameras.json")
    r.add_argument("--scene", required=True, help="urban1..3 or park1..3")
    r.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    r.add_argument("--photos", type=int, default=None, help="number of photos (default: the scene's crowd)")
    r.add_argument("--out", required=True, help="output folder (images/ and cameras.json)")
    r.add_argument("--sheet", action="store_true", help="also write OUT/sheet.png, a contact sheet")
    r.add_argument("--quiet", action="store_true", help="no progress on stderr")
    r.set_defaults(func=_render)
    s = wsub.add_parser("sheet", help="contact sheet PNG of a folder with cameras.json")
    s.add_argument("folder")
    s.add_argument("--out", default=None, help="PNG path (default FOLDER/sheet.png)")
    s.set_defaults(func=_sheet)
    ls = wsub.add_parser("list", help="list the scenes and their photo counts")
    ls.set_defaults(func=_list)
    p.set_defaults(func=lambda args: p.print_help() or 2)
