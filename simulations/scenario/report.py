"""The Markdown report of a scenario run: verdict, expectations, figures, answers, timeline."""

from __future__ import annotations

from pathlib import Path
from typing import Any

FIGURES = ("peers", "photos", "looks", "responders", "answers", "claimed", "judged", "successes", "false_claims",
           "complete_s", "agree", "agree_s", "first_update_median_s", "first_update_worst_s", "look_s",
           "peak_rss_mb_median", "peak_rss_mb_max", "hostile_sent", "rejected", "ingest_errors", "routers", "link",
           "duration_s")


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)


def render(results: dict[str, Any], steps: list[dict[str, Any]] | None = None) -> str:
    """The report as Markdown text (results as run_scenario_file returns them)."""
    ok = results.get("passed")
    lines = [f"# Scenario: {results.get('name', '')}", "",
             f"**{'PASS' if ok else 'FAIL'}**" + ("" if ok else f": {'; '.join(results.get('failed', []))}"),
             "", f"File `{results.get('file', '')}`, session `{results.get('session', '')}`, "
             f"{_fmt(results.get('duration_s'))} s.", ""]
    if results.get("expectations"):
        lines += ["| expectation | measured | holds |", "| --- | --- | --- |"]
        lines += [f"| `{c['check']}` | {_fmt(c['value'])} | {'yes' if c['ok'] else '**no**'} |"
                  for c in results["expectations"]]
        lines.append("")
    lines += ["| figure | value |", "| --- | --- |"]
    lines += [f"| {k} | {_fmt(results.get(k))} |" for k in FIGURES if k in results]
    lines += ["", "Successes and false claims by ground truth: P_T (the world point behind the centre of the "
              "asked photo) in the central 20% of the responder's final view; a false claim is a responder "
              "that said \"success\" while it is not.", ""]
    per = results.get("per_responder") or []
    if per:
        lines += ["| responder | outcome | steps | claimed | success (truth) | offset / width | first update (s) |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        lines += [f"| {a['peer']} | {_fmt(a['outcome'])} | {_fmt(a['steps'])} | {_fmt(a['claimed'])} | "
                  f"{_fmt(a['success'])} | {_fmt(a['offset'])} | {_fmt(a['first_update_s'])} |" for a in per]
        lines.append("")
    lines += ["## Timeline", "", "| t (s) | event | peer | detail |", "| --- | --- | --- | --- |"]
    lines += [f"| {e['t']:.2f} | {e['kind']} | {e['peer']} | {e['detail'].replace('|', '/')} |"
              for e in results.get("timeline", [])]
    if steps:
        lines += ["", "## Steps", ""]
        lines += [f"{i + 1}. " + ", ".join(f"{k} = {v}" for k, v in st.items()) for i, st in enumerate(steps)]
    return "\n".join(lines) + "\n"


def write_report(path: str | Path, results: dict[str, Any], steps: list[dict[str, Any]] | None = None) -> Path:
    p = Path(path)
    p.write_text(render(results, steps))
    return p
