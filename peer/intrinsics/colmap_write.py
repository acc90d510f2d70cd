"""Write a COLMAP text model (cameras.txt, images.txt, an empty points3D.txt) from K and poses.

Photos with the same K and image size share one camera. A K with equal focal lengths is written as
SIMPLE_PINHOLE, otherwise PINHOLE (COLMAP has no skew: a K with skew is refused). A photo without a
known pose gets the identity pose (QW=1, T=0), which COLMAP's text format allows but reads as a
camera at the world origin: the caller says which ones those are.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from peer.intrinsics.camera_info import rotation_to_quat


@dataclass(frozen=True, eq=False)
class ExportPhoto:
    """One image to write. K (3, 3) pixels; R (3, 3), t (3,) world-to-camera or None (unknown)."""

    name: str  # NAME in images.txt: the image file name, no whitespace
    width: int
    height: int
    K: np.ndarray
    R: np.ndarray | None = None
    t: np.ndarray | None = None


def _fmt(v: float) -> str:
    return repr(float(v))  # shortest text that reads back to the same float


def camera_line(camera_id: int, K: np.ndarray, width: int, height: int) -> str:
    """One cameras.txt line for K (3, 3): SIMPLE_PINHOLE when fx == fy, else PINHOLE."""
    K = np.asarray(K, np.float64)
    if abs(K[0, 1]) > 1e-12 or abs(K[1, 0]) > 1e-12 or abs(K[2, 0]) > 1e-12 or abs(K[2, 1]) > 1e-12:
        raise ValueError(f"K has skew or is not upper triangular: COLMAP cannot write it: {K.tolist()}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if fx == fy:
        return f"{camera_id} SIMPLE_PINHOLE {width} {height} {_fmt(fx)} {_fmt(cx)} {_fmt(cy)}"
    return f"{camera_id} PINHOLE {width} {height} {_fmt(fx)} {_fmt(fy)} {_fmt(cx)} {_fmt(cy)}"


def write_colmap_text(out_dir: str | Path, photos: Sequence[ExportPhoto]) -> dict[str, int]:
    """Write out_dir/{cameras,images,points3D}.txt. Returns counts: images, cameras, posed, identity.

    Raises ValueError for a name with whitespace or repeated, or a K COLMAP cannot hold."""
    out = Path(out_dir)
    names = [p.name for p in photos]
    bad = [n for n in names if not n or any(c.isspace() for c in n)]
    if bad:
        raise ValueError(f"image names must be non-empty without whitespace: {bad[:3]}")
    if len(set(names)) != len(names):
        raise ValueError("two images would get the same NAME")
    cam_ids: dict[tuple, int] = {}
    cam_lines: list[str] = []
    img_lines: list[str] = []
    posed = 0
    for i, p in enumerate(photos, 1):
        K = np.asarray(p.K, np.float64)
        key = (int(p.width), int(p.height), *K.reshape(-1).tolist())
        if key not in cam_ids:
            cam_ids[key] = len(cam_ids) + 1
            cam_lines.append(camera_line(cam_ids[key], K, int(p.width), int(p.height)))
        if p.R is not None and p.t is not None:
            q, t = rotation_to_quat(p.R), np.asarray(p.t, np.float64).reshape(3)
            posed += 1
        else:
            q, t = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
            img_lines.append(f"# {p.name}: pose unknown, identity written")
        img_lines.append(" ".join([str(i), *map(_fmt, q), *map(_fmt, t), str(cam_ids[key]), p.name]))
        img_lines.append("")  # no 2D observations
    out.mkdir(parents=True, exist_ok=True)
    (out / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"# Number of cameras: {len(cam_lines)}\n" + "".join(f"{line}\n" for line in cam_lines)
    )
    (out / "images.txt").write_text(
        "# Image list with two lines of data per image:\n"
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
        "# Pose: world-to-camera, X_cam = R(Q) X_world + T\n"
        f"# Number of images: {len(photos)}, mean observations per image: 0\n"
        + "".join(f"{line}\n" for line in img_lines)
    )
    (out / "points3D.txt").write_text(
        "# 3D point list with one line of data per point:\n"
        "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
        "# Number of points: 0, mean track length: 0\n"
    )
    return {"images": len(photos), "cameras": len(cam_lines), "posed": posed, "identity": len(photos) - posed}
