"""A newcomer's first hour, network side (issue 18): endpoint strings, the local rendezvous plan,
rejections logged once per sender per minute, strict JSON status, and the secret check against
the heartbeats real peers publish on 127.0.0.1 (no port of the machine-wide default is used:
every test picks its own through HAVEALOOK_RENDEZVOUS or explicit endpoints)."""

from __future__ import annotations

import argparse
import json
import logging
import math
import socket
import time

import pytest
import zenoh
from _net_util import SECRET, SESSION

from peer.net.launch import wait_until
from peer.net.node import Peer
from peer.net.secret_check import OK, UNKNOWN, WRONG, SecretCheck
from peer.net.status import StatusFile, json_safe, to_json
from peer.net.wire import RejectLog, reject_sender
from peer.net.zenoh_config import (
    RENDEZVOUS_ENV,
    endpoint_arg,
    endpoints_of,
    free_port,
    make_config,
    open_error,
    plan,
    unreachable,
)
from protocol import Sealer, keys, session_key

# --- endpoint strings --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, want",
    [
        ("127.0.0.1:7447", "tcp/127.0.0.1:7447"),
        ("tcp/0.0.0.0:7447", "tcp/0.0.0.0:7447"),
        ("tcp/[::1]:7447", "tcp/[::1]:7447"),
        ("udp/192.168.1.10:7447", "udp/192.168.1.10:7447"),
        ("tcp/127.0.0.1:7447#iface=lo", "tcp/127.0.0.1:7447#iface=lo"),
    ],
)
def test_good_endpoints_are_normalised(text, want) -> None:
    assert endpoint_arg(text) == want


@pytest.mark.parametrize("text", ["tcp/localhost", "tcp/127.0.0.1:99999", "127.0.0.1", "tcp/:7447", "TCP!/x", " "])
def test_bad_endpoints_are_usage_errors(text) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="endpoint"):
        endpoint_arg(text)


# --- the local rendezvous plan -----------------------------------------------------------------


def test_first_peer_holds_the_rendezvous_later_ones_connect(monkeypatch) -> None:
    port = free_port()
    rv = f"tcp/127.0.0.1:{port}"
    monkeypatch.setenv(RENDEZVOUS_ENV, rv)
    first = plan()
    assert first.holds_rendezvous and first.listen == (rv,) and first.connect == ()
    with zenoh.open(first.config()) as z1:
        second = plan()  # the port is taken now: connect to it, listen on a concrete free port
        assert not second.holds_rendezvous and second.connect == (rv,)
        assert second.listen[0].startswith("tcp/127.0.0.1:") and not second.listen[0].endswith(":0")
        asker = plan(role="join")
        assert asker.connect == (rv,)
        with zenoh.open(second.config()) as z2:
            assert unreachable(z2, second.connect, 10.0) == []  # it has a link to the first
            assert wait_until(lambda: str(z1.zid()) in {str(z) for z in z2.info.peers_zid()}, 10)
    # an asker or a client never takes the rendezvous, even when it is free
    assert plan(role="join").connect == (rv,)
    assert plan("client").listen == () and plan("client").connect == (rv,)


def test_explicit_endpoints_or_off_skip_the_rendezvous(monkeypatch) -> None:
    monkeypatch.setenv(RENDEZVOUS_ENV, f"tcp/127.0.0.1:{free_port()}")
    p = plan(listen=["tcp/127.0.0.1:0"])
    assert p.rendezvous is None and p.connect == () and not p.listen[0].endswith(":0")
    assert plan(connect=["tcp/127.0.0.1:1"]).rendezvous is None
    monkeypatch.setenv(RENDEZVOUS_ENV, "off")
    assert plan().rendezvous is None and plan().connect == ()


def test_connect_to_nothing_is_found_unreachable_and_port_in_use_is_one_line() -> None:
    nothing = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(make_config("peer", ["tcp/127.0.0.1:0"], [nothing])) as z:
        assert unreachable(z, [nothing], 1.0) == [nothing]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        with pytest.raises(zenoh.ZError) as err:
            zenoh.open(make_config("peer", [taken], []))
    line = open_error(err.value, [taken])
    assert line.startswith(f"cannot listen on {taken}: the port is in use") and "\n" not in line
    assert ".rs:" not in line  # no Zenoh source paths


# --- rejections: once per sender per minute -----------------------------------------------------


