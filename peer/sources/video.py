"""A video file or a webcam through OpenCV: shares a few frames as photos, previews the rest live."""

from __future__ import annotations

import cv2
import numpy as np

from peer.sources.base import ImageSource, SourcePhoto


class VideoSource(ImageSource):
    kind = "video"

    def __init__(
        self, src: str | int, n_photos: int = 5, every: int = 30, K: np.ndarray | None = None
    ) -> None:
        """src: file/URL, or a webcam index ("0"); the first n_photos frames taken every `every` frames
        are shared as photos."""
        if isinstance(src, str) and src.isdigit():
            src = int(src)
        self._cv2 = cv2
        self.cap = cv2.VideoCapture(src)
        if not self.cap.isOpened():
            raise ValueError(f"cannot open video source {src!r}")
        self.src, self.n_photos, self.every = src, int(n_photos), max(1, int(every))
        self._K = None if K is None else np.asarray(K, float).reshape(3, 3)
        self._shared: list[SourcePhoto] | None = None

    def _read(self) -> np.ndarray:
        ok, img = self.cap.read()
        if not ok and not isinstance(self.src, int):  # a file: loop back to the start
            self.cap.set(self._cv2.CAP_PROP_POS_FRAMES, 0)
            ok, img = self.cap.read()
        if not ok or img is None:
            raise ValueError(f"video source {self.src!r} gave no frame")
        return img

    def photos(self) -> list[SourcePhoto]:
        if self._shared is None:
            out = []
            for i in range(self.n_photos):
                for _ in range(self.every - 1):
                    self.cap.grab()
                out.append(SourcePhoto(f"frame{i:04d}", self._read(), self._K, {"frame": i * self.every}))
            self._shared = out
        return self._shared

    @property
    def K(self) -> np.ndarray | None:
        return self._K

    def frame(self) -> np.ndarray:
        return self._read()

    def close(self) -> None:
        self.cap.release()
