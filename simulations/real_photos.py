"""Real photo sets (../shared/data/*/cameras.json) and a virtual phone inside a real photo.

    ps = load_photo_set("herz-jesus-p25")        # or a folder path
    ps.names, ps.cameras[name], ps.image_path(name), ps.image(name)
    phone = VirtualPhone(ps.image(name), ps.cameras[name], x0=100, y0=150)   # 1280x720 crop
    phone.rotate(R_delta); img = phone.frame(); cam = phone.camera

A crop shifts the principal point by its offset and keeps the rest of K, so the phone's camera is
exact; a pure rotation of the phone is the homography K R K^-1 applied to the photo, so the phone
can turn inside the photo (pixels that fall outside the photo are black, see ``valid``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from peer.geometry.camera import Camera
from simulations.rotating import slerp_rotations

DATA_ROOT = Path(__file__).resolve().parents[2] / "shared" / "data"  # ../shared/data beside the repository


@dataclass
class PhotoSet:
    """A folder of photos with ground-truth cameras."""

    root: Path  # the set's folder
    names: list[str]  # photo file names, sorted
    cameras: dict[str, Camera]  # ground-truth camera of each photo
    image_dir: Path  # where the photos are

    def image_path(self, name: str) -> Path:
        if name not in self.cameras:
            raise ValueError(f"no photo {name!r} in {self.root}")
        return self.image_dir / name

    def image(self, name: str) -> np.ndarray:
        """Photo `name` as (H, W, 3) uint8 BGR; ValueError when unreadable or of the wrong size."""
        path = self.image_path(name)
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"cannot read image {path}")
        cam = self.cameras[name]
        if img.shape[:2] != (cam.height, cam.width):
            raise ValueError(f"{path} is {img.shape[1]}x{img.shape[0]}, cameras.json says {cam.width}x{cam.height}")
        return img


def load_photo_set(name_or_path: str | Path, root: Path | None = None) -> PhotoSet:
    """Load a set by folder path or by name under ../shared/data (root overrides that folder)."""
    p = Path(name_or_path)
    if not (p / "cameras.json").is_file():
        p = (DATA_ROOT if root is None else Path(root)) / str(name_or_path)
    meta_path = p / "cameras.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"no cameras.json in {p}")
    try:
        meta = json.loads(meta_path.read_text())
        cams = {n: Camera.from_json(d) for n, d in meta["cameras"].items()}
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"malformed {meta_path}: {exc}") from exc
    if not cams:
        raise ValueError(f"{meta_path} lists no cameras")
    return PhotoSet(root=p, names=sorted(cams), cameras=cams, image_dir=p / meta.get("image_dir", "."))


class VirtualPhone:
    """A phone's narrower view inside a real photo, which can rotate about the photo's centre.

    photo: (H, W, 3) uint8; camera: the photo's camera; (x0, y0, width, height): the crop in the
    photo at zero rotation (width <= 1280, height <= 720 by default, inside the photo).
    """

    def __init__(
        self,
        photo: np.ndarray,
        camera: Camera,
        x0: int | None = None,
        y0: int | None = None,
        width: int = 1280,
        height: int = 720,
    ) -> None:
        H, W = photo.shape[:2]
        if (W, H) != (camera.width, camera.height):
            raise ValueError(f"photo is {W}x{H} but its camera is {camera.width}x{camera.height}")
        width, height = int(width), int(height)
        if not (0 < width <= W and 0 < height <= H):
            raise ValueError(f"crop {width}x{height} does not fit in the {W}x{H} photo")
        x0 = (W - width) // 2 if x0 is None else int(x0)
        y0 = (H - height) // 2 if y0 is None else int(y0)
        if not (0 <= x0 <= W - width and 0 <= y0 <= H - height):
            raise ValueError(f"crop at ({x0}, {y0}) of {width}x{height} leaves the {W}x{H} photo")
        self.photo = photo
        self.photo_camera = camera
        self.crop = (x0, y0, width, height)
        self._base = camera.cropped(x0, y0, width, height)
        self.R_delta = np.eye(3)  # rotation of the phone relative to the photo (camera frame)

    @property
    def camera(self) -> Camera:
        """The phone's current camera (exact: crop + rotation about the photo's centre)."""
        return self._base.rotated(self.R_delta)

    def homography(self) -> np.ndarray:
        """H (3, 3) mapping phone pixels to photo pixels: K_photo R_delta^T K_phone^-1."""
        return self.photo_camera.K @ self.R_delta.T @ np.linalg.inv(self._base.K)

    def rotate(self, R_delta: np.ndarray, steps: int = 0) -> list[np.ndarray]:
        """Turn the phone by R_delta (camera frame); returns `steps` preview frames along the way
        (the last one at the new orientation)."""
        R_delta = np.asarray(R_delta, float)
        start = self.R_delta
        end = R_delta @ start
        frames = []
        for R in slerp_rotations(start, end, steps):
            self.R_delta = R
            frames.append(self.frame())
        self.R_delta = end
        return frames

    def frame(self) -> np.ndarray:
        """What the phone sees now, (h, w, 3) uint8 (black outside the photo)."""
        _, _, w, h = self.crop
        return cv2.warpPerspective(
            self.photo,
            self.homography(),
            (w, h),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
        )

    def valid(self) -> np.ndarray:
        """(h, w) bool: phone pixels that fall inside the photo."""
        _, _, w, h = self.crop
        ones = np.full(self.photo.shape[:2], 255, np.uint8)
        m = cv2.warpPerspective(
            ones,
            self.homography(),
            (w, h),
            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
        )
        return m > 0

    def capture(self) -> np.ndarray:
        """A new photo from the phone (its camera: ``self.camera``), as RotatingCamera.capture."""
        return self.frame()

    def capture_photo(self) -> tuple[np.ndarray, Camera]:
        """A new photo from the phone: (image, camera)."""
        return self.frame(), self.camera
