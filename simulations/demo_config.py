"""DemoConfig: the settings of `havealook demo` (simulations.demo).

A module of its own so that the `havealook` command line can show the demo's defaults without
loading the demo's peers and worlds (simulations/commands/demo.py reads it for every command).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DemoConfig:
    scene: str = "park1"  # built-in default world (paper's smallest scene: 90 photos)
    peers: int = 5  # peers that answer Alice's request (Alice is one more)
    seed: int = 0  # world, seats and simulated users
    out: str = "out/demo"  # output folder
    converge_timeout_s: float = 600.0  # how long to wait for every replica to hold every photo
    look_timeout_s: float = 900.0  # how long Alice waits for every final result
    session: str = "demo"  # Zenoh session name
    photos_per_peer: int | None = None  # crowd photos each seat shares (None: all of its share of the world)
    # SIFT features per shared crowd photo (None: peer.config.FeatureConfig default, 4000). 2000 halves
    # the stores' dictionary builds and quarters the descriptor matching of the guidance sessions
    # (seed 0, 5 peers, load ~20: 155 s instead of 326 s, same 5/5 successes and final offsets);
    # the responders' own live views keep the default. The one value of `demo` and `crowd` (and the
    # README): peer/config.py has no shared "features per photo" field on this branch yet (issue 18,
    # CLI's part); when it lands, this default should read it instead.
    max_features: int | None = 2000
    keep: bool = False  # False: the peers' stores (peers/*.sqlite) are deleted at the end (logs, status kept)
