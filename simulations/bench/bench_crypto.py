"""Cost of the session envelope, in the same run, per 1 MB photo message and per guidance update
(with its ~20 kB overlay JPEG): HMAC-SHA256 sign/verify (the wire before issue 17), AEAD only
(ChaCha20-Poly1305 seal/open, the envelope before identities) and today's envelope (AEAD with an
Ed25519 signature inside: protocol.auth seal; open + freshness + signature + replay).

    python -m simulations.bench bench_crypto
    python -m simulations.bench.bench_crypto flood [SECONDS] [RATE]   # the junk flood of issue 17 (not in make bench)
    python -m simulations.bench.bench_crypto flood-rss [SECONDS] [wrong|member]   # ... memory of one peer alone

``flood``: a replica peer "bo" and a camera peer "amy" in this process; for SECONDS (30) each:
no junk (the baseline), then an attacker process putting RATE (10000) junk messages/s on distinct
features keys sealed with a wrong secret, then RATE/s sealed with the right secret and signed by
the attacker's own Ed25519 key (a member: its key bound to its id "mal" by one valid PeerInfo
first, so its messages get its own rate bucket; bodies are garbage). Meanwhile amy publishes a
photo and asks a look every 2 s. Prints the junk rate reached, the look answered latency (bo's
"cannot help", median / max), the photo ingested latency at bo, resident memory growth and log
growth over each phase.
"""

from __future__ import annotations

import hashlib
import hmac
import io
import logging
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import zenoh
from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

from peer.config import NetworkConfig
from peer.net.node import Peer
from peer.net.zenoh_config import free_port, make_config
from protocol import (
    GuidanceUpdate,
    PeerInfo,
    PhotoPublished,
    ReplayGuard,
    Sealer,
    check_signature,
    encode,
    keys,
    open_envelope,
    session_key,
)
from protocol.auth import HEADER, check_fresh

REPEATS = 200


def _hmac_sign(key: bytes, body: bytes) -> bytes:
    return b"HAL1" + hmac.new(key, body, hashlib.sha256).digest() + body


def _hmac_verify(key: bytes, data: bytes) -> bytes:
    tag, body = data[4:36], data[36:]
    if not hmac.compare_digest(tag, hmac.new(key, body, hashlib.sha256).digest()):
        raise ValueError("tag")
    return body


def _median_us(f, n: int) -> float:
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) * 1e6


