"""The harness stops every process it started however the run ends: a failing assertion inside the
block, SIGINT (Ctrl-C) of the harness process; and its faults do what they say (SIGSTOP / SIGCONT,
SIGKILL, restart with the same store file)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from simulations.scenario import Scenario, ScenarioConfig

pytestmark = [pytest.mark.network]

SMALL = ScenarioConfig(scene="park1", photos_per_seat=2, max_features=300, seats=2)


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # a zombie not yet reaped by its parent counts as gone
    return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"


def test_failing_assertion_stops_every_process(tmp_path) -> None:
    pids = []
    with pytest.raises(AssertionError, match="on purpose"):
        with Scenario(tmp_path, SMALL) as s:
            s.start_world_peers(["amy", "bo"])
            s.pause("bo")
            pids = [p.proc.pid for p in s.procs.values()]
            assert not pids, "on purpose"
    assert len(pids) == 2 and all(_gone(p) for p in pids)  # the paused one too


def test_faults_and_restart_with_the_same_store(scenario) -> None:
    s = scenario(scene="park1", photos_per_seat=2, max_features=300, seats=3)
    s.start_world_peers(["amy", "bo"])
    s.wait("complete", timeout_s=120)
    s.pause("bo")
    assert open(f"/proc/{s.proc('bo').proc.pid}/stat").read().split()[2] == "T"  # stopped
    s.resume("bo")
    s.kill("bo")
    assert s.proc("bo").proc.returncode == -signal.SIGKILL
    s.wait("left:bo", timeout_s=20)
    s.join("cy")
    s.restart("bo")
    s.wait("present:bo", timeout_s=60)
    s.wait("complete", timeout_s=120)
    st = s.proc("bo").status()
    assert set(st["photos"]) == s.published() and len(s.published()) == 6
    assert st["counters"]["ingested"] < 6  # its old store kept what it had: only cy's photos came anew
    kinds = [e.kind for e in s.timeline]
    assert kinds.index("pause") < kinds.index("resume") < kinds.index("kill") < kinds.index("restart")


def test_sigint_of_the_harness_leaves_no_peer(tmp_path) -> None:
    script = textwrap.dedent(f"""
        import sys, time
        from simulations.scenario import Scenario, ScenarioConfig
        with Scenario({str(tmp_path)!r}, ScenarioConfig(scene="park1", photos_per_seat=2, max_features=300,
                      seats=2)) as s:
            s.start_world_peers(["amy", "bo"])
            s.pause("amy")
            print(" ".join(str(p.proc.pid) for p in s.procs.values()), flush=True)
            time.sleep(120)
    """)
    h = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    pids = [int(x) for x in h.stdout.readline().split()]
    time.sleep(1.0)
    h.send_signal(signal.SIGINT)
    assert h.wait(timeout=60) != 0
    assert len(pids) == 2
    deadline = time.monotonic() + 10
    while not all(_gone(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert all(_gone(p) for p in pids)
