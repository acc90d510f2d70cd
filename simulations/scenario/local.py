"""In-process peers of a scenario: ``Peer`` objects in the harness's own process (Scenario.local).

For tests that need what a `havealook peer` process cannot be given on its command line (an
ImageSource object, a StoreConfig or NetworkConfig of their own, a bystander asking looks) or
that must not pay a process start per peer. They join the same session over loopback Zenoh as
the process peers; the harness closes them when the scenario ends (before stopping the
processes). Faults that need a process (kill, pause, restart) are refused for them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from peer.net.node import Peer


@dataclass
class LocalPeer:
    """A peer of the scenario running in this process (the same queries as a PeerProcess)."""

    peer_id: str
    peer: Peer = field(repr=False)
    db: Path | None = None  # its store's SQLite file (None: in memory)
    closed: bool = False

    def status(self) -> dict[str, Any] | None:
        """Its status now (the dict a peer process writes to its status file)."""
        return None if self.closed else self.peer.status()

    def photos(self) -> set[str]:
        st = self.status()
        return set(st["photos"]) if st else set()

    def alive(self) -> bool:
        return not self.closed

    def log(self) -> str:
        return ""  # its log lines go to this process's logging

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.peer.close()
