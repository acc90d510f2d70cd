"""Look requests end to end over real Zenoh on 127.0.0.1: `havealook look` asks, every peer present
answers (guidance on its own camera, or why it cannot help), the asker prints the answers."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from _net_util import SECRET, SESSION

from peer.commands.peer import SECRET_ENV
from peer.net.launch import wait_until
from simulations.scenario import Scenario, ScenarioConfig

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.realdata]


@pytest.fixture(scope="module")
def pair(tmp_path_factory, shared_data):
    # two folder peers of the harness, nobody else in the session (no observer: `look` expects just them)
    cfg = ScenarioConfig(max_features=None, real_scale=0.25, observer=False)  # small: guidance steps stay quick
    with Scenario(tmp_path_factory.mktemp("look"), cfg, session=SESSION, secret=SECRET) as s:
        procs = [s.add(s.real_spec("amy", "lund-door", [0, 1], "a", shared_data)),
                 s.add(s.real_spec("bo", "lund-door", [2, 3], "b", shared_data))]
        want = {"amy.a0", "amy.a1", "bo.b0", "bo.b1"}
        assert wait_until(lambda: all(p.photos() == want for p in procs), 120), [p.photos() for p in procs]
        yield procs


def _look(seed: str, photo: str, *extra: str, secret: str = SECRET) -> subprocess.CompletedProcess:
    env = dict(os.environ, **{SECRET_ENV: secret})
    cmd = [
        sys.executable,
        "-m",
        "peer.cli",
        "look",
        "--session",
        SESSION,
        "--connect",
        seed,
        "--photo",
        photo,
        "--wait-peers",
        "2",
        "--timeout",
        "90",
        *extra,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=150)


def test_every_peer_answers_a_look(pair) -> None:
    procs = pair
    r = _look(procs[0].endpoint, "bo.b1", "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["complete"] is True
    assert set(summary["expected"]) == {"amy", "bo"}
    assert set(summary["done"]) == {"amy", "bo"}
    assert set(summary["first_update_s"]) == {"amy", "bo"}  # every responder streamed at least one update
    for who, d in summary["done"].items():
        # either guidance ran on the peer's camera, or the peer says clearly why it could not
        assert d["outcome"], who
        if d["outcome"].startswith("guidance unavailable"):
            assert d["steps"] == 0


def test_unknown_photo_is_an_error(pair) -> None:
    """Issue 18: a photo no peer present shares is one error line and exit 1 (it was exit 0 with
    every peer's "cannot help"), found before anything is asked."""
    procs = pair
    r = _look(procs[0].endpoint, "nobody.x")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "havealook look: error: photo nobody.x is not shared in session itest" in r.stderr
    assert "asked" not in r.stdout


def test_wrong_secret_is_found_at_once(pair) -> None:
    """Issue 18: the asker with the wrong secret says so in one line (from the peers' signed
    heartbeats, none of which opens) and exits 1, instead of waiting for the timeout with
    answers=0/2; no look is published and nobody is expected to answer (issue 17: presence needs a
    verified heartbeat); every peer logs the asker's traffic as rejected."""
    procs = pair
    r = _look(procs[0].endpoint, "amy.a0", secret="not the secret")
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert "error: the secret does not open the messages of session itest: 2 peers present" in r.stderr
    assert "asked" not in r.stdout and "not the secret" not in r.stdout + r.stderr
    assert "'amy'" not in r.stdout and "answers=0/2" not in r.stdout
    assert wait_until(lambda: all("on havealook/itest/" in p.log() and "rejected message from" in p.log()
                                  for p in procs), 10)


def test_bad_photo_id_is_a_clear_error(pair) -> None:
    r = _look(pair[0].endpoint, "no-dot-here")
    assert r.returncode == 1
    assert "error" in r.stderr and "<peer>.<photo>" in r.stderr


def test_requester_gathers_and_cancels(pair) -> None:
    """An in-process requester: a second request queued behind a first is cancelled before it starts."""
    from peer.net.node import ACCEPTED, Peer
    from peer.net.zenoh_config import make_config
    from protocol import GuidanceDone

    procs = pair
    conf = make_config("peer", ["tcp/127.0.0.1:0"], [procs[0].endpoint])
    with Peer(SESSION, SECRET, "asker", zconf=conf, replica=False) as me:
        assert wait_until(lambda: me.present() >= {"amy", "bo"}, 20)
        first = me.look("amy.a0")
        second = me.look("amy.a1", target=(10.0, 20.0))
        second.cancel("changed my mind")
        assert first.wait(120) and second.wait(120), (first.summary(), second.summary())
        for who in ("amy", "bo"):
            assert first.updates[who][0].state == ACCEPTED
            assert isinstance(first.done[who], GuidanceDone) and first.done[who].outcome != "cancelled"
            assert second.done[who].outcome == "cancelled"
            assert who not in second.first_step_s  # no guidance ran for the cancelled request
        assert first.summary()["answered"] == ["amy", "bo"]
        first.close()
        second.close()
