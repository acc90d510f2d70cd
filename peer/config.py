"""Defaults of the peer side, one place for each (frozen dataclasses, a comment on each field).

Sections: features (store helper), guidance (guidance helper), live tracker/overlay (live helper),
network (network helper).
"""

from __future__ import annotations

from dataclasses import dataclass

# --- features -------------------------------------------------------------------------------

# --- guidance -------------------------------------------------------------------------------

# --- live tracker and overlay ---------------------------------------------------------------

# --- network --------------------------------------------------------------------------------


@dataclass(frozen=True)
class NetworkConfig:
    mode: str = "peer"  # Zenoh mode: "peer" (mesh), "client" (phones behind a router), "router"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)  # endpoints to listen on; loopback, any free port
    connect: tuple[str, ...] = ()  # endpoints of seeds/routers to connect to
    multicast: bool = False  # multicast scouting; off: these machines have no multicast (DESIGN.md)
    gossip: bool = True  # gossip scouting: peers that share only a seed find each other through it
    catchup_timeout_s: float = 10.0  # how long a catch-up query waits for the replies of one peer
    look_timeout_s: float = 120.0  # how long the requester of a look waits for final results
    max_guidance_steps: int = 8  # captured views a responder uses at most before it gives up
    overlay_width: int = 320  # width of the overlay JPEG sent back in guidance updates, pixels
    overlay_quality: int = 70  # JPEG quality of that overlay
    photo_jpeg_quality: int = 90  # JPEG quality of published photos
    keep_jpegs: bool = True  # write received JPEGs next to the store (<db>.photos/); off for crowds
    status_interval_s: float = 0.5  # at most one status-file write per this interval
