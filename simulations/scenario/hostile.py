"""A hostile member of a session, as its own process: it sends junk, signed garbage or replays.

    python -m simulations.scenario.hostile --session S --connect E --mode junk|forged|replay
        [--rate N] [--duration S] [--record-s S] [--out FILE]     (secret from $HAVEALOOK_SECRET)

- junk: random bytes without an authentication tag on the session's photo, features, info and
  look keys of a made-up peer (every peer must drop them: "rejected", nothing stored);
- forged: a member that knows the secret signs random payloads (the tag verifies, decoding fails);
- replay: records every message on the session for --record-s seconds, then re-sends them (valid
  tags: ingesting is idempotent, so the replicas must store nothing twice).
At most --rate messages per second for --duration seconds; writes its counts to --out (JSON).
Only loopback endpoints are accepted.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import threading
import time
from pathlib import Path

import zenoh

from peer.net.secret import SECRET_ENV
from peer.net.zenoh_config import make_config
from protocol import keys, session_key, sign

MODES = ("junk", "forged", "replay")


def _targets(session: str, me: str, k: int) -> list[str]:
    """Keys a hostile member writes to (its own made-up peer id, as a real member would)."""
    return [
        keys.features(session, me, f"x{k}"),
        keys.photo(session, me, f"x{k}"),
        keys.info(session, me),
        keys.look(session, me, f"r{k}"),
    ]


def run(session: str, secret: str, connect: str, mode: str, rate: float, duration_s: float, record_s: float,
        out: Path | None, seed: int = 0) -> dict:
    """Send at most rate msg/s for duration_s s; returns {"mode", "sent", "recorded"}."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r} (known: {', '.join(MODES)})")
    if "127.0.0.1" not in connect and "localhost" not in connect:
        raise ValueError(f"the hostile member connects to loopback only, not {connect}")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    rng = random.Random(seed)
    key = session_key(session, secret)
    me = f"hostile{seed}"
    counts = {"mode": mode, "sent": 0, "recorded": 0}
    recorded: list[tuple[str, bytes]] = []
    lock = threading.Lock()
    z = zenoh.open(make_config("peer", ["tcp/127.0.0.1:0"], [connect]))
    try:
        if mode == "replay":
            def keep(s: zenoh.Sample) -> None:
                with lock:
                    recorded.append((str(s.key_expr), bytes(s.payload.to_bytes())))

            sub = z.declare_subscriber(f"havealook/{session}/**", keep)
            stop.wait(record_s)
            sub.undeclare()
            counts["recorded"] = len(recorded)
        end = time.monotonic() + duration_s
        gap = 1.0 / max(rate, 1e-3)
        k = 0
        while not stop.is_set() and time.monotonic() < end:
            if mode == "replay":
                if not recorded:
                    break
                kx, payload = recorded[k % len(recorded)]
            else:
                kx = rng.choice(_targets(session, me, k))
                body = rng.randbytes(rng.randint(1, 2048))
                payload = body if mode == "junk" else sign(key, body)
            z.put(kx, payload)
            counts["sent"] += 1
            k += 1
            stop.wait(gap)
    finally:
        z.close()
    if out is not None:
        out.write_text(json.dumps(counts))
    return counts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m simulations.scenario.hostile", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--session", required=True)
    p.add_argument("--connect", required=True, help="loopback endpoint of a member, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--mode", choices=MODES, default="junk")
    p.add_argument("--rate", type=float, default=200.0, help="messages per second (default 200)")
    p.add_argument("--duration", type=float, default=10.0, help="seconds of sending (default 10)")
    p.add_argument("--record-s", type=float, default=5.0, help="replay: seconds of recording first (default 5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="write the counts here (JSON)")
    a = p.parse_args(argv)
    secret = os.environ.get(SECRET_ENV, "")
    if not secret:
        p.error(f"set ${SECRET_ENV}")
    c = run(a.session, secret, a.connect, a.mode, a.rate, a.duration, a.record_s,
            Path(a.out) if a.out else None, a.seed)
    print(json.dumps(c), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
