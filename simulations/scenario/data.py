"""Where the real photo sets are (lund-door, herz-jesus-p25, ...), and photo folders made from them.

The sets are not part of the package: ``data_dir`` finds them, in this order, at
``--data DIR`` (the ``given`` argument), ``$HAVEALOOK_DATA``, ``../shared/data`` relative to the
current directory, ``../shared/data`` relative to the source tree (a checkout). A set is a folder
``<data>/<set>/images/`` of JPEG or PNG photos.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

DATA_ENV = "HAVEALOOK_DATA"
PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png")
_TREE_DATA = Path(__file__).resolve().parents[3] / "shared" / "data"  # beside a checkout of the repository


def data_dir(given: str | os.PathLike | None = None, photo_set: str | None = None) -> Path:
    """The folder holding the real photo sets (see the module docstring); FileNotFoundError naming
    every place looked at when none has them (or none has ``photo_set``)."""
    if given is not None:
        places = [("--data", Path(given))]
    elif os.environ.get(DATA_ENV):
        places = [(f"${DATA_ENV}", Path(os.environ[DATA_ENV]))]
    else:
        places = [("the current directory", Path.cwd().parent / "shared" / "data"), ("the source tree", _TREE_DATA)]
    for _, p in places:
        if p.is_dir() and (photo_set is None or (p / photo_set / "images").is_dir()):
            return p
    want = f"photo set {photo_set!r}" if photo_set else "the real photo sets"
    tried = "; ".join(f"{p} ({how})" for how, p in places)
    raise FileNotFoundError(f"{want} not found; looked in {tried}: give --data DIR or set ${DATA_ENV}")


def photo_paths(photo_set: str, data: str | os.PathLike | None = None) -> list[Path]:
    """Every photo of a set, in name order."""
    src = data_dir(data, photo_set) / photo_set / "images"
    paths = sorted(p for p in src.iterdir() if p.suffix.lower() in PHOTO_SUFFIXES)
    if not paths:
        raise FileNotFoundError(f"no photos (.jpg, .jpeg, .png) in {src}")
    return paths


def real_photos(photo_set: str, indices: Sequence[int], scale: float = 0.4,
                data: str | os.PathLike | None = None) -> list[np.ndarray]:
    """Photos ``indices`` (in name order) of a set, BGR uint8, downscaled by ``scale``."""
    paths = photo_paths(photo_set, data)
    out = []
    for i in indices:
        img = cv2.imread(str(paths[int(i)]))
        if img is None:
            raise ValueError(f"cannot read {paths[int(i)]}")
        out.append(cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    return out


def write_folder(folder: str | os.PathLike, images: Sequence[np.ndarray], prefix: str) -> Path:
    """A photo folder for a folder peer: ``<prefix><i>.jpg`` (quality 92) for each image."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(images):
        cv2.imwrite(str(d / f"{prefix}{i}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 92])
    return d
