"""cameras.json: K (and R, t) per file name, the convention of ../shared/data and `havealook world render`.

    {"convention": "x_pix ~ K (R X_world + t); R,t world-to-camera; ...",
     "image_dir": "images",
     "cameras": {"<file name>": {"K": 3x3, "R": 3x3, "t": 3, "width": W, "height": H}}}

Only "cameras" and each entry's "K" are required; R and t (together), width and height are optional.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from peer.intrinsics.camera_info import CameraInfo, IntrinsicsError

FILE_NAME = "cameras.json"


def find_cameras_json(photos_dir: str | Path) -> Path | None:
    """The cameras.json that belongs to a photo folder: in the folder itself or in its parent
    (../shared/data keeps images/ beside cameras.json); None when there is none."""
    d = Path(photos_dir)
    for cand in (d / FILE_NAME, d.parent / FILE_NAME):
        if cand.is_file():
            return cand
    return None


def _line_of(text: str, name: str) -> int | None:
    """1-based line where the key "name" first appears in the JSON text (for error messages)."""
    m = re.search(re.escape(json.dumps(name)) + r"\s*:", text)
    return None if m is None else text.count("\n", 0, m.start()) + 1


def _matrix(v: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be numbers: {exc}") from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be {'x'.join(map(str, shape))} finite numbers, got {v!r}"[:200])
    return a


def _entry(name: str, v: Any) -> CameraInfo:
    if not isinstance(v, dict):
        raise ValueError("entry must be an object with K")
    if "K" not in v:
        raise ValueError("entry has no K")
    K = _matrix(v["K"], (3, 3), "K")
    R = t = None
    if ("R" in v) != ("t" in v):
        raise ValueError("R and t come together (both or neither)")
    if "R" in v:
        R, t = _matrix(v["R"], (3, 3), "R"), _matrix(v["t"], (3,), "t")
    size = []
    for key in ("width", "height"):
        s = v.get(key)
        if s is not None and (not isinstance(s, int) or isinstance(s, bool) or s <= 0):
            raise ValueError(f"{key} must be a positive integer, got {s!r}")
        size.append(s)
    return CameraInfo(K=K, source="cameras.json", width=size[0], height=size[1], R=R, t=t)


def read_cameras_json(path: str | Path) -> dict[str, CameraInfo]:
    """File name -> CameraInfo of every entry of a cameras.json.

    Raises FileNotFoundError when the file is missing and IntrinsicsError (a ValueError) with one
    line "PATH:LINE: reason" when it is not valid JSON or an entry is malformed."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"cameras file not found: {p}")
    text = p.read_text(encoding="utf-8", errors="replace")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise IntrinsicsError(p, f"not valid JSON: {exc.msg} (column {exc.colno})", exc.lineno) from None
    if not isinstance(doc, dict) or not isinstance(doc.get("cameras"), dict):
        raise IntrinsicsError(p, 'expected an object with "cameras": {file name: {"K": 3x3, ...}}', 1)
    out: dict[str, CameraInfo] = {}
    for name, v in doc["cameras"].items():
        try:
            out[name] = _entry(name, v)
        except ValueError as exc:
            raise IntrinsicsError(p, f"camera {name!r}: {exc}", _line_of(text, name)) from None
    return out


def known_K(photos_dir: str | Path, given: str | Path | None = None) -> dict[str, np.ndarray]:
    """File name -> K (3, 3) from the cameras.json given, or else the one found beside photos_dir
    ({} when there is none). FileNotFoundError when `given` does not exist; IntrinsicsError when
    the file is malformed."""
    path = Path(given) if given else find_cameras_json(photos_dir)
    if path is None:
        return {}
    return {name: info.K for name, info in read_cameras_json(path).items()}
