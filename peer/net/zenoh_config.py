"""One helper turning the CLI flags (--mode --listen --connect) into a zenoh.Config.

Defaults from peer.config.NetworkConfig: loopback only, multicast scouting off (no multicast on
these machines), gossip scouting on (peers that share only a seed still meet), no scouting delay,
shared-memory transport off (its pools dominated each peer's memory in a loopback mesh).

The local rendezvous (``NetworkConfig.rendezvous``, default tcp/127.0.0.1:7447; the environment
variable HAVEALOOK_RENDEZVOUS overrides it, "off" disables it): a command given neither --listen
nor --connect plans its endpoints with ``plan_from_args``. A peer ("serve") listens on the
rendezvous when the port is free, else on a free loopback port and connects to it; an asker
("join", `havealook look`) always connects to it. So peers started by hand on one machine meet
with no flags, and gossip makes them a mesh.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import zenoh

from peer.config import NetworkConfig

MODES = ("peer", "client", "router")
DEFAULT_NET = NetworkConfig()
RENDEZVOUS_ENV = "HAVEALOOK_RENDEZVOUS"  # overrides NetworkConfig.rendezvous; "off" (or empty): none
_HOST_PORT = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(\d{1,5})$")  # host:port or [v6]:port
_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")  # Zenoh link protocols addressed by host:port


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for seeds in tests and demos)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _endpoint(e: str) -> str:
    """A Zenoh endpoint in its full form ("127.0.0.1:7447" -> "tcp/127.0.0.1:7447"); ValueError
    saying what is wrong with one that is not PROTOCOL/HOST:PORT (port 0-65535)."""
    e = e.strip()
    if not e:
        raise ValueError("empty Zenoh endpoint")
    if "/" not in e:  # "127.0.0.1:7447" -> "tcp/127.0.0.1:7447"
        e = "tcp/" + e
    proto, _, addr = e.partition("/")
    if proto in _PORT_PROTOCOLS:
        m = _HOST_PORT.match(re.split(r"[?#]", addr, maxsplit=1)[0])
        if m is None or int(m.group(2)) > 65535:
            raise ValueError(f"bad Zenoh endpoint {e!r}: expected {proto}/HOST:PORT, e.g. {proto}/127.0.0.1:7447")
    elif not re.fullmatch(r"[a-z0-9-]+", proto) or not addr:
        raise ValueError(f"bad Zenoh endpoint {e!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    return e


def endpoint_arg(text: str) -> str:
    """argparse type of --listen/--connect: the endpoint normalised, or a usage error (exit 2)."""
    try:
        return _endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def host_port(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a tcp/udp/tls/quic/ws endpoint (IPv6 without brackets); None for others."""
    proto, _, addr = _endpoint(endpoint).partition("/")
    m = _HOST_PORT.match(re.split(r"[?#]", addr, maxsplit=1)[0]) if proto in _PORT_PROTOCOLS else None
    if m is None:
        return None
    return m.group(1).strip("[]"), int(m.group(2))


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
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", type=endpoint_arg,
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; default with no "
                   f"--connect either: the local rendezvous {NetworkConfig.rendezvous} if free, else a free "
                   f"loopback port; ${RENDEZVOUS_ENV} overrides it; use tcp/0.0.0.0:7447 to accept other machines)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", type=endpoint_arg,
                   help="seed or router endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable; default "
                   "with no --listen either: the local rendezvous when another peer holds it)")


def rendezvous_endpoint(net: NetworkConfig = DEFAULT_NET) -> str | None:
    """The local rendezvous endpoint: $HAVEALOOK_RENDEZVOUS if set, else net.rendezvous; None when
    "off" or empty. ValueError for a malformed one."""
    value = os.environ.get(RENDEZVOUS_ENV, net.rendezvous).strip()
    if value.lower() in ("", "off", "none"):
        return None
    return _endpoint(value)


