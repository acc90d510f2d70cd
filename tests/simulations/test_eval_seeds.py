"""`havealook eval --seeds`: several world seeds, successes by ground truth with 95% Wilson intervals,
claimed successes and false claims, per scene and seed and overall."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from peer.geometry.camera import Camera
from simulations.commands.eval import parse_seeds
from simulations.evaluate import (
    PairResult,
    aggregate,
    false_claim_lines,
    summary_line,
    target_centred,
    wilson_interval,
)
from simulations.pairs import Pair

ROOT = Path(__file__).resolve().parents[2]


def test_wilson_interval_matches_published_values():
    # Newcombe (1998), Statistics in Medicine 17:857, Table I, method 3 (Wilson score, no correction).
    assert wilson_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=5e-5)
    assert wilson_interval(15, 148) == pytest.approx((0.0624, 0.1605), abs=5e-5)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=5e-5)
    # All or nothing: the bound on the observed side is exact, the other is z^2 / (n + z^2).
    z2 = 1.959963984540054 ** 2
    assert wilson_interval(0, 10) == pytest.approx((0.0, z2 / (10 + z2)))
    assert wilson_interval(30, 30) == pytest.approx((30 / (30 + z2), 1.0))
    assert wilson_interval(0, 0) == (0.0, 1.0)  # no runs: no evidence
    for bad in ((3, 2), (-1, 4), (0, -1)):
        with pytest.raises(ValueError, match="successes <= runs"):
            wilson_interval(*bad)


def test_seeds_take_lists_and_ranges_and_refuse_the_rest():
    assert parse_seeds("0,1,2,3,4") == parse_seeds("0-4") == (0, 1, 2, 3, 4)
    assert parse_seeds(" 2 ") == (2,)
    assert parse_seeds("0-1,7") == (0, 1, 7)
    for bad in ("", "a", "4-2", "1,1", "-1", "0-2,2"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)


def _run(outcome: str, centred: bool, seed: int = 0) -> PairResult:
    claimed = outcome == "success"
    return PairResult(scene="park1", index=0, rotation_deg=90.0, occluded=False, outcome=outcome, centred=centred,
                      success=claimed and centred, intermediate_views=1, captures=2, frames=10,
                      guidance_seconds=1.0, feed_seconds=0.1, final_offset=0.0, statuses=["ok"], seed=seed,
                      false_claim=claimed and not centred)


def test_aggregate_counts_a_claim_without_ground_truth_as_a_false_claim_not_a_success():
    runs = [_run("success", True), _run("success", False), _run("budget", True), _run("no supporting set", False)]
    a = aggregate(runs)
    assert (a["runs"], a["successes"], a["claimed_successes"], a["false_claims"]) == (4, 1, 2, 1)
    assert a["success_rate"] == 0.25
    assert a["success_ci95"] == pytest.approx(list(wilson_interval(1, 4)))
    assert runs[1].verdict() == "claimed success, NOT centred by ground truth (false claim)"
    assert runs[0].verdict().startswith("claimed success, centred by ground truth")
    assert "failure" in runs[2].verdict() and "claimed" not in runs[2].verdict()
    assert aggregate([])["runs"] == 0 and aggregate([])["success_ci95"] == [0.0, 1.0]


def test_summary_names_false_claims_and_counts_any_outcome_apart_from_claims():
    # "unconfirmed": the session found the target near the centre but did not claim success
    runs = [_run("success", True), _run("success", False, seed=2), _run("unconfirmed", True),
            _run("unconfirmed", False), _run("budget", False)]
    runs[1].index, runs[1].final_offset = 3, 0.107
    a = aggregate(runs)
    assert (a["successes"], a["claimed_successes"], a["false_claims"]) == (1, 2, 1)
    assert a["outcomes"] == {"success": 2, "unconfirmed": 2, "budget": 1}
    assert a["centred_unclaimed"] == 1  # the unconfirmed run that was centred: a success not claimed
    assert a["false_claim_runs"] == ["park1 seed 2 pair 3"]
    assert runs[2].verdict() == "unconfirmed (no claim), centred by ground truth: yes (failure)"
    line = summary_line("park1 seed 0", a)
    assert line.startswith("park1 seed 0: success (ground truth) 1/5 (20%, 95% interval ")
    assert "claimed success 2, false claims 1, centred without a claim 1" in line
    assert line.endswith("outcomes success 2, unconfirmed 2, budget 1")
    assert false_claim_lines(runs) == [
        "false claim: park1 seed 2 pair 3 (claimed success; by ground truth P_T is 0.107 of the width from the "
        "centre of the final view)"
    ]


@pytest.mark.slow
def test_eval_on_two_seeds_reports_per_seed_and_overall_figures_from_the_runs(tmp_path):
    out = tmp_path / "ev"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "peer.cli", "eval", "--scenes", "park1", "--pairs", "1", "--seeds", "0-1",
           "--photos", "16", "--max-captures", "2", "--out", str(out), "--json"]
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["seeds"] == [0, 1]
    everything = []
    for block in summary["per_seed"]:
        seed = block["seed"]
        doc = json.loads((out / f"seed{seed}" / "results.json").read_text())
        assert doc["config"]["seed"] == seed
        stored = json.loads((out / f"seed{seed}" / "park1" / "pairs.json").read_text())
        pairs = {p.index: p for p in (Pair.from_json(d) for d in stored)}
        rows = doc["scenes"][0]["pairs_detail"]
        assert len(rows) == 1 and all(r["seed"] == seed for r in rows)
        for row in rows:  # each run judged again on ground truth
            centred = target_centred(Camera.from_json(row["final_camera"]), pairs[row["index"]].target_array)
            assert centred == row["centred"]
            assert row["success"] == (row["outcome"] == "success" and centred)
            assert row["false_claim"] == (row["outcome"] == "success" and not centred)
        k, n = sum(r["success"] for r in rows), len(rows)
        for fig in (block["overall"], block["scenes"][0]):
            assert fig["successes"] == k
            assert fig["false_claims"] == sum(r["false_claim"] for r in rows)
            assert fig["claimed_successes"] == sum(r["outcome"] == "success" for r in rows)
            assert fig["success_ci95"] == pytest.approx(list(wilson_interval(k, n)))
        assert block["overall"]["runs"] == n
        everything += rows
    # Overall: every run of both seeds, and the scene's line over seeds is the same set.
    k, n = sum(r["success"] for r in everything), len(everything)
    for fig in (summary["overall"], summary["per_scene"][0]):
        assert (fig["runs"], fig["successes"]) == (n, k) == (2, k)
        assert fig["false_claims"] == sum(r["false_claim"] for r in everything)
        lo, hi = fig["success_ci95"]
        assert (lo, hi) == pytest.approx(wilson_interval(k, n))
        assert 0.0 <= lo <= k / n <= hi <= 1.0
    assert set(summary["per_scene"][0]["per_seed"]) == {"0", "1"}
    # The seeds are different worlds: their pairs differ.
    assert json.loads((out / "seed0" / "park1" / "pairs.json").read_text()) != \
        json.loads((out / "seed1" / "park1" / "pairs.json").read_text())
    report = (out / "report.md").read_text()
    assert "## Seed 0" in report and "## Seed 1" in report and "## Overall (every seed)" in report
    assert f"| all | {k}/{n} " in report
    assert "claimed success, NOT centred" in done.stderr or summary["overall"]["false_claims"] == 0
    assert "centred=" not in done.stderr  # the old wording counted a claim as a failure without saying so
