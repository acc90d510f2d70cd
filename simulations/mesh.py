"""A crowd of `havealook peer` processes on loopback Zenoh, and a peer in this process joined to it.

The demo (Alice asks, the seats answer) and the crowd scenario (a bystander asks) start the same
way: one process per peer (peer.net.launch.start_mesh, the first is the seed on a free loopback
port), a Peer object here that connects to the seed, and every process stopped however the run
ends.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from peer.net.launch import PeerProcess, start_mesh, stop_all
from peer.net.node import Peer
from peer.net.zenoh_config import make_config
from simulations.scenario import processes


@contextmanager
def running_mesh(session: str, secret: str, workdir: Path, sources: Sequence[Sequence[str]], ids: Sequence[str],
                 extra_args: Sequence[str] = ()) -> Iterator[list[PeerProcess]]:
    """The peer processes (one per source argument list), stopped on leaving the block, and by the
    scenario harness's process registry at exit or on SIGINT / SIGTERM (simulations.scenario.processes)."""
    procs = start_mesh(session, secret, workdir, sources, ids=ids, extra_args=extra_args)
    for p in procs:
        processes.register(p.proc)
    try:
        yield procs
    finally:
        stop_all(procs)
        for p in procs:
            processes.forget(p.proc)


def join_mesh(procs: Sequence[PeerProcess], session: str, secret: str, peer_id: str, **peer_args: Any) -> Peer:
    """A Peer in this process that connects to the mesh's seed over loopback (peer_args go to Peer)."""
    zconf = make_config("peer", ["tcp/127.0.0.1:0"], [procs[0].endpoint])
    return Peer(session, secret, peer_id, zconf=zconf, **peer_args)
