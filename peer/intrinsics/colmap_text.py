"""COLMAP text models: cameras.txt (intrinsics) and images.txt (poses), read into CameraInfo per image.

cameras.txt, one camera a line:  CAMERA_ID MODEL WIDTH HEIGHT PARAMS...
images.txt, two lines an image:  IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME
                                 X Y POINT3D_ID ...   (the observations; may be an empty line)

COLMAP's pose is world-to-camera: X_cam = R(QW, QX, QY, QZ) X_world + (TX, TY, TZ), the camera
centre is -R^T t; the same convention as cameras.json. K is built from the model's focal lengths
and principal point; distortion parameters are kept in CameraInfo.distortion but not applied
(guidance uses a pinhole K).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from peer.intrinsics.camera_info import CameraInfo, IntrinsicsError, quat_to_rotation


@dataclass(frozen=True)
class ModelSpec:
    """Where a COLMAP camera model keeps its focal lengths and principal point in PARAMS."""

    n_params: int
    fx: int  # index of fx (or of the one f)
    fy: int  # index of fy (== fx for single-focal models)
    cx: int
    cy: int


# COLMAP's camera models (src/colmap/sensor/models.h), by name: parameter count and layout.
MODELS: dict[str, ModelSpec] = {
    "SIMPLE_PINHOLE": ModelSpec(3, 0, 0, 1, 2),  # f, cx, cy
    "PINHOLE": ModelSpec(4, 0, 1, 2, 3),  # fx, fy, cx, cy
    "SIMPLE_RADIAL": ModelSpec(4, 0, 0, 1, 2),  # f, cx, cy, k
    "RADIAL": ModelSpec(5, 0, 0, 1, 2),  # f, cx, cy, k1, k2
    "OPENCV": ModelSpec(8, 0, 1, 2, 3),  # fx, fy, cx, cy, k1, k2, p1, p2
    "OPENCV_FISHEYE": ModelSpec(8, 0, 1, 2, 3),  # fx, fy, cx, cy, k1, k2, k3, k4
    "FULL_OPENCV": ModelSpec(12, 0, 1, 2, 3),  # fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6
    "FOV": ModelSpec(5, 0, 1, 2, 3),  # fx, fy, cx, cy, omega
    "SIMPLE_RADIAL_FISHEYE": ModelSpec(4, 0, 0, 1, 2),  # f, cx, cy, k
    "RADIAL_FISHEYE": ModelSpec(5, 0, 0, 1, 2),  # f, cx, cy, k1, k2
    "THIN_PRISM_FISHEYE": ModelSpec(12, 0, 1, 2, 3),  # fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, sx1, sy1
}


@dataclass(frozen=True, eq=False)
class ColmapCamera:
    """One line of cameras.txt."""

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]

    @property
    def K(self) -> np.ndarray:
        """(3, 3) pinhole intrinsics from the model's focal lengths and principal point, pixels."""
        s = MODELS[self.model]
        p = self.params
        return np.array([[p[s.fx], 0.0, p[s.cx]], [0.0, p[s.fy], p[s.cy]], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> tuple[float, ...]:
        """The parameters after focal lengths and principal point (empty for pinhole models)."""
        s = MODELS[self.model]
        return tuple(self.params[max(s.fx, s.fy, s.cx, s.cy) + 1 :])


@dataclass(frozen=True, eq=False)
class ColmapImage:
    """The header line of one image in images.txt. R (3, 3), t (3,): world-to-camera."""

    image_id: int
    R: np.ndarray
    t: np.ndarray
    camera_id: int
    name: str


def _data_lines(path: Path) -> list[tuple[int, str]]:
    if not path.is_file():
        raise FileNotFoundError(f"COLMAP model file not found: {path}")
    with path.open(encoding="utf-8", errors="replace") as fh:
        return [(n, line.rstrip("\n\r")) for n, line in enumerate(fh, 1)]


def read_cameras_txt(path: str | Path) -> dict[int, ColmapCamera]:
    """camera id -> ColmapCamera. IntrinsicsError "PATH:LINE: reason" for a malformed line, an
    unknown model, a wrong parameter count or a repeated id."""
    p = Path(path)
    out: dict[int, ColmapCamera] = {}
    for n, line in _data_lines(p):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        tok = s.split()
        if len(tok) < 4:
            raise IntrinsicsError(p, f"expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS..., got {s[:80]!r}", n)
        model = tok[1].upper()
        if model not in MODELS:
            raise IntrinsicsError(p, f"unknown camera model {tok[1]!r} (known: {', '.join(MODELS)})", n)
        try:
            cid, w, h = int(tok[0]), int(tok[2]), int(tok[3])
            params = tuple(float(x) for x in tok[4:])
        except ValueError as exc:
            raise IntrinsicsError(p, f"not a number: {exc}", n) from None
        spec = MODELS[model]
        if len(params) != spec.n_params:
            raise IntrinsicsError(p, f"{model} needs {spec.n_params} parameters, got {len(params)}", n)
        if w <= 0 or h <= 0 or not all(np.isfinite(params)):
            raise IntrinsicsError(p, "width/height must be positive and parameters finite", n)
        if params[spec.fx] <= 0 or params[spec.fy] <= 0:
            raise IntrinsicsError(p, f"focal length must be positive, got {params[spec.fx]}", n)
        if cid in out:
            raise IntrinsicsError(p, f"camera id {cid} appears twice", n)
        out[cid] = ColmapCamera(cid, model, w, h, params)
    return out


def _is_points_line(s: str) -> bool:
    """An observations line: empty, or numbers in threes (an image line has 9 numbers and a name)."""
    tok = s.split()
    if len(tok) % 3:
        return False
    try:
        [float(x) for x in tok]
    except ValueError:
        return False
    return True


def read_images_txt(path: str | Path) -> dict[str, ColmapImage]:
    """image NAME -> ColmapImage (pose world-to-camera, camera id). The observations line after
    each image line is skipped (it may be empty). IntrinsicsError "PATH:LINE: reason" otherwise."""
    p = Path(path)
    lines = _data_lines(p)
    out: dict[str, ColmapImage] = {}
    i = 0
    while i < len(lines):
        n, line = lines[i]
        s = line.strip()
        i += 1
        if not s or s.startswith("#"):
            continue
        tok = s.split(maxsplit=9)
        if len(tok) < 10:
            raise IntrinsicsError(p, f"expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got {s[:80]!r}", n)
        try:
            iid, cid = int(tok[0]), int(tok[8])
            q = np.array([float(x) for x in tok[1:5]])
            t = np.array([float(x) for x in tok[5:8]])
        except ValueError as exc:
            raise IntrinsicsError(p, f"not a number: {exc}", n) from None
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))) or not 0.5 < np.linalg.norm(q) < 1.5:
            raise IntrinsicsError(p, f"quaternion must be (about) unit and finite, got {q.tolist()}", n)
        name = tok[9].strip()
        if name in out:
            raise IntrinsicsError(p, f"image name {name!r} appears twice", n)
        out[name] = ColmapImage(iid, quat_to_rotation(q), t, cid, name)
        if i < len(lines) and _is_points_line(lines[i][1].strip()) and not lines[i][1].lstrip().startswith("#"):
            i += 1  # the observations of this image
    return out


def find_colmap_text(model_dir: str | Path) -> bool:
    """Whether model_dir holds a COLMAP text model (cameras.txt and images.txt)."""
    d = Path(model_dir)
    return (d / "cameras.txt").is_file() and (d / "images.txt").is_file()


def read_colmap_text(model_dir: str | Path) -> dict[str, CameraInfo]:
    """image NAME -> CameraInfo (K, size, model, distortion, world-to-camera R and t) of a COLMAP
    text model folder. IntrinsicsError for malformed files or an image naming an unknown camera."""
    d = Path(model_dir)
    cams = read_cameras_txt(d / "cameras.txt")
    images = read_images_txt(d / "images.txt")
    out: dict[str, CameraInfo] = {}
    for name, im in images.items():
        cam = cams.get(im.camera_id)
        if cam is None:
            raise IntrinsicsError(d / "images.txt", f"image {name!r} names camera {im.camera_id}, not in cameras.txt")
        out[name] = CameraInfo(
            K=cam.K,
            source="colmap",
            width=cam.width,
            height=cam.height,
            R=im.R,
            t=im.t,
            model=cam.model,
            distortion=cam.distortion,
        )
    return out
