"""Which K a photo of a folder gets, from where the user has it, in one documented order.

Precedence (the first that gives a K wins), logged per photo at INFO:
1. an explicit option: --focal PX or --fov DEG (principal point at the image centre);
2. cameras.json: the one given (--cameras FILE) or found in the folder or its parent;
3. a COLMAP model: the folder given (--colmap DIR) or found at DIR, DIR/sparse/0, DIR/sparse,
   DIR/../sparse/0 or DIR/../sparse; text (cameras.txt + images.txt) or binary through pycolmap;
4. the photo's EXIF focal length (35 mm equivalent, or focal length with focal plane resolution);
5. none: the photo has no K (guidance then gives a direction but no turn in degrees).

cameras.json and COLMAP entries are matched by file name (COLMAP's NAME may carry a folder: its
last part counts). An entry for another image size is scaled when the aspect ratio agrees (a
resized copy), else passed over with a warning. A pose (cameras.json R, t or COLMAP's) comes with K
when the same source has one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from peer.intrinsics.camera_info import CameraInfo, focal_from_fov, k_from_focal
from peer.intrinsics.cameras_json import find_cameras_json, read_cameras_json
from peer.intrinsics.colmap_bin import find_colmap_binary, read_colmap_binary
from peer.intrinsics.colmap_text import find_colmap_text, read_colmap_text
from peer.intrinsics.exif import read_exif_intrinsics

log = logging.getLogger("havealook.intrinsics")

PRECEDENCE = ("option", "cameras.json", "colmap", "exif", "none")


@dataclass(frozen=True)
class IntrinsicsConfig:
    """Defaults of the intrinsics lookup."""

    size_rel_tol: float = 0.01  # a model for another image size is scaled when sx, sy agree within this share
    colmap_dirs: tuple[str, ...] = (".", "sparse/0", "sparse", "../sparse/0", "../sparse")  # looked for, from DIR
    exif: bool = True  # read EXIF focal lengths (step 4)


@dataclass(frozen=True)
class IntrinsicsOptions:
    """What the user gave: at most one of focal_px / fov_deg; files that replace the auto-detected ones."""

    focal_px: float | None = None  # --focal: focal length in pixels of every photo (and the live view)
    fov_deg: float | None = None  # --fov: horizontal field of view in degrees of every photo
    cameras: str | None = None  # --cameras: a cameras.json (default: DIR/cameras.json or DIR/../cameras.json)
    colmap: str | None = None  # --colmap: a COLMAP model folder (default: see IntrinsicsConfig.colmap_dirs)
    auto: bool = True  # look for cameras.json and a COLMAP model beside the photos

    def __post_init__(self) -> None:
        if self.focal_px is not None and self.fov_deg is not None:
            raise ValueError("give --focal or --fov, not both")
        if self.focal_px is not None and not self.focal_px > 0:
            raise ValueError(f"--focal must be a positive number of pixels, got {self.focal_px}")
        if self.fov_deg is not None and not 0 < self.fov_deg < 180:
            raise ValueError(f"--fov must be between 0 and 180 degrees, got {self.fov_deg}")


def find_colmap_model(photos_dir: str | Path, config: IntrinsicsConfig = IntrinsicsConfig()) -> Path | None:
    """The first folder among config.colmap_dirs (relative to photos_dir) holding a COLMAP model."""
    d = Path(photos_dir)
    for rel in config.colmap_dirs:
        cand = (d / rel).resolve()
        if find_colmap_text(cand) or find_colmap_binary(cand):
            return cand
    return None


def read_colmap_model(model_dir: str | Path) -> dict[str, CameraInfo]:
    """image NAME -> CameraInfo of a COLMAP model folder: the text files when present, else the
    binary ones through pycolmap (IntrinsicsError with an install hint when pycolmap is missing)."""
    d = Path(model_dir)
    if find_colmap_text(d):
        return read_colmap_text(d)
    if find_colmap_binary(d):
        return read_colmap_binary(d)
    raise FileNotFoundError(f"no COLMAP model (cameras.txt + images.txt, or cameras.bin + images.bin) in {d}")


def _by_file_name(entries: dict[str, CameraInfo]) -> dict[str, CameraInfo]:
    """Entries keyed by their last path part too (COLMAP NAMEs may be 'images/x.jpg'), where unique."""
    out = dict(entries)
    base: dict[str, list[str]] = {}
    for name in entries:
        base.setdefault(PurePosixPath(name.replace("\\", "/")).name, []).append(name)
    for b, names in base.items():
        if len(names) == 1 and b not in out:
            out[b] = entries[names[0]]
    return out


class IntrinsicsResolver:
    """K (and pose) per photo of one folder, by the precedence in this module's docstring.

    The folder's camera files are read once, here (none when --focal/--fov is given): a malformed
    file raises IntrinsicsError naming the file and line; a file named in the options that does not
    exist raises FileNotFoundError."""

    def __init__(
        self,
        photos_dir: str | Path,
        options: IntrinsicsOptions = IntrinsicsOptions(),
        config: IntrinsicsConfig = IntrinsicsConfig(),
    ) -> None:
        self.photos_dir, self.options, self.config = Path(photos_dir), options, config
        if options.focal_px is not None or options.fov_deg is not None:  # the option wins: no file is read
            self.cameras_json_path = self.colmap_path = None
            self._json, self._colmap = {}, {}
            return
        cj = Path(options.cameras) if options.cameras else (find_cameras_json(photos_dir) if options.auto else None)
        if options.cameras and not cj.is_file():
            raise FileNotFoundError(f"cameras file not found: {cj}")
        self.cameras_json_path = cj
        self._json = _by_file_name(read_cameras_json(cj)) if cj else {}
        cm = (
            Path(options.colmap)
            if options.colmap
            else (find_colmap_model(photos_dir, config) if options.auto else None)
        )
        self.colmap_path = cm
        self._colmap = _by_file_name(read_colmap_model(cm)) if cm else {}
        if cj:
            log.info("intrinsics: %s (%d cameras)", cj, len(self._json))
        if cm:
            log.info("intrinsics: COLMAP model %s (%d images)", cm, len(self._colmap))

    def _from_file(self, table: dict[str, CameraInfo], what: str, name: str, w: int, h: int) -> CameraInfo | None:
        info = table.get(name)
        if info is None:
            return None
        fitted = info.fitted_to(w, h, self.config.size_rel_tol)
        if fitted is None:
            log.warning(
                "intrinsics %s: %s is for %sx%s, the image is %dx%d: not used",
                name,
                what,
                info.width,
                info.height,
                w,
                h,
            )
        return fitted

    def lookup(self, path: str | Path, width: int, height: int) -> CameraInfo | None:
        """The CameraInfo of the photo at path (decoded size width x height px), or None; one INFO line."""
        name = Path(path).name
        info = self._lookup(Path(path), name, int(width), int(height))
        log.info(
            "intrinsics %s: %s",
            name,
            "none (no K: directions only, no turn in degrees)" if info is None else info.describe(),
        )
        return info

    def _lookup(self, path: Path, name: str, w: int, h: int) -> CameraInfo | None:
        o = self.options
        if o.focal_px is not None:
            return CameraInfo(
                K=k_from_focal(o.focal_px, w, h), source="option", width=w, height=h, note=f"--focal {o.focal_px:g}"
            )
        if o.fov_deg is not None:
            return CameraInfo(
                K=k_from_focal(focal_from_fov(o.fov_deg, w), w, h),
                source="option",
                width=w,
                height=h,
                note=f"--fov {o.fov_deg:g}",
            )
        for table, what in ((self._json, "cameras.json"), (self._colmap, "the COLMAP model")):
            info = self._from_file(table, what, name, w, h)
            if info is not None:
                return info
        if self.config.exif:
            info = read_exif_intrinsics(path)
            if info is not None:
                return info.fitted_to(w, h, self.config.size_rel_tol)
        return None
