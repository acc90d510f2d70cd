"""The scenario file format (TOML, read with tomllib) and its runner (`havealook scenario run`).

    [scenario]
    name = "five phones in park1, Bob killed half way"
    scene = "park1"            # any ScenarioConfig field: seed, seats, photos_per_seat, max_features, ...

    [[peers]]                  # started first, in order: world seats 0, 1, 2, ...
    ids = ["alice", "bob", "carol", "dan", "eve"]
    # or one peer from a folder:   id = "door", photos = "DIR"
    # or from a real set:          id = "hj", real = "herz-jesus-p25", images = [0, 1, 2]

    [[steps]]                  # run in order; each does one thing
    wait = "complete"          # a condition (Scenario.wait): complete, agree, look_done, present:<peer>, ...
    [[steps]]
    look = "alice"             # the harness asks "have a look" at alice's photo
    [[steps]]
    on = "first_step:bob"      # optional: wait for a condition first (or at = <seconds since the start>)
    kill = "bob"               # kill | pause | resume | restart | stop (a clean leave) | join | hostile | sleep
    [[steps]]
    join = "frank"             # a late joiner (next free world seat; or seat / photos / real, images)
    [[steps]]
    wait = "look_done"
    timeout = 300              # optional, seconds

    [expect]                   # metric = "<op> <number>"; op one of == != >= <= > <
    successes = ">= 3"
    false_claims = "== 0"
    agree_s = "<= 60"

The metrics are the keys of Scenario.results() (numbers and booleans). A step that fails (a
condition not reached in time, a peer that cannot start) ends the steps; it is reported and
fails the run ("steps" in the failed list).
"""

from __future__ import annotations

import dataclasses
import json
import operator
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from simulations.scenario.config import ScenarioConfig
from simulations.scenario.harness import Scenario, ScenarioError

ACTIONS = ("wait", "look", "kill", "pause", "resume", "restart", "stop", "join", "hostile", "sleep")
STEP_OPTIONS = {"on", "at", "timeout", "seat", "photos", "real", "images", "mode", "rate", "duration", "record_s",
                "photo"}
OPS: dict[str, Callable[[Any, Any], bool]] = {"==": operator.eq, "!=": operator.ne, ">=": operator.ge,
                                              "<=": operator.le, ">": operator.gt, "<": operator.lt}
_EXPECT = re.compile(r"^\s*(==|!=|>=|<=|>|<)\s*(true|false|-?\d+(?:\.\d*)?)\s*$", re.IGNORECASE)


@dataclass(frozen=True)
class Expectation:
    metric: str
    op: str
    value: float | bool

    def __str__(self) -> str:
        v = str(self.value).lower() if isinstance(self.value, bool) else f"{self.value:g}"
        return f"{self.metric} {self.op} {v}"

    def check(self, results: dict[str, Any]) -> tuple[bool, Any]:
        """(holds, the measured value); a metric that was never measured (None) fails."""
        got = results.get(self.metric)
        if got is None or isinstance(got, (list, dict, str)):
            return False, got
        return bool(OPS[self.op](got, self.value)), got


@dataclass(frozen=True)
class ScenarioFile:
    name: str
    config: ScenarioConfig
    peers: list[dict[str, Any]]
    steps: list[dict[str, Any]]
    expect: list[Expectation]
    path: Path


def parse_expectation(metric: str, text: str) -> Expectation:
    m = _EXPECT.match(str(text))
    if not m:
        raise ValueError(f"expect.{metric} = {text!r}: expected '<op> <number>' with op one of {' '.join(OPS)}")
    op, v = m.group(1), m.group(2).lower()
    value: float | bool = v == "true" if v in ("true", "false") else float(v)
    return Expectation(metric, op, value)