class _Lines(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


@pytest.fixture
def peer_log():
    h = _Lines()
    lg = logging.getLogger("havealook.peer")
    lg.addHandler(h)
    old = lg.level
    lg.setLevel(logging.WARNING)
    yield h
    lg.removeHandler(h)
    lg.setLevel(old)


def test_reject_log_once_per_sender_per_minute_with_a_count(peer_log) -> None:
    now = [1000.0]
    rl = RejectLog(clock=lambda: now[0])
    k_alice = keys.info("s", "alice")
    for _ in range(31):  # a wrong-secret peer's heartbeats and photos, 2 s apart, for a minute
        rl.note(k_alice, "authentication failed: wrong session secret")
        rl.note(keys.features("s", "bob", "p1"), "authentication failed: wrong session secret")
        now[0] += 2.0
    # first rejection of each sender at once; then one line per sender per minute with the count
    assert peer_log.lines[0] == f"rejected message from alice on {k_alice}: authentication failed: wrong session secret"
    assert peer_log.lines[1].startswith("rejected message from bob on havealook/s/features/bob/p1")
    counted = [ln for ln in peer_log.lines[2:]]
    assert len(counted) == 2 and {ln.split(" from ")[1].split(" ")[0] for ln in counted} == {"alice", "bob"}
    assert all(ln.startswith("rejected 29 more messages from ") and "(authentication failed x29; last on" in ln
               for ln in counted), counted
    rl.flush()  # the ones at t = 60 s (counted after the lines)
    assert len(peer_log.lines) == 6 and peer_log.lines[-1].startswith("rejected 1 more messages from")
    rl.flush()
    assert len(peer_log.lines) == 6  # nothing left to say


def test_reject_log_is_bounded_under_a_flood_of_made_up_senders(peer_log) -> None:
    now = [0.0]
    rl = RejectLog(lines=5, clock=lambda: now[0])
    for i in range(10_000):
        rl.note(keys.features("s", f"junk{i}", "x"), "authentication failed")
    assert len(peer_log.lines) == 5
    now[0] += 61.0
    rl.note(keys.features("s", "late", "x"), "authentication failed")
    assert len(peer_log.lines) == 7  # one summary of the 9995 others, one line for "late"
    assert peer_log.lines[5].startswith("rejected 9995 messages from 9995 more senders")


def test_reject_sender_labels() -> None:
    assert reject_sender(keys.answer("s", "r1", "carol")) == "carol"
    assert reject_sender(keys.cancel("s", "r1")) == "?"
    assert reject_sender(keys.info("s", "alice"), "query refused: authentication failed") == "an unknown asker"


# --- strict JSON status ----------------------------------------------------------------------------


def test_status_json_has_no_nan_and_stays_parseable(tmp_path) -> None:
    st = {"store": {"kendall_x": math.nan, "kendall_y": math.inf, "photos": 0}, "ids": {"b", "a"}, "t": (1, 2.5)}
    text = to_json(st)
    assert json.loads(text) == {"store": {"kendall_x": None, "kendall_y": None, "photos": 0}, "ids": ["a", "b"],
                                "t": [1, 2.5]}
    assert json_safe(float("nan")) is None
    f = StatusFile(tmp_path / "s.json", 0.0, lambda: st)
    f.write(force=True)
    json.loads((tmp_path / "s.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in status"))


# --- the secret check, with real peers on loopback ------------------------------------------------


@pytest.mark.network
def test_secret_check_tells_wrong_from_right_by_the_heartbeats(tmp_path) -> None:
    seed = f"tcp/127.0.0.1:{free_port()}"
    alice = Peer(SESSION, SECRET, "alice", zconf=make_config("peer", [seed], []), status_path=tmp_path / "a.json")
    with alice:
        zright = zenoh.open(make_config("peer", ["tcp/127.0.0.1:0"], [seed]))
        zwrong = zenoh.open(make_config("peer", ["tcp/127.0.0.1:0"], [seed]))
        try:
            right = SecretCheck(SESSION, session_key(SESSION, SECRET), "me1").start(zright)
            wrong = SecretCheck(SESSION, session_key(SESSION, "WRONG"), "me2").start(zwrong)
            assert right.wait(15).state == OK
            v = wrong.wait(15)
            assert v.state == WRONG and v.holders == 1 and v.failed >= 1 and v.opened == 0
            # a forged heartbeat on alice's key (sealed with a guessed key) cannot make the right one "wrong"
            zright.put(keys.info(SESSION, "alice"), Sealer().sign(session_key(SESSION, "guess"), b"\x90"))
            time.sleep(0.2)
            assert right.verdict().state == OK
            right.close()
            wrong.close()
        finally:
            zright.close()
            zwrong.close()
        assert alice.status()["endpoints"] == {"listen": [seed], "connect": []}
    # the status file a peer with an empty store leaves (Kendall figures undefined) is strict JSON
    st = json.loads((tmp_path / "a.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in status"))
    assert st["endpoints"] == endpoints_of(make_config("peer", [seed], [])) == {"listen": [seed], "connect": []}
    assert st["store"]["photos"] == st["store_state"]["photos"] == 0


def test_secret_check_undecided_without_heartbeats() -> None:
    c = SecretCheck("s", session_key("s", "k"), "me")
    assert c.verdict().state == UNKNOWN
    c.on_token(keys.peer_token("s", "ghost"), True)  # a token, no heartbeat yet
    assert c.wait(0.1).state == UNKNOWN
    c.on_info(keys.info("s", "me"), b"junk")  # our own key: ignored
    assert c.verdict().state == UNKNOWN
    c.on_info(keys.info("s", "ghost"), b"junk")
    assert c.verdict().state == WRONG
    c.on_token(keys.peer_token("s", "ghost"), False)  # it left: nobody to judge by
    assert c.verdict().state == UNKNOWN
