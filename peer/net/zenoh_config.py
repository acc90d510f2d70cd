"""One helper turning the CLI flags (--mode --listen --connect) into a zenoh.Config.

Defaults from peer.config.NetworkConfig: loopback only, multicast scouting off (no multicast on
these machines), gossip scouting on (peers that share only a seed still meet), no scouting delay,
shared-memory transport off (its pools dominated each peer's memory in a loopback mesh).
"""

from __future__ import annotations

import argparse
import json
import socket
from collections.abc import Sequence

import zenoh

from peer.config import NetworkConfig

MODES = ("peer", "client", "router")
DEFAULT_NET = NetworkConfig()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for seeds in tests and demos)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _endpoint(e: str) -> str:
    e = e.strip()
    if not e:
        raise ValueError("empty Zenoh endpoint")
    if "/" not in e:  # "127.0.0.1:7447" -> "tcp/127.0.0.1:7447"
        e = "tcp/" + e
    return e


def make_config(
    mode: str = NetworkConfig.mode,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] = (),
    net: NetworkConfig = DEFAULT_NET,
) -> zenoh.Config:
    """A zenoh.Config for a Have-a-Look peer.

    mode: "peer" | "client" | "router"; listen: endpoints such as "tcp/127.0.0.1:7447" (None =
    net.listen; clients listen nowhere); connect: seed/router endpoints.
    """
    if mode not in MODES:
        raise ValueError(f"--mode must be one of {MODES}, got {mode!r}")
    if listen is None:
        listen = () if mode == "client" else net.listen
    listen = [_endpoint(e) for e in listen]
    connect = [_endpoint(e) for e in connect]
    if mode == "client" and not connect:
        raise ValueError("a client needs --connect to a router or peer")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(net.multicast)))
    conf.insert_json5("scouting/gossip/enabled", json.dumps(bool(net.gossip)))
    conf.insert_json5("scouting/delay", "0")
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(bool(net.shared_memory)))
    return conf


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add --mode --listen --connect to a sub-command's parser."""
    g = parser.add_argument_group("network (Zenoh)")
    g.add_argument("--mode", choices=MODES, default=NetworkConfig.mode,
                   help="Zenoh mode: peer (mesh), client (connects to a router), router (routes for clients)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; default "
                   f"{','.join(NetworkConfig.listen)}; use tcp/0.0.0.0:7447 to accept other machines)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="seed or router endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)")


def config_from_args(args: argparse.Namespace, net: NetworkConfig = DEFAULT_NET) -> zenoh.Config:
    return make_config(args.mode, args.listen, args.connect, net)