def load(path: str | Path) -> ScenarioFile:
    """Read and check a scenario file; ValueError naming what is wrong (FileNotFoundError if absent)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{p}: not valid TOML: {exc}") from exc
    unknown = set(data) - {"scenario", "peers", "steps", "expect"}
    if unknown:
        raise ValueError(f"{p}: unknown section(s) {sorted(unknown)}")
    head = dict(data.get("scenario", {}))
    name = str(head.pop("name", p.stem))
    fields = {f.name for f in dataclasses.fields(ScenarioConfig)}
    bad = set(head) - fields
    if bad:
        raise ValueError(f"{p}: [scenario] has unknown key(s) {sorted(bad)} (known: name, {', '.join(sorted(fields))})")
    config = ScenarioConfig(**head)
    peers = list(data.get("peers", []))
    for i, spec in enumerate(peers):
        if not (("ids" in spec) ^ ("id" in spec)):
            raise ValueError(f"{p}: peers[{i}] needs ids = [...] (world seats) or id = ... (one peer)")
        extra = set(spec) - {"ids", "id", "seat", "photos", "real", "images"}
        if extra:
            raise ValueError(f"{p}: peers[{i}] has unknown key(s) {sorted(extra)}")
    steps = list(data.get("steps", []))
    for i, st in enumerate(steps):
        acts = [a for a in ACTIONS if a in st]
        if len(acts) != 1:
            raise ValueError(f"{p}: steps[{i}] needs exactly one action of {', '.join(ACTIONS)} (got {acts or 'none'})")
        extra = set(st) - set(ACTIONS) - STEP_OPTIONS
        if extra:
            raise ValueError(f"{p}: steps[{i}] has unknown key(s) {sorted(extra)}")
    expect = [parse_expectation(k, v) for k, v in data.get("expect", {}).items()]
    return ScenarioFile(name, config, peers, steps, expect, p)


def _start_peers(s: Scenario, peers: list[dict[str, Any]]) -> None:
    world_ids = [pid for spec in peers for pid in spec.get("ids", [])]
    if world_ids:
        s.start_world_peers(world_ids, seats=s.config.seats or len(world_ids) + _joiners_hint(s))
    for spec in peers:
        if "id" in spec:
            s.add(_one_spec(s, spec["id"], spec))


_JOINERS: dict[int, int] = {}


def _joiners_hint(s: Scenario) -> int:
    return _JOINERS.get(id(s), 0)


def _one_spec(s: Scenario, pid: str, opts: dict[str, Any]):
    if "photos" in opts:
        return s.photos_spec(pid, opts["photos"])
    if "real" in opts:
        return s.real_spec(pid, opts["real"], opts.get("images", [0, 1]))
    raise ValueError(f"peer {pid}: give ids = [...] for world seats, or photos = DIR, or real = SET")


def _do(s: Scenario, st: dict[str, Any]) -> None:
    timeout = st.get("timeout")
    if "at" in st:
        s.wait(f"t>={float(st['at'])}", timeout_s=float(st["at"]) + 1.0)
    if "on" in st:
        s.wait(str(st["on"]), timeout_s=timeout)
    act = next(a for a in ACTIONS if a in st)
    arg = st[act]
    if act == "wait":
        s.wait(str(arg), timeout_s=timeout)
    elif act == "sleep":
        s.sleep(float(arg))
    elif act == "look":
        s.look(str(arg), photo=st.get("photo"))
    elif act in ("kill", "pause", "resume", "restart", "stop"):
        getattr(s, act)(str(arg))
    elif act == "join":
        if "photos" in st or "real" in st:
            s.join(str(arg), spec=_one_spec(s, str(arg), st))
        else:
            s.join(str(arg), seat=st.get("seat"))
    elif act == "hostile":
        s.hostile(str(arg), mode=st.get("mode", "junk"), rate=float(st.get("rate", 200.0)),
                  duration_s=float(st.get("duration", 10.0)), record_s=float(st.get("record_s", 5.0)))


def run_scenario_file(path: str | Path, out: str | Path, say: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run a scenario file with its peers' files in ``out``; returns the results with
    "expectations" ([{check, value, ok}]), "failed" (the checks that did not hold), "passed",
    "timeline"; writes OUT/report.md and OUT/results.json."""
    from simulations.scenario.report import write_report

    sf = load(path)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    error = None
    with Scenario(out, sf.config, say=say, name=sf.name) as s:
        _JOINERS[id(s)] = sum(1 for st in sf.steps if "join" in st and "photos" not in st and "real" not in st)
        try:
            _start_peers(s, sf.peers)
            for i, st in enumerate(sf.steps):
                try:
                    _do(s, st)
                except ScenarioError as exc:
                    error = f"step {i + 1} ({_label(st)}): {exc}"
                    s.event("error", detail=error)
                    break
            s.sleep(sf.config.settle_s)
            results = s.results()
        finally:
            _JOINERS.pop(id(s), None)
    results["exit_codes"] = dict(s.exit_codes)
    results["timeline"] = [e.as_dict() for e in s.timeline]
    checks = []
    for e in sf.expect:
        ok, got = e.check(results)
        checks.append({"check": str(e), "value": got, "ok": ok})
    failed = [c["check"] for c in checks if not c["ok"]]
    if error is not None:
        failed.append(f"steps: {error}")
    results.update({"name": sf.name, "file": str(sf.path), "expectations": checks, "error": error,
                    "failed": failed, "passed": not failed})
    (out / "results.json").write_text(json.dumps(results, indent=1, default=str))
    write_report(out / "report.md", results, sf.steps)
    return results


def _label(st: dict[str, Any]) -> str:
    return ", ".join(f"{k} = {v}" for k, v in st.items())
