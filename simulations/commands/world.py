"""`havealook world ...`: render a synthetic crowd's photos, make contact sheets.

    havealook world render --scene urban1 [--seed S] [--count N] --out DIR [--sheet] [--json]
    havealook world sheet DIR [--out PNG] [--json]
    havealook world list [--json]

`render` writes DIR/images/NNNN.jpg and DIR/cameras.json in the convention of ../shared/data
(x_pix ~ K (R X + t), R, t world-to-camera), progress on stderr (none with -q). With --json the
last stdout line is one JSON object (render: out, scene, seed, photos, sheet; sheet: sheet;
list: scenes, name -> photo count).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from peer import logs, progress

# `havealook` loads this module for every command: cv2, numpy and the world code (scenes,
# textures, renderer) are imported by the functions that render, only when a world command runs.

log = logs.status("world")

CONVENTION = (
    "x_pix ~ K (R X_world + t); R,t world-to-camera; principal point in pixel coords of the stored image"
)


def write_photo_set(scene: str, seed: int, photos: int | None, out: Path, quiet: bool = False) -> Path:
    """Render the first `photos` crowd photos of scene/seed into out (images/ + cameras.json);
    progress as status log lines unless ``quiet``."""
    from simulations.world import SCENES, make_world

    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; known scenes: {', '.join(SCENES)}")
    n = SCENES[scene] if photos is None else int(photos)
    if not 1 <= n <= SCENES[scene]:
        raise ValueError(f"--count must be between 1 and {SCENES[scene]} for {scene}, got {n}")
    t0 = time.perf_counter()
    if not quiet:
        log.info("building world %s (seed %d) ...", scene, seed)
    w = make_world(scene, seed)
    img_dir = out / "images"
    img_dir.mkdir(parents=True, exist_ok=True)
    cams = {}
    for i in progress.bar(range(n), desc="rendered", enabled=not quiet):
        data, cam = w.photo_jpeg(i)  # the phone's JPEG bytes: the file decodes exactly to w.photo(i)
        name = f"{i:04d}.jpg"
        (img_dir / name).write_bytes(data)
        cams[name] = cam.to_json()
    meta = {
        "convention": CONVENTION,
        "image_dir": "images",
        "cameras": cams,
        "world": {"scene": scene, "seed": int(seed), "photos": n},
    }
    (out / "cameras.json").write_text(json.dumps(meta, indent=1))
    if not quiet:
        log.info("wrote %d photos and cameras.json to %s in %.1f s", n, out, time.perf_counter() - t0)
    return out


def contact_sheet(
    folder: Path, out: Path | None = None, cols: int = 6, thumb_w: int = 320, max_photos: int = 48
) -> Path:
    """A PNG grid of the photos of a folder with cameras.json (or images/*.jpg), labelled by name."""
    import cv2  # here, not at the top: keeps `havealook --help` fast
    import numpy as np

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"folder not found: {folder}")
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


def _render(args: argparse.Namespace) -> int:
    out = Path(args.out)
    write_photo_set(args.scene, args.seed, args.count, out, quiet=args.verbosity < 0)
    sheet = None
    if args.sheet:
        sheet = contact_sheet(out)
        log.info("contact sheet: %s", sheet)
    print(str(out))
    if args.json:
        n = len(json.loads((out / "cameras.json").read_text())["cameras"])
        print(json.dumps({"out": str(out), "scene": args.scene, "seed": args.seed, "photos": n,
                          "sheet": None if sheet is None else str(sheet)}))
    return 0


def _sheet(args: argparse.Namespace) -> int:
    path = contact_sheet(Path(args.folder), None if args.out is None else Path(args.out))
    print(str(path))
    if args.json:
        print(json.dumps({"sheet": str(path)}))
    return 0


def _list(args: argparse.Namespace) -> int:
    from simulations.world import SCENES

    if not args.json:
        for name, n in SCENES.items():
            print(f"{name}\t{n} photos")
    else:
        print(json.dumps({"scenes": dict(SCENES)}))
    return 0


JSON_HELP = "last stdout line: one JSON object of the result"


def register(sub) -> None:
    p = sub.add_parser("world", help="synthetic worlds with ground truth: render a crowd's photos")
    wsub = p.add_subparsers(dest="world_command", metavar="ACTION")
    r = wsub.add_parser("render", help="render a scene's crowd photos as JPEG + cameras.json")
    r.add_argument("--scene", required=True, help="urban1..3 or park1..3 (`havealook world list`)")
    r.add_argument("--seed", type=int, default=0, help="world seed")
    r.add_argument("--count", type=int, default=None, metavar="N",
                   help="render the first N photos of the crowd (default: all of the scene's crowd)")
    # the old spelling: --photos names a folder in `peer`/`web`, so a count is --count here
    r.add_argument("--photos", type=int, dest="count", help=argparse.SUPPRESS)
    r.add_argument("--out", required=True, help="output folder (images/ and cameras.json)")
    r.add_argument("--sheet", action="store_true", help="also write OUT/sheet.png, a contact sheet")
    r.add_argument("--json", action="store_true", help=JSON_HELP)
    r.set_defaults(func=_render)
    s = wsub.add_parser("sheet", help="contact sheet PNG of a folder with cameras.json")
    s.add_argument("folder", metavar="FOLDER", help="folder with cameras.json (or images/*.jpg)")
    s.add_argument("--out", default=None, help="PNG path (default FOLDER/sheet.png)")
    s.add_argument("--json", action="store_true", help=JSON_HELP)
    s.set_defaults(func=_sheet)
    ls = wsub.add_parser("list", help="list the scenes and their photo counts")
    ls.add_argument("--json", action="store_true", help=JSON_HELP)
    ls.set_defaults(func=_list)
    p.set_defaults(func=lambda args: p.print_help() or 2)  # no action given
