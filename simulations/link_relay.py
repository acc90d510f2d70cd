"""Venue Wi-Fi between phones and routers, in user space: a loopback TCP relay with delay and loss stalls.

    relay = start_relay({"tcp/127.0.0.1:7501": "tcp/127.0.0.1:7447"}, LinkConfig(50.0, 0.02), workdir)
    relay.endpoints["tcp/127.0.0.1:7447"]   # where a phone connects instead of the router
    relay.stop(); relay.stats()             # {"connections", "bytes_up", "bytes_down", "segments", "lost", "stall_s"}

Why user space: this kernel has no netem qdisc (``tc qdisc add dev lo root netem delay 1ms`` in a
throwaway network namespace: "Specified qdisc kind is unknown"; CONFIG_NET_SCH_NETEM is not set and
there are no modules), so the kernel cannot delay packets here.

What it models, per TCP connection (one phone's link to its router) and per direction:
- one-way delay: every chunk read is written on ``delay_ms`` after it arrived (RTT = 2 x delay_ms);
- loss as TCP lets an application see it: a chunk of n bytes is ceil(n / 1448) segments; each is
  lost with probability ``loss`` and a lost one costs ``stall_ms`` (a retransmission: Linux's
  minimum RTO is 200 ms; fast retransmit, when later segments are in flight, takes about one RTT),
  and holds up everything behind it in that direction (TCP delivers in order: head-of-line).
What it does not model: bandwidth limits and queueing at the access point, TCP's congestion window
shrinking after a loss (throughput drops), the sender's window being limited by the RTT (the relay
reads eagerly on loopback), reordering, jitter, lost connection set-ups, and loss or delay between
routers (routers talk to each other directly). Bytes are never dropped: TCP would retransmit them.
Everything stays on 127.0.0.1. Used by the scenario harness (ScenarioConfig.link_delay_ms/link_loss)
and `havealook crowd --link-delay-ms --link-loss`.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

MSS = 1448  # bytes of payload per TCP segment on a 1500-byte Ethernet/Wi-Fi MTU with timestamps
CHUNK = 65536  # bytes read at once from a socket
QUEUE_CHUNKS = 256  # chunks held per direction before the reader waits (backpressure to the sender)


@dataclass(frozen=True)
class LinkConfig:
    delay_ms: float = 0.0  # one-way delay per direction, ms (venue Wi-Fi: 50)
    loss: float = 0.0  # probability that one TCP segment is lost (venue Wi-Fi: 0.02)
    stall_ms: float = 200.0  # what one lost segment costs: Linux's minimum retransmission timeout
    seed: int = 0  # loss draws (each connection its own stream)

    def active(self) -> bool:
        return self.delay_ms > 0 or self.loss > 0

    def describe(self) -> str:
        if not self.active():
            return "direct (no relay)"
        return (f"{self.delay_ms:g} ms one-way delay, {100 * self.loss:g}% segment loss "
                f"({self.stall_ms:g} ms stall each, in order)")


def release_time(arrival: float, n_bytes: int, last_release: float, link: LinkConfig, rng: random.Random
                 ) -> tuple[float, int]:
    """(when a chunk of n_bytes that arrived at ``arrival`` (s) is delivered, segments lost in it):
    arrival + delay, not before the previous chunk of the same direction (in order), plus one stall
    per lost segment."""
    segments = max(1, math.ceil(n_bytes / MSS))
    lost = sum(rng.random() < link.loss for _ in range(segments)) if link.loss > 0 else 0
    t = max(arrival + link.delay_ms / 1000.0, last_release) + lost * link.stall_ms / 1000.0
    return t, lost


@dataclass
class _Stats:
    connections: int = 0
    bytes_up: int = 0  # phone -> router
    bytes_down: int = 0  # router -> phone
    segments: int = 0
    lost: int = 0
    stall_s: float = 0.0


class Relay:
    """The relay's event loop side: listeners on loopback ports forwarding to loopback targets."""

    def __init__(self, routes: Mapping[int, int], link: LinkConfig) -> None:
        self.routes = dict(routes)  # listen port -> target port (both on 127.0.0.1)
        self.link = link
        self.stats = _Stats()
        self._conn = 0
        self._writers: set[asyncio.StreamWriter] = set()  # open sockets, closed when the relay stops

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, rng: random.Random,
                    up: bool) -> None:
        queue: asyncio.Queue[tuple[float, bytes] | None] = asyncio.Queue(QUEUE_CHUNKS)
        loop = asyncio.get_running_loop()

        async def read() -> None:
            last = 0.0
            try:
                while data := await reader.read(CHUNK):
                    now = loop.time()
                    t, lost = release_time(now, len(data), last, self.link, rng)
                    last = t
                    s = self.stats
                    s.segments += max(1, math.ceil(len(data) / MSS))
                    s.lost += lost
                    s.stall_s += lost * self.link.stall_ms / 1000.0
                    if up:
                        s.bytes_up += len(data)
                    else:
                        s.bytes_down += len(data)
                    await queue.put((t, data))
            except (ConnectionError, OSError):  # the other side went away: close this direction
                pass
            await queue.put(None)

        async def write() -> None:
            try:
                while (item := await queue.get()) is not None:
                    t, data = item
                    wait = t - loop.time()
                    if wait > 0:
                        await asyncio.sleep(wait)
                    writer.write(data)
                    await writer.drain()
            except (ConnectionError, OSError):
                pass
            finally:
                writer.close()

        await asyncio.gather(read(), write())

    async def _handle(self, target: int, creader: asyncio.StreamReader, cwriter: asyncio.StreamWriter) -> None:
        self._conn += 1
        self.stats.connections += 1
        base = self.link.seed * 1_000_003 + self._conn * 2
        try:
            rreader, rwriter = await asyncio.open_connection("127.0.0.1", target)
        except OSError:  # the router is not there (yet): the phone sees a refused/closed connection
            cwriter.close()
            return
        self._writers |= {cwriter, rwriter}
        try:
            await asyncio.gather(self._pump(creader, rwriter, random.Random(base), True),
                                 self._pump(rreader, cwriter, random.Random(base + 1), False))
        except asyncio.CancelledError:  # the relay stops: end quietly (a cancelled handler is logged as an error)
            for w in (cwriter, rwriter):
                w.close()
        finally:
            self._writers -= {cwriter, rwriter}

    async def serve(self, stop: asyncio.Event, stats_path: Path | None) -> None:
        servers = []
        for lport, tport in self.routes.items():
            servers.append(await asyncio.start_server(
                lambda r, w, t=tport: self._handle(t, r, w), "127.0.0.1", lport))
        parent = os.getppid()
        try:
            while not stop.is_set():
                try:
                    await asyncio.wait_for(stop.wait(), 1.0)
                except TimeoutError:
                    pass
                if stats_path is not None:
                    _write_json(stats_path, asdict(self.stats))
                if os.getppid() != parent:
                    break
        finally:
            for s in servers:
                s.close()
            for w in list(self._writers):  # the pumps see the end of their streams and finish
                w.close()
            await asyncio.sleep(0.2)
            if stats_path is not None:
                _write_json(stats_path, asdict(self.stats))


