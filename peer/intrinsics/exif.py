"""Focal length from a photo's EXIF (phones and cameras write it), read with Pillow.

Two ways, in this order:
1. FocalLengthIn35mmFilm (mm): the focal length a 36 x 24 mm frame would need for the same field
   of view, defined on the diagonal (CIPA DC-008): f_px = f35 * diagonal_px / 43.27 (43.27 mm is
   the 36 x 24 mm diagonal). Right whatever the image's aspect ratio or resizing.
2. FocalLength (mm) with FocalPlaneXResolution / FocalPlaneYResolution (pixels per unit on the
   sensor) and FocalPlaneResolutionUnit (2 inch, 3 cm, 4 mm, 5 um; 1 or missing: inch, EXIF's
   default): f_px = f_mm * resolution / unit_mm. The resolution belongs to the image the camera
   wrote (PixelXDimension wide); a resized copy scales it.

The principal point is the image centre. The size is the one the decoded image has: OpenCV applies
the EXIF Orientation, so for orientations 5-8 (quarter turns) width and height swap, and so do the
sensor's x and y resolutions.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

from PIL import ExifTags, Image, UnidentifiedImageError

from peer.intrinsics.camera_info import CameraInfo, k_from_focal

log = logging.getLogger("havealook.intrinsics")

DIAGONAL_35MM = math.hypot(36.0, 24.0)  # mm, 43.27
UNIT_MM = {1: 25.4, 2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}  # FocalPlaneResolutionUnit -> mm
_T = ExifTags.Base


def _num(v: object) -> float | None:
    """An EXIF number (int, IFDRational, tuple (num, den)) as a positive finite float, else None."""
    if isinstance(v, tuple) and len(v) == 2:
        v = v[0] / v[1] if v[1] else None
    try:
        x = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return x if math.isfinite(x) and x > 0 else None


def read_exif_intrinsics(path: str | Path) -> CameraInfo | None:
    """CameraInfo (source "exif") from the photo's EXIF focal length, or None when the file has no
    usable focal length (no EXIF, no focal tags, zero values) or Pillow cannot open it."""
    p = Path(path)
    try:
        with Image.open(p) as img:
            w, h = img.size
            exif = img.getexif()
    except (OSError, UnidentifiedImageError, ValueError) as exc:  # not an image Pillow reads: no EXIF to use
        log.debug("no EXIF from %s: %s", p, exc)
        return None
    sub = exif.get_ifd(ExifTags.IFD.Exif)
    turned = exif.get(_T.Orientation) in (5, 6, 7, 8)
    if turned:
        w, h = h, w
    f35 = _num(sub.get(_T.FocalLengthIn35mmFilm))
    if f35 is not None:
        f = f35 * math.hypot(w, h) / DIAGONAL_35MM
        return CameraInfo(
            K=k_from_focal(f, w, h), source="exif", width=w, height=h, note=f"35 mm equivalent {f35:g} mm"
        )
    f_mm = _num(sub.get(_T.FocalLength))
    xres = _num(sub.get(_T.FocalPlaneXResolution))
    if f_mm is None or xres is None:
        return None
    yres = _num(sub.get(_T.FocalPlaneYResolution)) or xres
    unit = sub.get(_T.FocalPlaneResolutionUnit, 2)
    if unit not in UNIT_MM:
        return None
    # the resolution is for the image the camera wrote; a resized copy is smaller or larger
    exif_w = _num(sub.get(_T.ExifImageWidth))  # PixelXDimension: width of the image as written
    raw_w = h if turned else w  # stored (unturned) width of this file
    scale = raw_w / exif_w if exif_w else 1.0
    fx_sensor = f_mm * xres / UNIT_MM[unit] * scale
    fy_sensor = f_mm * yres / UNIT_MM[unit] * scale
    fx, fy = (fy_sensor, fx_sensor) if turned else (fx_sensor, fy_sensor)
    return CameraInfo(
        K=k_from_focal(fx, w, h, fy),
        source="exif",
        width=w,
        height=h,
        note=f"focal length {f_mm:g} mm, focal plane {xres:g} px per {UNIT_MM[unit]:g} mm",
    )
