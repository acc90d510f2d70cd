"""Build a peer's image source from the options of `havealook peer` (or a launcher's arguments)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # this module stays light (argparse only): `havealook --help` imports it
    from peer.sources.base import ImageSource


@dataclass(frozen=True)
class SourceOptions:
    """Exactly one of photos / video / world names the source; the rest only matter for a world."""

    photos: str | None = None  # a folder of photos (its last photo is the fixed view)
    video: str | None = None  # a video file or a webcam index through OpenCV
    world: str | None = None  # a seat in a synthetic world (the 'world' plug-in)
    seat: int = 0  # world: seat number of this peer
    seats: int | None = None  # world: number of seats sharing the crowd photos (None: the plug-in's)
    photos_per_seat: int | None = None  # world: photos this seat shares (None: the plug-in's)
    seed: int = 0  # world: world and user seed
    # photos: where K comes from (peer.intrinsics.resolve: option > cameras.json > COLMAP > EXIF > none)
    focal_px: float | None = None  # photos: focal length in pixels of every photo (principal point: centre)
    fov_deg: float | None = None  # photos: horizontal field of view in degrees of every photo
    cameras: str | None = None  # photos: a cameras.json (None: DIR/cameras.json or DIR/../cameras.json)
    colmap: str | None = None  # photos: a COLMAP model folder, text or .bin (None: DIR[/sparse[/0]], DIR/../sparse[/0])
    strict: bool = False  # photos: an unreadable photo stops the peer (default: skipped with a warning)


def add_camera_arguments(p: argparse.ArgumentParser) -> None:
    """The options of a photo folder's intrinsics and bad files (--focal, --fov, --cameras, --colmap, --strict)."""
    g = p.add_argument_group(
        "camera intrinsics of --photos",
        "K per photo, first found: --focal/--fov > cameras.json > COLMAP model > EXIF focal length > none",
    )
    k = g.add_mutually_exclusive_group()
    k.add_argument("--focal", type=float, default=None, metavar="PX", help="focal length in pixels of every photo")
    k.add_argument("--fov", type=float, default=None, metavar="DEG", help="horizontal field of view of every photo")
    g.add_argument(
        "--cameras",
        default=None,
        metavar="FILE",
        help="cameras.json with K per file name (default: DIR/cameras.json or DIR/../cameras.json)",
    )
    g.add_argument(
        "--colmap",
        default=None,
        metavar="MODEL_DIR",
        help="COLMAP model (cameras.txt + images.txt, or .bin with pycolmap) (default: DIR, DIR/sparse/0, ...)",
    )
    g.add_argument(
        "--strict", action="store_true", help="stop at an unreadable photo (default: skip it with a warning)"
    )


def camera_options(args: argparse.Namespace) -> dict[str, Any]:
    """SourceOptions fields from the arguments add_camera_arguments defined."""
    return {
        "focal_px": getattr(args, "focal", None),
        "fov_deg": getattr(args, "fov", None),
        "cameras": getattr(args, "cameras", None),
        "colmap": getattr(args, "colmap", None),
        "strict": bool(getattr(args, "strict", False)),
    }


def make_source(opts: SourceOptions) -> ImageSource:
    """The source the options name. ValueError for camera options without --photos, a bad --focal/--fov
    or a malformed camera file (IntrinsicsError, naming file and line)."""
    camera_given = [
        n
        for n, v in (
            ("--focal", opts.focal_px),
            ("--fov", opts.fov_deg),
            ("--cameras", opts.cameras),
            ("--colmap", opts.colmap),
        )
        if v is not None
    ]
    from peer.sources.base import load_source

    if opts.photos:
        from peer.intrinsics.resolve import IntrinsicsOptions
        from peer.sources.folder import FolderSource

        intr = IntrinsicsOptions(focal_px=opts.focal_px, fov_deg=opts.fov_deg, cameras=opts.cameras, colmap=opts.colmap)
        return FolderSource(opts.photos, intrinsics=intr, strict=opts.strict)
    if camera_given:
        raise ValueError(f"{', '.join(camera_given)} only apply to --photos")
    if opts.video:
        from peer.sources.video import VideoSource

        return VideoSource(opts.video)
    kwargs: dict[str, object] = {"scene": opts.world, "seat": opts.seat, "seed": opts.seed}
    if opts.seats is not None:
        kwargs["seats"] = opts.seats
    if opts.photos_per_seat is not None:
        kwargs["photos_per_seat"] = opts.photos_per_seat
    return load_source("world", **kwargs)
