"""Fixtures shared by every test folder (the importable helpers are in tests/helpers.py)."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from swarm.core.scenario import load_scenario, with_overrides
from tests.helpers import scenario_file, write_scenario


@pytest.fixture
def scenario_variant(tmp_path):
    """Factory: tests/scenarios/<name>.toml with `with_overrides(...)` applied, written to tmp_path; returns
    the new file's path, e.g. scenario_variant("swap4-faults", clock="realtime", faults=[...])."""
    numbers = itertools.count()

    def make(base: str, /, **overrides) -> Path:  # (overrides may hold a new name=)
        scenario = with_overrides(load_scenario(scenario_file(base)), **overrides)
        return write_scenario(tmp_path / f"{base}-variant-{next(numbers)}.toml", scenario)

    return make
