"""ScenarioConfig: every default of the scenario harness (simulations.scenario) in one place."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ScenarioConfig:
    scene: str = "park1"  # synthetic world of the world seats
    seed: int = 0  # world, seats and simulated users
    seats: int | None = None  # seats sharing the crowd photos (None: the number of world peers declared)
    photos_per_seat: int | None = 6  # crowd photos each world seat shares (None: all of its share)
    max_features: int | None = 1000  # SIFT features per shared photo (None: the peers' default, 4000)
    guidance_max_steps: int | None = None  # GuidanceConfig.max_steps of the responders (None: default)
    real_scale: float = 0.4  # real photo sets (scenario/data.py) are downscaled by this for folder peers
    keep_jpegs: bool = False  # False: peers run with --no-jpegs (features only, less disk and memory)
    poll_s: float = 0.25  # how often conditions, status files and look answers are polled
    wait_timeout_s: float = 300.0  # default limit of one wait (a condition, a look's answers)
    look_timeout_s: float = 300.0  # how long a look's answers are waited for by default
    stop_grace_s: float = 20.0  # SIGTERM, then SIGKILL after this many seconds (per process, at once)
    settle_s: float = 1.0  # after the last action, time given to the status files to catch up
    verbose: int = 1  # -v flags for each `havealook peer` process (its log file)
    # True: the harness joins the session as "observer" (the seed; asks looks, sees presence);
    # False: no member of its own (the first peer started is the seed; asks with look(asker=...))
    observer: bool = True
    # an event's network: routers > 0 starts that many Zenoh routers on loopback (simulations.routers),
    # connected to each other; the peers are then clients spread over them (round robin) and the
    # observer a client of router 0. 0: a mesh of peers around the seed, as before
    routers: int = 0
    # venue Wi-Fi between each client peer and its router (simulations.link_relay, a user-space relay:
    # this kernel has no netem): one-way delay, per-segment loss and what a lost segment costs
    link_delay_ms: float = 0.0
    link_loss: float = 0.0
    link_stall_ms: float = 200.0  # Linux's minimum retransmission timeout
