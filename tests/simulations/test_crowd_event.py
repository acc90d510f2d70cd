"""The crowd at an event: routers, venue Wi-Fi between phones and routers, outcomes by ground truth.

Real Zenoh on 127.0.0.1 (router processes, client peer processes, the link relay process); the
outcome counting is checked on answers whose ground truth is known.
"""

from __future__ import annotations

import json
import os
import random
import socket
import subprocess
import sys
import threading
import time

import pytest

from simulations.crowd import count_outcomes, memory_phase, process_memory_mb, run_crowd, sum_rebuilds
from simulations.link_relay import MSS, LinkConfig, release_time, start_relay


def _row(outcome, success):
    return {"outcome": outcome, "claimed": outcome == "success", "success": success}


def test_outcomes_are_counted_by_ground_truth_with_false_claims_apart():
    rows = [_row("success", True), _row("success", True), _row("success", False),  # one false claim
            _row("unconfirmed", True),  # centred by truth, not claimed: missed
            _row("unconfirmed", False), _row("no overlapping photo", False), _row("budget", False),
            _row("success", None),  # a claim without ground truth (a folder peer)
            _row(None, None)]  # no answer
    c = count_outcomes(rows)
    assert c["answers"] == 8 and c["no_answer"] == 1
    assert c["claimed"] == 4
    assert c["successes_ground_truth"] == 3
    assert c["false_claims"] == 1
    assert c["missed"] == 1
    assert c["unjudged"] == 1
    assert (c["unconfirmed"], c["no_overlap"], c["failures"]) == (2, 1, 1)
    assert c["by_outcome"]["success"] == {"n": 4, "true": 2, "false": 1, "unjudged": 1}
    assert c["by_outcome"]["unconfirmed"] == {"n": 2, "true": 1, "false": 1, "unjudged": 0}
    assert c["by_outcome"]["no answer"]["n"] == 1


def test_rebuild_counts_are_summed_when_present_and_absent_is_none():
    assert sum_rebuilds([{}, {"n_photos": 3}]) is None
    s = sum_rebuilds([{"rebuilds": {"computed": 1, "installed_shared": 0, "published": 1}},
                      {"rebuilds": {"computed": 0, "installed_shared": 1, "published": 0}}, {}])
    assert s == {"computed": 1, "installed_shared": 1, "published": 1, "peers_reporting": 2}


def test_link_model_delays_in_order_and_stalls_per_lost_segment():
    link = LinkConfig(delay_ms=50.0, loss=0.0)
    rng = random.Random(0)
    t1, lost = release_time(10.0, 100, 0.0, link, rng)
    assert lost == 0 and t1 == pytest.approx(10.05)
    # a chunk that arrives later but behind a stalled one waits for it (TCP delivers in order)
    t2, _ = release_time(10.001, 100, 11.0, link, rng)
    assert t2 == pytest.approx(11.0)
    lossy = LinkConfig(delay_ms=0.0, loss=0.02, stall_ms=200.0)
    rng = random.Random(1)
    segs, lost_total, stall = 0, 0, 0.0
    for _ in range(500):
        t, lost = release_time(0.0, 40 * MSS, 0.0, lossy, rng)
        segs += 40
        lost_total += lost
        stall += t
    assert 0.015 < lost_total / segs < 0.025  # 2% of 20,000 segments, seed 1
    assert stall == pytest.approx(lost_total * 0.2)


def _echo_server() -> tuple[socket.socket, int]:
    srv = socket.create_server(("127.0.0.1", 0))

    def echo(conn: socket.socket) -> None:
        with conn:
            while data := conn.recv(65536):
                conn.sendall(data)

    def serve() -> None:
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:  # closed at the end of the test
                return
            threading.Thread(target=echo, args=(conn,), daemon=True).start()

    threading.Thread(target=serve, daemon=True).start()
    return srv, srv.getsockname()[1]


def test_relay_carries_every_byte_and_never_early(tmp_path):
    srv, port = _echo_server()
    relay = start_relay([f"tcp/127.0.0.1:{port}"], LinkConfig(delay_ms=40.0, loss=0.05, seed=3), tmp_path)
    try:
        front = int(relay.endpoints[f"tcp/127.0.0.1:{port}"].rsplit(":", 1)[1])
        payload = random.Random(5).randbytes(100_000)
        with socket.create_connection(("127.0.0.1", front)) as c:
            t0 = time.monotonic()
            c.sendall(payload[:10])
            got = b""
            while len(got) < 10:
                got += c.recv(65536)
            assert time.monotonic() - t0 >= 0.08  # there and back: at least twice the one-way delay
            c.sendall(payload[10:])
            while len(got) < len(payload):
                chunk = c.recv(65536)
                assert chunk, "the relay closed the connection"
                got += chunk
        assert got == payload  # loss stalls, it never drops or reorders bytes
        time.sleep(1.2)  # the stats file is rewritten every second
        st = relay.stats()
        assert st["connections"] == 1 and st["bytes_up"] == len(payload) == st["bytes_down"]
        assert st["lost"] > 0 and st["stall_s"] == pytest.approx(st["lost"] * 0.2)
    finally:
        relay.stop()
        srv.close()


def test_crowd_of_clients_of_two_routers_behind_venue_wifi_completes_and_agrees(tmp_path):
    """4 world peers, clients of 2 routers (round robin) through the relay (50 ms, 2% segment loss),
    no looks: every replica complete and agreeing, and the traffic went through the lossy links."""
    link = LinkConfig(delay_ms=50.0, loss=0.02)
    r = run_crowd(4, 2, 0, 300, tmp_path, timeout=150.0, scene="park1", routers=2, link=link)
    assert r["routers"] == 2 and "50 ms" in r["link"]
    assert r["complete"] and r["agreed"], r
    assert r["photos"] == 8 and r["replica_sizes"] == [8] and r["fingerprints"] == 1
    eps = [json.loads(p.read_text())["endpoints"] for p in sorted(tmp_path.glob("peers/peer*.status.json"))]
    assert len(eps) == 4 and all(e["listen"] == [] for e in eps)  # clients listen nowhere
    # round robin: peers 0 and 2 behind one router's relay port, 1 and 3 behind the other's
    assert eps[0]["connect"] == eps[2]["connect"] != eps[1]["connect"] == eps[3]["connect"]
    st = r["link_stats"]
    assert st["connections"] >= 4 and st["bytes_down"] > 0 and st["lost"] > 0
    assert r["rebuilds"] is None or r["rebuilds"]["peers_reporting"] == 4
    # the seats' cameras were rendered by the one render service, its memory counted apart
    assert r["simulator"].startswith("render service") and r["simulator_memory_mb"]["peak_rss_mb"] > 50
    for phase in ("complete", "agreed"):
        m = r["memory_by_phase"][phase]
        assert m["processes"] == 4
        assert 0 < m["RssAnon_median"] < m["VmRSS_median"] <= m["VmHWM_median"] <= m["VmHWM_max"]


def test_memory_of_a_process_is_read_from_proc_and_a_gone_one_is_empty():
    me = process_memory_mb(os.getpid())
    assert set(me) == {"VmHWM", "VmRSS", "RssAnon", "RssFile"} and me["VmHWM"] >= me["VmRSS"] > 0
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    assert process_memory_mb(p.pid) == {}
    m = memory_phase([os.getpid(), p.pid])
    assert m["processes"] == 1 and m["VmHWM_max"] == m["VmHWM_median"] >= m["VmRSS_median"]
