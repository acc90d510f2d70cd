"""CrowdConfig: the defaults of `havealook crowd` (simulations.crowd), light to import (the CLI reads it)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CrowdConfig:
    peers: int = 20  # peer processes (the figures are for 20 and 50)
    photos_per_peer: int = 10  # photos each peer shares
    looks: int = 2  # look requests asked one after the other
    # world seats (cameras that turn, simulated users, ground truth) by default: urban3 has the most
    # crowd photos (235), so 20 peers x 10 photos fit; "real": the old photo-folder peers (fixed views)
    scene: str = "urban3"
    routers: int = 0  # 0: a mesh of peers around a seed, as before; N: N routers, the peers their clients
    link_delay_ms: float = 0.0  # one-way delay between each client and its router (venue Wi-Fi: 50)
    link_loss: float = 0.0  # per-segment loss on that link (venue Wi-Fi: 0.02)
    link_stall_ms: float = 200.0  # what one lost segment costs (Linux's minimum retransmission timeout)
    timeout_s: float = 900.0  # seconds to wait for the replicas (complete, then agreeing)