def port_free(host: str, port: int) -> bool:
    """Whether a TCP listener could bind host:port now (SO_REUSEADDR, as Zenoh binds)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _concrete(endpoint: str) -> str:
    """A tcp/HOST:0 endpoint with a free port chosen now (so the peer can say where it listens)."""
    hp = host_port(endpoint)
    if hp is None or hp[1] != 0 or not endpoint.startswith("tcp/") or "?" in endpoint or "#" in endpoint:
        return endpoint
    host = hp[0]
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = int(s.getsockname()[1])
    return f"tcp/{'[' + host + ']' if ':' in host else host}:{port}"


@dataclass(frozen=True)
class NetPlan:
    """Where a command listens and what it connects to, decided before the session opens."""

    mode: str  # "peer" | "client" | "router"
    listen: tuple[str, ...]  # endpoints to listen on (concrete ports)
    connect: tuple[str, ...]  # endpoints to connect to
    rendezvous: str | None = None  # the local rendezvous when the plan uses it (listening on it or connecting)
    holds_rendezvous: bool = False  # this process listens on the rendezvous (the first peer here)

    def config(self, net: NetworkConfig = DEFAULT_NET) -> zenoh.Config:
        return make_config(self.mode, self.listen, self.connect, net)

    def as_joiner(self) -> NetPlan:
        """The same plan for a peer that lost the race for the rendezvous: connect to it instead."""
        if self.rendezvous is None:
            return self
        listen = tuple(_concrete(e) for e in DEFAULT_NET.listen)
        return replace(self, listen=listen, connect=(self.rendezvous,), holds_rendezvous=False)

    def describe(self) -> str:
        """One phrase for the log: "listens on X, connects to Y (local rendezvous)"."""
        parts = [f"listens on {', '.join(self.listen)}" if self.listen else "listens nowhere"]
        if self.connect:
            parts.append(f"connects to {', '.join(self.connect)}")
        text = ", ".join(parts)
        if self.holds_rendezvous:
            text += " (the local rendezvous: peers started on this machine without --listen/--connect join here)"
        elif self.rendezvous is not None:
            text += " (the local rendezvous)"
        return text


def plan(
    mode: str = NetworkConfig.mode,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] = (),
    net: NetworkConfig = DEFAULT_NET,
    role: str = "serve",
) -> NetPlan:
    """The endpoints of a command. Explicit --listen/--connect are taken as given (port 0 made
    concrete). With neither (and a peer or router): ``role`` "serve" listens on the local
    rendezvous when its port is free, else connects to it; "join" (an asker) and a client connect to it."""
    if mode not in MODES:
        raise ValueError(f"--mode must be one of {MODES}, got {mode!r}")
    conn = tuple(_endpoint(e) for e in connect)
    rv = rendezvous_endpoint(net) if (listen is None and not conn) else None
    if rv is not None and mode == "client":  # a client listens nowhere: it connects to the rendezvous
        return NetPlan(mode, (), (rv,), rv, False)
    if rv is None:
        lst = tuple(_concrete(_endpoint(e)) for e in (listen if listen is not None else
                                                        (() if mode == "client" else net.listen)))
        return NetPlan(mode, lst, conn)
    hp = host_port(rv)
    if role == "serve" and hp is not None and port_free(*hp):
        return NetPlan(mode, (rv,), (), rv, True)
    return NetPlan(mode, tuple(_concrete(_endpoint(e)) for e in net.listen), (rv,), rv, False)


def plan_from_args(args: argparse.Namespace, net: NetworkConfig = DEFAULT_NET, role: str = "serve") -> NetPlan:
    return plan(args.mode, args.listen, args.connect, net, role)


def config_from_args(args: argparse.Namespace, net: NetworkConfig = DEFAULT_NET) -> zenoh.Config:
    return plan_from_args(args, net).config(net)


def endpoints_of(conf: zenoh.Config) -> dict[str, list[str]]:
    """{"listen": [...], "connect": [...]} of a zenoh.Config (for the status file)."""
    return {k: json.loads(conf.get_json(f"{k}/endpoints")) for k in ("listen", "connect")}


def open_error(exc: Exception, listen: Sequence[str]) -> str:
    """One line for a zenoh.open failure (Zenoh's own text carries source paths: cut them)."""
    text = str(exc)
    if "Address already in use" in text or "address in use" in text.lower():
        where = next((e for e in listen if e.split("/", 1)[-1] in text), ", ".join(listen))
        return (f"cannot listen on {where}: the port is in use (another peer or program holds it); "
                "choose another --listen port, or omit --listen to use a free one")
    return "cannot open the Zenoh session: " + re.sub(r"\s+at /\S+", "", text).strip().splitlines()[0][:300]


def unreachable(z: zenoh.Session, endpoints: Sequence[str], wait_s: float) -> list[str]:
    """The tcp endpoints of ``endpoints`` this session has no link to after up to ``wait_s``
    seconds (it returns as soon as every one has a link); others are not checked."""
    want: dict[str, set[tuple[str, int]]] = {}
    for e in endpoints:
        hp = host_port(e) if e.startswith("tcp/") else None
        if hp is None:
            continue
        try:
            addrs = {(str(a[4][0]), hp[1]) for a in socket.getaddrinfo(hp[0], hp[1], proto=socket.IPPROTO_TCP)}
        except OSError:  # a name that does not resolve has no peer behind it
            addrs = set()
        want[e] = addrs
    end = time.monotonic() + wait_s
    while True:
        linked = set()
        for link in z.info.links():
            hp = host_port(str(link.dst))
            if hp is not None:
                linked.add(hp)
        missing = [e for e, addrs in want.items() if not (addrs & linked)]
        if not missing or time.monotonic() >= end:
            return missing
        time.sleep(0.1)
