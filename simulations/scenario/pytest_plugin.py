"""pytest plugin (entry point ``pytest11``): scripted multi-peer scenarios as fixtures.

    def test_bob_killed_half_way(phones):             # tests/simulations/test_scenario_phones.py
        s = phones(5, scene="park1", photos_per_seat=15, max_features=2000)   # alice, bob, ...: seats 0-4
        s.wait("complete")
        s.look("alice")
        s.when("first_step:bob", lambda: s.kill("bob"))
        s.join("frank")
        s.wait("look_done"); s.wait("agree")
        r = s.results()
        assert r["successes"] >= 3 and r["false_claims"] == 0

Fixtures
- ``scenario``: a function ``scenario(**ScenarioConfig fields) -> Scenario`` (opened, in tmp_path);
  every scenario it made is closed at teardown, every process stopped, also when the test fails.
- ``phones``: ``phones(n, **config)`` = a scenario with n world peers (PHONE_NAMES, or a list of
  names) already started on n + 1 seats (one left for a late joiner).
On failure the timeline and the last lines of each peer's log are added to the test's report.
Markers: ``scenario_slow`` (a scenario of more than ~40 s): skipped unless ``--scenario-slow`` or
$HAVEALOOK_SCENARIO_SLOW=1 is given.
Option: ``--scenario-keep DIR`` keeps every scenario's files (stores, logs, status) under DIR, with
a report.md of its figures and timeline (its verdict line is the harness's, not the test's).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:  # the harness (numpy, OpenCV, Zenoh) is imported when a fixture is used, not at start-up
    from simulations.scenario.harness import Scenario

SLOW_ENV = "HAVEALOOK_SCENARIO_SLOW"
PHONE_NAMES = ("alice", "bob", "carol", "dan", "eve", "frank", "grace", "heidi", "ivan", "judy", "mallory",
               "niaj", "olivia", "peggy", "rupert", "sybil", "trent", "victor", "walter", "zoe")


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("havealook scenarios")
    g.addoption("--scenario-keep", default=None, metavar="DIR", help="keep every scenario's files under DIR")
    g.addoption("--scenario-slow", action="store_true", default=False,
                help=f"run the tests marked scenario_slow (also ${SLOW_ENV}=1); skipped otherwise")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--scenario-slow") or os.environ.get(SLOW_ENV, "") not in ("", "0"):
        return
    skip = pytest.mark.skip(reason=f"a slow multi-peer scenario: run with --scenario-slow or {SLOW_ENV}=1")
    for item in items:
        if item.get_closest_marker("scenario_slow") is not None:
            item.add_marker(skip)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "scenario_slow: a multi-peer scenario that takes more than ~40 s")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[None]:
    outcome = yield
    rep = outcome.get_result()
    made: list[Scenario] = getattr(item, "_havealook_scenarios", [])
    if rep.failed and made:
        for s in made:
            text = [f"{e.t:8.2f} s  {e.kind} {e.peer} {e.detail}" for e in s.timeline]
            for pid, p in s.procs.items():
                text += [f"--- {pid} log (last lines) ---", *p.log().splitlines()[-8:]]
            rep.sections.append((f"scenario {s.session} in {s.workdir}", "\n".join(text)))


@pytest.fixture
def scenario(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Callable[..., Scenario]]:
    """scenario(**config) -> an open Scenario in tmp_path (closed at teardown, processes stopped)."""
    made: list[Scenario] = []
    request.node._havealook_scenarios = made
    keep = request.config.getoption("--scenario-keep")
    base = Path(keep) / request.node.name if keep else tmp_path

    from simulations.scenario.config import ScenarioConfig
    from simulations.scenario.harness import Scenario

    def make(**config: Any) -> Scenario:
        s = Scenario(base / f"s{len(made)}", ScenarioConfig(**config), name=request.node.name)
        made.append(s)
        s.open()
        return s

    try:
        yield make
    finally:
        for s in made:
            s.close()
            if keep:  # the figures and the timeline beside the kept files
                from simulations.scenario.report import write_report

                r = s.results()
                r.update({"name": request.node.name, "passed": True, "failed": [],
                          "timeline": [e.as_dict() for e in s.timeline]})
                write_report(s.workdir / "report.md", r)


@pytest.fixture
def phones(scenario: Callable[..., Scenario]) -> Callable[..., Scenario]:
    """phones(n or [names], **config) -> a Scenario with n world peers started (alice, bob, ... or the
    names given, on seats 0, 1, ... in that order) on n + 1 seats unless config says seats."""

    def make(n: int | Sequence[str], **config: Any) -> Scenario:
        names = list(PHONE_NAMES[:n]) if isinstance(n, int) else list(n)
        config.setdefault("seats", len(names) + 1)
        s = scenario(**config)
        s.start_world_peers(names)
        return s

    return make
