"""`havealook peer` as a new user starts it (real subprocesses, real Zenoh on 127.0.0.1): two peers
with no --listen/--connect meet through the local rendezvous (its port chosen per test through
HAVEALOOK_RENDEZVOUS, never the machine-wide 7447), and every error path is one line."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _net_util import SECRET

from peer.cli import main
from peer.net.launch import wait_until
from peer.net.secret import SECRET_ENV
from peer.net.zenoh_config import RENDEZVOUS_ENV, free_port
from simulations.scenario.data import real_photos, write_folder

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.realdata]

SESSION = "firsthour"


def _env(rendezvous: str, secret: str = SECRET) -> dict[str, str]:
    return dict(os.environ, **{SECRET_ENV: secret, RENDEZVOUS_ENV: rendezvous, "PYTHONUNBUFFERED": "1"})


def _peer(wd: Path, pid: str, photos: Path, env: dict[str, str], *extra: str) -> subprocess.Popen:
    """`havealook peer --session S --id ID --photos DIR` (the secret in the environment), logs in wd/ID.err."""
    cmd = [sys.executable, "-m", "peer.cli", "peer", "--session", SESSION, "--id", pid, "--photos", str(photos),
           "--db", str(wd / f"{pid}.sqlite"), "--status", str(wd / f"{pid}.status.json"), "--no-jpegs",
           "--exit-with-parent", *extra]
    return subprocess.Popen(cmd, stdout=open(wd / f"{pid}.out", "w"), stderr=open(wd / f"{pid}.err", "w"), env=env,
                            text=True, start_new_session=True)


def _stop(p: subprocess.Popen) -> int:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(60)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(10)
    return p.returncode


def _status(wd: Path, pid: str) -> dict | None:
    try:
        return json.loads((wd / f"{pid}.status.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c}"))
    except (FileNotFoundError, json.JSONDecodeError):
        return None


@pytest.fixture(scope="module")
def folders(tmp_path_factory, shared_data) -> dict[str, Path]:
    wd = tmp_path_factory.mktemp("first_hour_photos")
    imgs = real_photos("lund-door", [0, 1], scale=0.2, data=shared_data)
    return {"a": write_folder(wd / "a", imgs[:1], "a"), "b": write_folder(wd / "b", imgs[1:], "b")}


@pytest.fixture(scope="module")
def pair(tmp_path_factory, folders):
    """alice and bob started by hand with no network flags: alice holds the rendezvous, bob joins."""
    wd = tmp_path_factory.mktemp("first_hour")
    rv = f"tcp/127.0.0.1:{free_port()}"
    env = _env(rv)
    alice = _peer(wd, "alice", folders["a"], env, "--json")
    assert wait_until(lambda: "holds_rendezvous" in (wd / "alice.out").read_text(), 60), (wd / "alice.err").read_text()
    bob = _peer(wd, "bob", folders["b"], env)
    try:
        want = {"alice.a0", "bob.b0"}
        ok = wait_until(lambda: all(set((_status(wd, p) or {}).get("photos", ())) == want
                                    for p in ("alice", "bob")), 90)
        assert ok, [(wd / f"{p}.err").read_text() for p in ("alice", "bob")]
        yield {"wd": wd, "rv": rv, "env": env, "alice": alice, "bob": bob}
    finally:
        _stop(alice)
        _stop(bob)


def test_two_peers_meet_with_no_flags_and_say_where_they_listen(pair) -> None:
    wd, rv = pair["wd"], pair["rv"]
    first = json.loads((wd / "alice.out").read_text().splitlines()[0])  # --json: the endpoints first
    assert first["event"] == "listening" and first["listen"] == [rv] and first["holds_rendezvous"] is True
    bob_err = (wd / "bob.err").read_text()
    assert "INFO havealook.net: peer bob listens on tcp/127.0.0.1:" in bob_err and f"connects to {rv}" in bob_err
    st_a, st_b = _status(wd, "alice"), _status(wd, "bob")
    assert st_a["endpoints"] == {"listen": [rv], "connect": []}
    assert st_b["endpoints"]["connect"] == [rv] and st_b["endpoints"]["listen"][0] in bob_err
    # the status' two store blocks agree (the "store" block was read only at open before)
    for st in (st_a, st_b):
        if not st["store_state"].get("rebuilding") and "error" not in st["store_state"]:
            assert st["store"]["photos"] == st["store_state"]["photos"] or st["store"].get("error")


def test_port_in_use_is_one_line(pair, folders, tmp_path) -> None:
    r = subprocess.run([sys.executable, "-m", "peer.cli", "peer", "--session", SESSION, "--id", "carol",
                        "--photos", str(folders["a"]), "--db", str(tmp_path / "c.sqlite"), "--listen", pair["rv"]],
                       capture_output=True, text=True, env=pair["env"], timeout=120)
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip().splitlines() == [
        f"havealook peer: error: cannot listen on {pair['rv']}: the port is in use (another peer or program holds "
        "it); choose another --listen port, or omit --listen to use a free one"]
    assert not (tmp_path / "c.sqlite").exists()  # nothing written


def test_wrong_secret_peer_warns_and_the_others_count_it_once(pair, folders, tmp_path) -> None:
    env = _env(pair["rv"], secret="WRONG")
    eve = _peer(tmp_path, "eve", folders["a"], env, "--json")
    try:
        assert wait_until(lambda: "does not open the messages" in (tmp_path / "eve.err").read_text(), 60), (
            (tmp_path / "eve.err").read_text())
    finally:
        assert _stop(eve) == 0
    err = (tmp_path / "eve.err").read_text()
    line = next(ln for ln in err.splitlines() if "does not open" in ln)
    assert "WARNING" in line and f"session {SESSION}" in line and SECRET not in err
    out = (tmp_path / "eve.out").read_text().strip().splitlines()
    last = json.loads(out[-1])  # --json: the final status last
    assert last["event"] == "left" and last["peer_id"] == "eve" and last["photos"] == ["eve.a0"]
    # alice logs eve's rejected messages once (then counts), not one line per message
    time.sleep(0.5)
    alice_lines = [ln for ln in (pair["wd"] / "alice.err").read_text().splitlines() if "from eve " in ln]
    assert 1 <= len(alice_lines) <= 2, alice_lines


def test_connect_to_nothing_warns(folders, tmp_path) -> None:
    with socket.socket() as s:  # a port where nothing listens
        s.bind(("127.0.0.1", 0))
        nothing = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        p = _peer(tmp_path, "dan", folders["a"], _env("off"), "--connect", nothing, "--listen", "tcp/127.0.0.1:0")
        try:
            assert wait_until(lambda: f"no peer reachable at {nothing}; is it running?" in
                              (tmp_path / "dan.err").read_text(), 60), (tmp_path / "dan.err").read_text()
        finally:
            assert _stop(p) == 0


@pytest.mark.parametrize("flag, value", [("--connect", "tcp/localhost"), ("--listen", "tcp/127.0.0.1:70000")])
def test_bad_endpoint_is_a_usage_error(flag, value, folders, capsys) -> None:
    assert main(["peer", "--session", SESSION, "--secret", SECRET, "--photos", str(folders["a"]), flag, value]) == 2
    err = capsys.readouterr().err
    assert f"error: argument {flag}: bad Zenoh endpoint" in err.strip().splitlines()[-1] and "Traceback" not in err
