"""Build a peer's image source from the options of `havealook peer` (or a launcher's arguments)."""

from __future__ import annotations

from dataclasses import dataclass

from peer.sources.base import ImageSource, load_source
from peer.sources.folder import FolderSource
from peer.sources.video import VideoSource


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


def make_source(opts: SourceOptions) -> ImageSource:
    if opts.photos:
        return FolderSource(opts.photos)
    if opts.video:
        return VideoSource(opts.video)
    kwargs: dict[str, object] = {"scene": opts.world, "seat": opts.seat, "seed": opts.seed}
    if opts.seats is not None:
        kwargs["seats"] = opts.seats
    if opts.photos_per_seat is not None:
        kwargs["photos_per_seat"] = opts.photos_per_seat
    return load_source("world", **kwargs)