def main() -> None:
    rng = np.random.default_rng(0)
    key = session_key("bench", "secret")
    hkey = hashlib.sha256(b"bench-hmac").digest()
    photo = encode(PhotoPublished("amy", "p1", 1280, 720, b"\xff\xd8" + rng.bytes(1 << 20) + b"\xff\xd9"))
    update = encode(GuidanceUpdate("r1", "amy", "intermediate", 3, direction=(0.6, 0.8), rotation_deg=12.0,
                                   point=(100.0, 200.0), confidence=0.7,
                                   overlay_jpeg=b"\xff\xd8" + rng.bytes(20_000) + b"\xff\xd9"))
    sealer = Sealer()
    aead = ChaCha20Poly1305(key)
    for name, body in (("1 MB photo", photo), ("guidance update", update)):
        n = REPEATS if len(body) < 100_000 else REPEATS // 4
        guard = ReplayGuard()
        sealed = [sealer.sign(key, body) for _ in range(n)]
        it = iter(sealed)

        def full_open(it=it, guard=guard) -> None:
            env = open_envelope(key, next(it))
            check_fresh(env)
            check_signature(key, env)
            guard.check(env)

        def aead_only_seal(body=body) -> bytes:
            nonce = os.urandom(12)
            return b"HAL2" + nonce + aead.encrypt(nonce, HEADER.pack(b"o" * 8, 1, time.time()) + body, b"HAL2")

        a2 = aead_only_seal()

        def aead_only_open(a2=a2) -> None:
            aead.decrypt(a2[4:16], a2[16:], b"HAL2")

        hs = _hmac_sign(hkey, body)
        t_hs = _median_us(lambda: _hmac_sign(hkey, body), n)  # noqa: B023
        t_hv = _median_us(lambda: _hmac_verify(hkey, hs), n)  # noqa: B023
        t_2s = _median_us(aead_only_seal, n)
        t_2o = _median_us(aead_only_open, n)
        t_as = _median_us(lambda: sealer.sign(key, body), n)  # noqa: B023
        t_ao = _median_us(full_open, n)
        print(f"{name} ({len(body)} bytes): HMAC sign {t_hs:.0f} us, verify {t_hv:.0f} us | "
              f"AEAD only seal {t_2s:.0f} us, open {t_2o:.0f} us | AEAD+Ed25519 seal {t_as:.0f} us, "
              f"open+fresh+signature+replay {t_ao:.0f} us | ratio to HMAC: seal {t_as / t_hs:.2f}x, open "
              f"{t_ao / t_hv:.2f}x; to AEAD only: seal {t_as / t_2s:.2f}x, open {t_ao / t_2o:.2f}x; overhead "
              f"{len(sealed[0]) - len(body)} bytes (AEAD only {len(a2) - len(body)}, HMAC {len(hs) - len(body)})")


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _attacker(endpoint: str, session: str, secret: str, seconds: float, rate: float, mode: str,
              out: mp.Queue) -> None:
    """Junk at ``rate`` messages/s (or as fast as this process manages) on distinct features keys:
    mode "wrong": sealed with a wrong secret; "member": sealed with the right secret and signed by
    this process's own key, bound to the id "mal" by one valid PeerInfo first. The junk is sealed
    beforehand (a pool of distinct messages, cycled) so that signing does not bound the rate."""
    z = zenoh.open(make_config("peer", ["tcp/127.0.0.1:0"], [endpoint]))
    time.sleep(1.0)
    sealer = Sealer()
    wk, rk = session_key(session, "guess"), session_key(session, secret)
    if mode == "member":
        z.put(keys.info(session, "mal"), sealer.seal(rk, PeerInfo("mal", timestamp=time.time())))
        time.sleep(0.5)
    pool = [sealer.sign(wk if mode == "wrong" else rk, b"\xc1" * 120) for _ in range(min(20000, int(rate * 2)))]
    n, t0 = 0, time.monotonic()
    end = t0 + seconds
    while time.monotonic() < end:
        for _ in range(100):
            z.put(keys.features(session, "mal", f"k{n}"), pool[n % len(pool)])
            n += 1
        ahead = n / rate - (time.monotonic() - t0)
        if ahead > 0:
            time.sleep(ahead)
    z.close()
    out.put(n)


def flood(seconds: float = 30.0, rate: float = 10000.0) -> None:
    session, secret = "flood", "s3cret"
    log_buf = io.StringIO()
    handler = logging.StreamHandler(log_buf)
    logging.getLogger("havealook.peer").addHandler(handler)
    logging.getLogger("havealook.peer").setLevel(logging.INFO)

    def image(i: int) -> np.ndarray:
        small = (np.random.default_rng(i).random((30, 40, 3)) * 255).astype(np.uint8)
        return cv2.resize(small, (320, 240), interpolation=cv2.INTER_CUBIC)

    seed = f"tcp/127.0.0.1:{free_port()}"
    wd = Path(tempfile.mkdtemp(prefix="flood"))
    net = NetworkConfig()
    with Peer(session, secret, "bo", zconf=make_config("peer", [seed], []), db=wd / "bo.db", net=net) as bo, \
         Peer(session, secret, "amy", zconf=make_config("peer", ["tcp/127.0.0.1:0"], [seed]), db=wd / "amy.db",
              net=net) as amy:
        while "bo" not in amy.present():
            time.sleep(0.1)
        amy.publish_photo("warm", image(999))
        time.sleep(3.0)
        for attack in ("", "wrong", "member"):  # the same loop without junk first: the baseline of the figures
            _phase(amy, bo, seconds, rate, attack, seed, session, secret, image, log_buf)


