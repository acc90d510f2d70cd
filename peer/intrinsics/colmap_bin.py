"""COLMAP binary models (cameras.bin, images.bin) through pycolmap, the optional `sfm` extra."""

from __future__ import annotations

from pathlib import Path

from peer.intrinsics.camera_info import CameraInfo, IntrinsicsError
from peer.intrinsics.colmap_text import MODELS

NO_PYCOLMAP = (
    "reading a COLMAP binary model (.bin) needs pycolmap: pip install 'havealook[sfm]' "
    "(or convert it: colmap model_converter --input_path DIR --output_path DIR --output_type TXT)"
)


def find_colmap_binary(model_dir: str | Path) -> bool:
    """Whether model_dir holds a COLMAP binary model (cameras.bin and images.bin)."""
    d = Path(model_dir)
    return (d / "cameras.bin").is_file() and (d / "images.bin").is_file()


def read_colmap_binary(model_dir: str | Path) -> dict[str, CameraInfo]:
    """image NAME -> CameraInfo (K from the camera's focal lengths and principal point, world-to-
    camera R and t for images with a pose) of a COLMAP binary model folder.

    Raises IntrinsicsError (naming the folder) with an install hint when pycolmap is not
    installed, and when pycolmap cannot read the folder."""
    d = Path(model_dir)
    try:
        import pycolmap  # the optional `sfm` extra; only this reader needs it
    except ModuleNotFoundError:
        raise IntrinsicsError(d, NO_PYCOLMAP) from None
    if not find_colmap_binary(d):
        raise FileNotFoundError(f"no cameras.bin and images.bin in {d}")
    try:
        rec = pycolmap.Reconstruction(str(d))
    except (RuntimeError, ValueError) as exc:
        raise IntrinsicsError(d, f"pycolmap cannot read the model: {exc}") from None
    out: dict[str, CameraInfo] = {}
    for im in rec.images.values():
        cam = rec.cameras[im.camera_id]
        s = cam.model.name
        # pycolmap 4 has Image.cam_from_world() and has_pose; 3.x a cam_from_world property and registered
        posed = bool(im.has_pose) if hasattr(im, "has_pose") else bool(im.registered)
        R = t = None
        if posed:
            pose = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
            R, t = pose.rotation.matrix(), pose.translation
        out[im.name] = CameraInfo(
            K=cam.calibration_matrix(),
            source="colmap",
            width=int(cam.width),
            height=int(cam.height),
            R=R,
            t=t,
            model=s,
            distortion=tuple(float(v) for v in cam.params[_pinhole_params(s) :]),
        )
    return out


def _pinhole_params(model: str) -> int:
    """How many leading PARAMS of a COLMAP model are focal lengths and principal point."""
    spec = MODELS.get(model)
    return 3 if spec is None else max(spec.fx, spec.fy, spec.cx, spec.cy) + 1
