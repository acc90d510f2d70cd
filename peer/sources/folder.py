"""A folder of photos: shares every image in it; its "live camera" is one of them, fixed.

Such a peer can answer a look request with a single step (where to turn), but nobody turns it.
Each photo gets its intrinsics K (and pose, when a model has one) from where the user has them,
in the order of peer.intrinsics.resolve: --focal/--fov > cameras.json > COLMAP model > EXIF > none.
A file that cannot be read is skipped with one warning line (strict: it stops the peer instead).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from peer.features import IMAGE_SUFFIXES, read_image
from peer.intrinsics.camera_info import CameraInfo, pose_meta
from peer.intrinsics.resolve import IntrinsicsOptions, IntrinsicsResolver
from peer.sources.base import ImageSource, SourcePhoto

log = logging.getLogger("havealook.sources")

_BAD = re.compile(r"[^A-Za-z0-9_-]")


def photo_id_for(path: Path) -> str:
    """A valid photo id from a file name: stem with other characters replaced by '_'."""
    return _BAD.sub("_", path.stem)[:64] or "photo"


class FolderSource(ImageSource):
    kind = "folder"
    live = False

    def __init__(
        self,
        folder: str | Path,
        live_index: int = -1,
        K: np.ndarray | None = None,
        intrinsics: IntrinsicsOptions | None = None,
        strict: bool = False,
    ) -> None:
        """folder: directory of images (sorted by name); live_index: which one is the fixed view.

        K (3, 3): one K for every photo (as --focal would give, but with its own principal point);
        intrinsics: where else K comes from (default: the folder's cameras.json / COLMAP model,
        then EXIF); strict: an unreadable photo raises instead of being skipped with a warning.
        A malformed camera file raises IntrinsicsError (naming file and line) here."""
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ValueError(f"photo folder {self.folder} does not exist or is not a directory")
        self.paths = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        if not self.paths:
            raise ValueError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {self.folder}")
        ids = [photo_id_for(p) for p in self.paths]
        if len(set(ids)) != len(ids):
            raise ValueError(f"two images in {self.folder} map to the same photo id")
        self._ids = ids
        self._live_index = live_index
        self.strict = bool(strict)
        self._fixed_K = None if K is None else np.asarray(K, float).reshape(3, 3)
        self.resolver = IntrinsicsResolver(self.folder, intrinsics or IntrinsicsOptions())
        self._infos: dict[Path, CameraInfo | None] = {}
        self._live: Path | None = None
        self.skipped: list[str] = []  # file names skipped as unreadable (warned once each)

    def _read(self, path: Path) -> np.ndarray | None:
        """The image, or None (one warning line) when it cannot be read and strict is off."""
        try:
            return read_image(path)
        except (ValueError, FileNotFoundError) as exc:  # corrupt, truncated, empty or vanished
            if self.strict:
                raise ValueError(f"{exc} (--strict: stopping)") from None
            if path.name not in self.skipped:
                self.skipped.append(path.name)
                log.warning("skipping %s: %s", path.name, exc)
            return None

    def _info(self, path: Path, image: np.ndarray) -> CameraInfo | None:
        if path not in self._infos:
            h, w = image.shape[:2]
            if self._fixed_K is not None:
                self._infos[path] = CameraInfo(K=self._fixed_K, source="option", width=w, height=h)
            else:
                self._infos[path] = self.resolver.lookup(path, w, h)
        return self._infos[path]

    def photos(self) -> list[SourcePhoto]:
        """Every readable photo with its K (None when unknown) and meta: file name, where K came
        from, and the pose (pose_q*, pose_t*: world-to-camera) when the camera file gives one."""
        out = []
        for pid, p in zip(self._ids, self.paths, strict=True):
            img = self._read(p)
            if img is None:
                continue
            info = self._info(p, img)
            meta: dict = {"file": p.name}
            if info is not None:
                meta["K_source"] = info.source
                if info.R is not None and info.t is not None:
                    meta.update(pose_meta(info.R, info.t))
            out.append(SourcePhoto(pid, img, None if info is None else info.K, meta))
        if self.skipped:
            log.warning(
                "%d of %d photos in %s skipped (unreadable): %s",
                len(self.skipped),
                len(self.paths),
                self.folder,
                ", ".join(self.skipped),
            )
        if not out:
            raise ValueError(f"no readable images in {self.folder}")
        no_k = sum(p.K is None for p in out)
        if no_k:
            log.warning(
                "%d of %d photos in %s have no intrinsics K: answers give a direction, no turn in degrees "
                "(give --fov DEG or --focal PX, a cameras.json or a COLMAP model)",
                no_k,
                len(out),
                self.folder,
            )
        return out

    def _live_view(self) -> tuple[Path, np.ndarray]:
        """The fixed view: the photo at live_index, or (not strict) the nearest readable one before it."""
        if self._live is not None:
            img = self._read(self._live)
            if img is not None:
                return self._live, img
        start = self._live_index % len(self.paths)
        for k in range(start, start - len(self.paths), -1):
            p = self.paths[k % len(self.paths)]
            img = self._read(p)
            if img is not None:
                self._live = p
                return p, img
        raise ValueError(f"no readable images in {self.folder}")

    @property
    def K(self) -> np.ndarray | None:
        """(3, 3) K of the fixed view (what guidance turns in degrees with), None when unknown."""
        p, img = self._live_view()
        info = self._info(p, img)
        return None if info is None else info.K

    def frame(self) -> np.ndarray:
        return self._live_view()[1]
