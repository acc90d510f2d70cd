"""`havealook scenario run FILE`: a shipped example passes; a copy with an impossible expectation
exits 1 naming it; no process of either run is left behind (their random session names are
searched for in every process's command line)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from simulations.scenario.scenario_file import load

pytestmark = [pytest.mark.network, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples" / "scenarios"


def _processes_with(text: str) -> list[int]:
    """Pids whose command line contains text (the harness's own children are gone when it exits)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if text in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                    out.append(int(d.name))
            except OSError:  # a process that just exited
                continue
    return out


def _run(path: Path, out: Path) -> tuple[subprocess.CompletedProcess, dict]:
    cmd = [sys.executable, "-m", "simulations.commands.scenario", "run", str(path), "--out", str(out), "--json",
           "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=dict(os.environ))
    return r, json.loads(r.stdout.strip().splitlines()[-1])


def test_every_example_parses() -> None:
    names = sorted(p.name for p in EXAMPLES.glob("*.toml"))
    assert {"demo.toml", "crowd_churn.toml", "late_joiner.toml", "hostile_flood.toml"} <= set(names)
    for p in EXAMPLES.glob("*.toml"):
        sf = load(p)
        assert sf.steps and sf.expect, p


def test_bad_files_are_clear_errors(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[scenario]\nscene = "park1"\n[[steps]]\nexplode = "bob"\n')
    with pytest.raises(ValueError, match="exactly one action"):
        load(bad)
    bad.write_text('[expect]\nsuccesses = "about 3"\n')
    with pytest.raises(ValueError, match="successes"):
        load(bad)
    bad.write_text('[scenario]\npeers = 5\n')
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['peers'\]"):
        load(bad)


def test_example_passes_and_impossible_copy_fails(tmp_path) -> None:
    example = EXAMPLES / "late_joiner.toml"
    r, res = _run(example, tmp_path / "pass")
    assert r.returncode == 0, r.stdout + r.stderr
    assert res["passed"] and res["failed"] == []
    assert all(c["ok"] for c in res["expectations"])
    assert res["photos"] == 12 and res["answers"] >= 3
    report = (tmp_path / "pass" / "report.md").read_text()
    assert "**PASS**" in report and "| join | dan |" in report and "| leave | alice |" in report
    assert _processes_with(res["session"]) == []

    impossible = tmp_path / "impossible.toml"
    impossible.write_text(example.read_text().replace('photos = "== 12"', 'photos = "== 12"\nsuccesses = ">= 99"'))
    r2, res2 = _run(impossible, tmp_path / "fail")
    assert r2.returncode == 1, r2.stdout + r2.stderr
    assert res2["failed"] == ["successes >= 99"]
    assert "FAIL: successes >= 99" in r2.stdout
    assert "**FAIL**: successes >= 99" in (tmp_path / "fail" / "report.md").read_text()
    assert _processes_with(res2["session"]) == []


def test_expectations_hold_or_fail_on_the_figures() -> None:
    from simulations.scenario.scenario_file import parse_expectation

    figures = {"successes": 3, "agree_s": 12.5, "false_claims": 0, "agree": True, "look_s": None}
    assert parse_expectation("successes", ">= 3").check(figures) == (True, 3)
    assert parse_expectation("agree_s", "<= 10").check(figures) == (False, 12.5)
    assert parse_expectation("false_claims", "== 0").check(figures) == (True, 0)
    assert parse_expectation("agree", "== true").check(figures) == (True, True)
    assert parse_expectation("look_s", "< 60").check(figures) == (False, None)  # never measured: fails
    assert parse_expectation("nothing", "> 0").check(figures) == (False, None)
    assert str(parse_expectation("agree_s", "<=10")) == "agree_s <= 10"
