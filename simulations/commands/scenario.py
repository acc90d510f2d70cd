"""`havealook scenario run FILE [--json]`: run a scripted multi-peer scenario (TOML), check its expectations.

Exit 0 when every expectation holds, 1 naming the failed ones; writes OUT/report.md (Markdown, the
timeline of events) and OUT/results.json. Also runnable as `python -m simulations.commands.scenario`.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from peer import logs

log = logs.status("scenario")

# `havealook` loads this module for every command: run() imports the harness only when chosen.


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "scenario",
        help="scripted multi-peer scenarios (TOML): peers, faults, expectations, a Markdown report",
        description="Run a scenario file: start its peers as separate processes on loopback Zenoh, run its steps "
        "and faults, check its expectations. See examples/scenarios/.",
    )
    ssub = p.add_subparsers(dest="scenario_command", metavar="ACTION", required=True)
    r = ssub.add_parser("run", help="run one scenario file")
    r.add_argument("file", metavar="FILE", help="scenario file (.toml)")
    r.add_argument("--out", default=None, help="peers' files and the report (default out/scenarios/<file stem>)")
    # -q (every command's): do not print the timeline as it happens
    r.add_argument("--json", action="store_true", help="print the results as one JSON object on the last line")
    r.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from simulations.scenario.scenario_file import run_scenario_file

    # The harness's own observer (a bystander peer) logs every message a hostile member sends it;
    # the peers' logs and status files keep those figures: here they would drown the timeline.
    if not getattr(args, "verbose", 0):  # set by peer.cli from -v/-q
        logging.getLogger("havealook.peer").setLevel(logging.ERROR)
    path = Path(args.file)
    if not path.is_file():
        raise FileNotFoundError(f"no scenario file {path}")
    out = Path(args.out) if args.out else Path("out") / "scenarios" / path.stem

    def say(m: str) -> None:
        log.info("%s", m)  # the timeline, as status lines on stderr (-q: none)

    r = run_scenario_file(path, out, say=say)
    verdict = "pass" if r["passed"] else "FAIL: " + "; ".join(r["failed"])
    print(f"scenario {r['name']}: {verdict} ({r['duration_s']:.0f} s); see {out / 'report.md'}")
    if args.json:
        print(json.dumps({k: v for k, v in r.items() if k != "timeline"}, default=str))
    return 0 if r["passed"] else 1


def main(argv: list[str] | None = None) -> int:
    """`python -m simulations.commands.scenario run FILE` (the same as `havealook scenario run FILE`)."""
    from peer.cli import main as cli_main  # the same options, errors and logs as `havealook`

    return cli_main(["scenario", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())
