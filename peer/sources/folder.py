"""A folder of photos: shares every image in it; its "live camera" is one of them, fixed.

Such a peer can answer a look request with a single step (where to turn), but nobody turns it.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from peer.features import IMAGE_SUFFIXES, read_image
from peer.sources.base import ImageSource, SourcePhoto

_BAD = re.compile(r"[^A-Za-z0-9_-]")


def photo_id_for(path: Path) -> str:
    """A valid photo id from a file name: stem with other characters replaced by '_'."""
    return _BAD.sub("_", path.stem)[:64] or "photo"


class FolderSource(ImageSource):
    kind = "folder"
    live = False

    def __init__(self, folder: str | Path, live_index: int = -1, K: np.ndarray | None = None) -> None:
        """folder: directory of images (sorted by name); live_index: which one is the fixed view."""
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ValueError(f"photo folder {self.folder} does not exist or is not a directory")
        self.paths = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise ValueError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {self.folder}")
        ids = [photo_id_for(p) for p in self.paths]
        if len(set(ids)) != len(ids):
            raise ValueError(f"two images in {self.folder} map to the same photo id")
        self._ids = ids
        self._live = self.paths[live_index]
        self._K = None if K is None else np.asarray(K, float).reshape(3, 3)

    def photos(self) -> list[SourcePhoto]:
        """Read when asked: a corrupt file raises ValueError naming it (peer.features.read_image)."""
        pairs = zip(self._ids, self.paths, strict=True)
        return [SourcePhoto(i, read_image(p), self._K, {"file": p.name}) for i, p in pairs]

    @property
    def K(self) -> np.ndarray | None:
        return self._K

    def frame(self) -> np.ndarray:
        return read_image(self._live)
