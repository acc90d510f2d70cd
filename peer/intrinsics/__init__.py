"""Camera intrinsics from where users have them: cameras.json, COLMAP models, EXIF, or an option.

Precedence per photo (peer.intrinsics.resolve): explicit option (--focal / --fov) > cameras.json >
COLMAP model (text, or .bin through pycolmap) > EXIF focal length > none. Each module is a small
parser (files are read, nothing else): camera_info (the CameraInfo value, K helpers, quaternions),
cameras_json, colmap_text, colmap_bin, colmap_write (export), exif, resolve.
"""

from peer.intrinsics.camera_info import CameraInfo, IntrinsicsError, pose_from_meta, pose_meta
from peer.intrinsics.cameras_json import find_cameras_json, read_cameras_json
from peer.intrinsics.colmap_text import read_colmap_text
from peer.intrinsics.colmap_write import ExportPhoto, write_colmap_text
from peer.intrinsics.exif import read_exif_intrinsics
from peer.intrinsics.resolve import (
    PRECEDENCE,
    IntrinsicsConfig,
    IntrinsicsOptions,
    IntrinsicsResolver,
    read_colmap_model,
)

__all__ = [
    "PRECEDENCE",
    "CameraInfo",
    "ExportPhoto",
    "IntrinsicsConfig",
    "IntrinsicsError",
    "IntrinsicsOptions",
    "IntrinsicsResolver",
    "find_cameras_json",
    "pose_from_meta",
    "pose_meta",
    "read_cameras_json",
    "read_colmap_model",
    "read_colmap_text",
    "read_exif_intrinsics",
    "write_colmap_text",
]
