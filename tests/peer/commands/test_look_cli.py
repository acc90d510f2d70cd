"""`havealook look` error paths as a new user meets them (real Zenoh on 127.0.0.1; the peer and the
wrong-secret asker are subprocesses, the other askers run the CLI's main() in this process to keep
the suite quick): the wrong secret, a photo nobody shares, a target outside the photo, nobody
there, a malformed --target. Each is one line and a non-zero exit, within seconds, not the 120 s
timeout."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
from _net_util import SECRET

from peer.cli import main
from peer.net.launch import wait_until
from peer.net.secret import SECRET_ENV
from peer.net.zenoh_config import RENDEZVOUS_ENV, free_port
from simulations.scenario.data import real_photos, write_folder

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.realdata]

SESSION = "lookcli"


def _env(rendezvous: str, secret: str = SECRET) -> dict[str, str]:
    return dict(os.environ, **{SECRET_ENV: secret, RENDEZVOUS_ENV: rendezvous, "PYTHONUNBUFFERED": "1"})


@pytest.fixture(scope="module")
def alice(tmp_path_factory, shared_data):
    """One peer on the (per-test) local rendezvous with one photo, 259 x 387 pixels."""
    wd = tmp_path_factory.mktemp("look_cli")
    folder = write_folder(wd / "a", real_photos("lund-door", [0], scale=0.2, data=shared_data), "a")
    rv = f"tcp/127.0.0.1:{free_port()}"
    env = _env(rv)
    cmd = [sys.executable, "-m", "peer.cli", "peer", "--session", SESSION, "--id", "alice", "--photos", str(folder),
           "--db", str(wd / "alice.sqlite"), "--no-jpegs", "--exit-with-parent", "--json"]
    p = subprocess.Popen(cmd, stdout=open(wd / "alice.out", "w"), stderr=open(wd / "alice.err", "w"), env=env,
                         text=True, start_new_session=True)
    try:
        ready = wait_until(lambda: '"event": "ready"' in (wd / "alice.out").read_text(), 90)
        assert ready, (wd / "alice.err").read_text()
        yield {"wd": wd, "rv": rv, "env": env}
    finally:
        p.send_signal(signal.SIGTERM)
        p.wait(60)


def _look(env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "peer.cli", "look", "--session", SESSION, "--timeout", "60", *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)


def _error_line(r: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in r.stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def test_wrong_secret_is_one_line_and_exit_1(alice) -> None:
    r = _look(_env(alice["rv"], secret="WRONG"), "--photo", "alice.a0")
    assert r.returncode == 1, r.stdout + r.stderr
    line = _error_line(r)
    assert line.startswith(f"havealook look: error: the secret does not open the messages of session {SESSION}: "
                           "1 peer present"), line
    assert r.stderr.strip().splitlines() == [line]  # that one line only (the rejections it saw: -v)
    assert "asked" not in r.stdout  # nothing was asked
    assert SECRET not in r.stderr + r.stdout


def _main(capsys, monkeypatch, rendezvous: str, *args: str) -> tuple[int, str, str]:
    """`havealook look --session S --secret K ARGS` through the CLI's main() here: (exit, out, err)."""
    monkeypatch.setenv(RENDEZVOUS_ENV, rendezvous)
    try:
        code = main(["look", "--session", SESSION, "--secret", SECRET, "--timeout", "60", *args])
    except SystemExit as exc:  # argparse's usage errors
        code = int(exc.code)
    out, err = capsys.readouterr()
    return code, out, err


def _one_error(err: str) -> str:
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_photo_nobody_shares_is_an_error(alice, capsys, monkeypatch) -> None:
    code, out, err = _main(capsys, monkeypatch, alice["rv"], "--photo", "alice.nope")
    assert code == 1, out + err
    assert _one_error(err) == (f"havealook look: error: photo alice.nope is not shared in session {SESSION}: none "
                               "of the 1 peers present has it (ids are <peer>.<photo>)")


def test_target_outside_the_photo_is_an_error(alice, capsys, monkeypatch) -> None:
    code, out, err = _main(capsys, monkeypatch, alice["rv"], "--photo", "alice.a0", "--target", "5000,10")
    assert code == 2, out + err
    assert "--target 5000,10 is outside photo alice.a0 (259x387 pixels" in _one_error(err)


def test_target_x_comma_y_is_accepted(alice, capsys, monkeypatch) -> None:
    """The right spelling gets past parsing and the photo check: the look is asked (then times out)."""
    code, out, err = _main(capsys, monkeypatch, alice["rv"], "--photo", "alice.a0", "--target", "100,200", "--json",
                           "--timeout", "1")
    assert "error:" not in err, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["expected"] == ["alice"] and summary["photo_id"] == "alice.a0"


def test_nobody_at_the_rendezvous(capsys, monkeypatch) -> None:
    code, out, err = _main(capsys, monkeypatch, f"tcp/127.0.0.1:{free_port()}", "--photo", "alice.a0")
    assert code == 1
    line = _one_error(err)
    assert line.startswith("havealook look: error: no peer reachable at tcp/127.0.0.1:") and "is it running?" in line


@pytest.mark.parametrize("target", ["320", "1,2,3", "x,y", "nan,1"])
def test_target_is_one_argument_x_comma_y(target, capsys, monkeypatch) -> None:
    code, out, err = _main(capsys, monkeypatch, "off", "--photo", "alice.a0", "--target", target)
    assert code == 2
    assert "argument --target: expected" in err.splitlines()[-1]
