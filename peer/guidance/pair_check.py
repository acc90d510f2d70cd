"""The epipolar check of a target carried from one store photo to another (peer.guidance.target).

``PhotoPairCheck`` is the ``check`` that ``carry_targets`` / ``propagate`` / ``_checked`` call:
``check(a, b, p_a, p_b)`` keeps p_b (snapped onto the epipolar line of p_a) when it obeys the
two photos' geometry, ``check.has_geometry(a, b)`` says whether they have one, ``check.line(a, b,
p_a)`` gives that line. The geometry is a robust F from their descriptor matches and shared
words (the t_k = 0.9 dictionary alone shares too few words between two photos), cached by the
session (peer.guidance.photos.SessionPhotos.photo_pair).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from peer.geometry.fundamental import TwoView, epipolar_lines
from peer.guidance.target import epipolar_check


class PhotoPairCheck:
    """``pair(a, b)``: the F from store photo a to b (None: no reliable one); ``photos``: the
    photos the target may be carried between (a photo not in it, like I_d given as an image, has
    no geometry: its points pass unchecked); ``tol_px``: distance from the epipolar line, px."""

    def __init__(self, pair: Callable[[str, str], TwoView | None], photos: Mapping[str, object],
                 tol_px: float) -> None:
        self.pair, self.photos, self.tol_px = pair, photos, tol_px

    def __call__(self, a: str, b: str, p_a: np.ndarray, p_b: np.ndarray) -> np.ndarray | None:
        """p_b (2,) px snapped onto the epipolar line of p_a (2,) px in b, or None when it is off it."""
        if a not in self.photos or b not in self.photos:
            return p_b  # no geometry to check against (I_d given as an image)
        tv = self.pair(a, b)
        return None if tv is None else epipolar_check(tv, p_a, p_b, self.tol_px)

    def has_geometry(self, a: str, b: str) -> bool:
        return a in self.photos and b in self.photos and self.pair(a, b) is not None

    def line(self, a: str, b: str, p_a: np.ndarray) -> np.ndarray | None:
        """The epipolar line (3,) of p_a (2,) px in photo b, a x + b y + c = 0; None without geometry."""
        tv = self.pair(a, b) if a in self.photos and b in self.photos else None
        return None if tv is None else epipolar_lines(tv.F, np.asarray(p_a, np.float64).reshape(1, 2))[0]