def _phase(amy, bo, seconds, rate, attack, seed, session, secret, image, log_buf) -> None:  # noqa: ANN001
    rss0, log0 = _rss_mb(), len(log_buf.getvalue())
    c0 = bo.counters.copy()
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    atk = None
    if attack:
        atk = ctx.Process(target=_attacker, args=(seed, session, secret, seconds, rate, attack, out))
        atk.start()
        time.sleep(4.0)  # its start-up and pool
    looks, ingests = [], []
    t_end = time.monotonic() + seconds - 1.0
    tag = attack[:1] or "b"
    k = 0
    while time.monotonic() < t_end:
        t0 = time.monotonic()
        h = amy.look("nobody.x")
        while "bo" not in h.done and time.monotonic() - t0 < 20:
            time.sleep(0.005)
        looks.append(time.monotonic() - t0 if "bo" in h.done else float("inf"))
        h.close()
        gid = f"amy.{tag}{k}"
        t0 = time.monotonic()
        amy.publish_photo(f"{tag}{k}", image(k + {"": 0, "wrong": 1000, "member": 2000}[attack]))
        while gid not in bo.ingest_times and time.monotonic() - t0 < 20:
            time.sleep(0.005)
        ingests.append(time.monotonic() - t0 if gid in bo.ingest_times else float("inf"))
        k += 1
        time.sleep(max(0.0, 2.0 - (looks[-1] + ingests[-1])))
    sent = 0
    if atk is not None:
        atk.join(seconds + 30)
        sent = out.get(timeout=10)
    time.sleep(2.0)
    rss1, log1 = _rss_mb(), len(log_buf.getvalue())
    c = bo.counters.copy()
    st = bo.status()
    name = {"": "baseline (no junk)", "wrong": "flood, wrong secret", "member": "flood, member's own key"}[attack]
    print(f"{name} {seconds:.0f} s: junk sent {sent} ({sent / seconds:.0f}/s), bo rejected "
          f"{c['rejected'] - c0['rejected']}, dropped {c['dropped'] - c0['dropped']}, received_keys "
          f"{st['received_keys']}")
    print(f"  look answered: median {np.median(looks):.3f} s, max {max(looks):.3f} s over {len(looks)} looks")
    print(f"  photo ingested: median {np.median(ingests):.3f} s, max {max(ingests):.3f} s over {len(ingests)} photos")
    print(f"  resident memory growth {rss1 - rss0:+.1f} MB (from {rss0:.0f} MB; two peers in this process), "
          f"log growth {log1 - log0} bytes", flush=True)


def flood_rss(seconds: float = 30.0, mode: str = "member", rate: float = 10000.0) -> None:
    """Resident memory of one replica peer alone (nothing else in the process) under the junk flood
    (``mode`` as ``_attacker``'s): sampled every second, and 3 s after it ended."""

    seed = f"tcp/127.0.0.1:{free_port()}"
    log_buf = io.StringIO()
    logging.getLogger("havealook.peer").addHandler(logging.StreamHandler(log_buf))
    logging.getLogger("havealook.peer").propagate = False
    with Peer("flood", "s3cret", "bo", zconf=make_config("peer", [seed], []),
              db=Path(tempfile.mkdtemp(prefix="floodrss")) / "bo.db") as bo:
        time.sleep(2.0)
        rss0, log0 = _rss_mb(), len(log_buf.getvalue())
        ctx = mp.get_context("spawn")
        out = ctx.Queue()
        atk = ctx.Process(target=_attacker, args=(seed, "flood", "s3cret", seconds, rate, mode, out))
        atk.start()
        peak = rss0
        while atk.is_alive():
            time.sleep(1.0)
            peak = max(peak, _rss_mb())
        sent = out.get(timeout=10)
        time.sleep(3.0)
        rss1 = _rss_mb()
        rej = bo.counters.copy()["rejected"]
    print(f"flood-rss {mode} {seconds:.0f} s, one peer alone: junk sent {sent} ({sent / seconds:.0f}/s), "
          f"rejected {rej}; "
          f"resident {rss0:.0f} MB -> peak {peak:.0f} MB, {rss1:.0f} MB after ({rss1 - rss0:+.1f} MB); "
          f"log growth {len(log_buf.getvalue()) - log0} bytes")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "flood":
        flood(float(sys.argv[2]) if len(sys.argv) > 2 else 30.0, float(sys.argv[3]) if len(sys.argv) > 3 else 10000.0)
    elif len(sys.argv) > 1 and sys.argv[1] == "flood-rss":
        flood_rss(float(sys.argv[2]) if len(sys.argv) > 2 else 30.0, sys.argv[3] if len(sys.argv) > 3 else "member")
    else:
        main()
