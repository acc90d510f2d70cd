"""Shared fixtures: where the real photo sets are, and skipping cleanly when they are not."""

from __future__ import annotations

import os

# One BLAS thread per process (see peer/__init__.py); set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from importlib.metadata import entry_points  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

# The scenario fixtures come from the plug-in's pytest11 entry point once the package is installed
# from this tree; an install made before the plug-in existed lacks that entry point: load it here.
if not any(ep.value == "simulations.scenario.pytest_plugin" for ep in entry_points(group="pytest11")):
    pytest_plugins = ["simulations.scenario.pytest_plugin"]

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (the real photo sets with ground-truth cameras); skip when absent."""
    if not (SHARED_DATA / "herz-jesus-p25" / "cameras.json").is_file():
        pytest.skip(f"real photo sets not found at {SHARED_DATA}")
    return SHARED_DATA
