"""Scripted multi-peer scenarios: a public harness for integration tests, with faults.

- ``Scenario`` (harness.py): start peers as separate processes on loopback (or in this process:
  ``Scenario.local``, local.py), wait for conditions, ask looks, inject faults, collect results
  with ground truth;
- ``data_dir``, ``real_photos``, ``write_folder`` (data.py): where the real photo sets are
  (--data DIR, $HAVEALOOK_DATA, ../shared/data) and photo folders made from them;
- ``run_scenario_file`` (scenario_file.py): the TOML format and its runner (`havealook scenario run`);
- ``write_report`` (report.py): the Markdown report with the timeline of events;
- the pytest plugin (pytest_plugin.py, entry point ``pytest11``): fixtures ``scenario`` and
  ``scenario_factory``, marker ``scenario_slow``.
"""

from simulations.scenario.config import ScenarioConfig
from simulations.scenario.harness import Event, Look, PeerSpec, Scenario, ScenarioError

__all__ = ["Event", "Look", "PeerSpec", "Scenario", "ScenarioConfig", "ScenarioError"]