def _write_json(path: Path, obj: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj))
    os.replace(tmp, path)


def _port(endpoint: str) -> int:
    if not endpoint.startswith("tcp/127.0.0.1:"):
        raise ValueError(f"the link relay uses loopback endpoints only (tcp/127.0.0.1:PORT), not {endpoint}")
    return int(endpoint.rsplit(":", 1)[1])


@dataclass
class RelayProcess:
    """The relay process: which relay endpoint stands for which target endpoint, its stats file."""

    endpoints: dict[str, str]  # target (router) endpoint -> relay endpoint a phone connects to
    link: LinkConfig
    stats_path: Path
    log_path: Path
    proc: subprocess.Popen = field(repr=False)

    def stats(self) -> dict[str, Any]:
        """What the relay has carried so far (see _Stats), {} before its first write."""
        try:
            return dict(json.loads(self.stats_path.read_text()))
        except (FileNotFoundError, json.JSONDecodeError):
            return {}

    def stop(self, grace_s: float = 10.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)


def start_relay(targets: Sequence[str], link: LinkConfig, workdir: str | os.PathLike,
                ready_timeout_s: float = 20.0) -> RelayProcess:
    """One relay process with a free loopback port in front of each target endpoint; waits until
    every port listens (RuntimeError naming the log otherwise)."""
    from peer.net.zenoh_config import free_port
    from simulations.routers import listening

    if not 0.0 <= link.loss < 1.0 or link.delay_ms < 0 or link.stall_ms < 0:
        raise ValueError(f"link delay must be >= 0 ms and loss in [0, 1), got {link.delay_ms} ms, {link.loss}")
    wd = Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    endpoints = {t: f"tcp/127.0.0.1:{free_port()}" for t in targets}
    stats_path, log_path = wd / "link_relay.stats.json", wd / "link_relay.log"
    cmd = [sys.executable, "-m", "simulations.link_relay", "--delay-ms", str(link.delay_ms), "--loss",
           str(link.loss), "--stall-ms", str(link.stall_ms), "--seed", str(link.seed), "--stats", str(stats_path)]
    for t, e in endpoints.items():
        cmd += ["--route", f"{_port(e)}:{_port(t)}"]
    with open(log_path, "ab") as logf:
        proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, start_new_session=True)
    relay = RelayProcess(endpoints, link, stats_path, log_path, proc)
    end = time.monotonic() + ready_timeout_s
    while not all(listening(e) for e in endpoints.values()):
        if proc.poll() is not None or time.monotonic() > end:
            relay.stop()
            raise RuntimeError(f"the link relay did not listen (see {log_path})")
        time.sleep(0.05)
    return relay


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m simulations.link_relay", description=__doc__.splitlines()[0])
    p.add_argument("--route", action="append", required=True, metavar="LPORT:TPORT",
                   help="listen on 127.0.0.1:LPORT, forward to 127.0.0.1:TPORT (repeatable)")
    p.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay per direction, ms")
    p.add_argument("--loss", type=float, default=0.0, help="probability a TCP segment is lost")
    p.add_argument("--stall-ms", type=float, default=LinkConfig.stall_ms, help="cost of one lost segment, ms")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stats", default=None, help="JSON file of what was carried, rewritten every second")
    a = p.parse_args(argv)
    try:
        routes = {int(lp): int(tp) for lp, tp in (r.split(":", 1) for r in a.route)}
    except ValueError:
        print(f"error: --route takes LPORT:TPORT, got {a.route}", file=sys.stderr)
        return 2
    relay = Relay(routes, LinkConfig(a.delay_ms, a.loss, a.stall_ms, a.seed))

    async def run() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        await relay.serve(stop, Path(a.stats) if a.stats else None)

    asyncio.run(run())
    return 0


if __name__ == "__main__":
    sys.exit(main())
