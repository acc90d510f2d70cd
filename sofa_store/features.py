"""The features of one photo, as a phone computes them before it publishes (peer/features.py)
and as the store keeps them. Pure data; no I/O."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DESCRIPTOR_DIM = 128


@dataclass(frozen=True)
class Features:
    keypoints: np.ndarray  # (N, 2) float32, pixel x, y in the photo
    descriptors: np.ndarray  # (N, 128) uint8, RootSIFT scaled so that 255 ~ 0.5 (see peer/features.py)
    scales: np.ndarray  # (N,) float32, keypoint size in pixels (OpenCV KeyPoint.size)
    angles: np.ndarray  # (N,) float32, keypoint orientation in degrees (OpenCV KeyPoint.angle)
    width: int  # photo width, pixels
    height: int  # photo height, pixels

    def __post_init__(self) -> None:
        n = len(self.keypoints)
        if self.keypoints.ndim != 2 or self.keypoints.shape[1] != 2:
            raise ValueError(f"keypoints must be (N, 2), got {self.keypoints.shape}")
        if self.descriptors.shape != (n, DESCRIPTOR_DIM):
            raise ValueError(f"descriptors must be ({n}, {DESCRIPTOR_DIM}), got {self.descriptors.shape}")
        if self.descriptors.dtype != np.uint8:
            raise ValueError(f"descriptors must be uint8, got {self.descriptors.dtype}")
        if self.scales.shape != (n,) or self.angles.shape != (n,):
            raise ValueError(f"scales and angles must be ({n},), got {self.scales.shape}, {self.angles.shape}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"photo size must be positive, got {self.width}x{self.height}")

    def __len__(self) -> int:
        return len(self.keypoints)

    def descriptors_float(self) -> np.ndarray:
        """(N, 128) float32 unit-norm descriptors for matching and clustering."""
        d = self.descriptors.astype(np.float32)
        n = np.linalg.norm(d, axis=1, keepdims=True)
        return d / np.maximum(n, 1e-12)
