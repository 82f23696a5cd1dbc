"""Fixtures shared by every test folder (the importable helpers are in tests/helpers.py)."""

from __future__ import annotations

import itertools
import multiprocessing.process
import os
import subprocess
from pathlib import Path

import pytest

from swarm.core.scenario import load_scenario, with_overrides
from swarm.shell.cache import CACHE_DIR_ENV
from tests.helpers import scenario_file, write_scenario

SYSTEM_TESTS = Path(__file__).resolve().parent / "system"


def pytest_collection_modifyitems(config, items):
    """Every test under tests/system is `slow` (they start `swarm` processes); a test elsewhere that starts a
    process carries the mark in its own file, and `_fast_tests_start_no_process` fails one that does not."""
    for item in items:
        if SYSTEM_TESTS in Path(item.path).resolve().parents:
            item.add_marker(pytest.mark.slow)


@pytest.fixture(autouse=True)
def _fast_tests_start_no_process(request, monkeypatch):
    """A test not marked `slow` that starts a process (a subprocess, a fork, a multiprocessing child) fails,
    naming what it started: `pytest -m "not slow"` is the part that runs in this process alone."""
    if request.node.get_closest_marker("slow") is not None:
        yield
        return
    started: list[str] = []
    popen_init = subprocess.Popen.__init__

    def recording(what: str, real):
        def start(*args, **kwargs):
            started.append(what)
            return real(*args, **kwargs)
        return start

    def recording_popen(self, args, *more, **kwargs):
        started.append(f"subprocess {args!r}")
        popen_init(self, args, *more, **kwargs)

    monkeypatch.setattr(subprocess.Popen, "__init__", recording_popen)
    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start",
                        recording("multiprocessing", multiprocessing.process.BaseProcess.start))
    for name in ("fork", "forkpty", "posix_spawn", "posix_spawnp"):
        if hasattr(os, name):
            monkeypatch.setattr(os, name, recording(f"os.{name}", getattr(os, name)))
    yield
    if started:
        pytest.fail(f"{request.node.nodeid} started a process ({'; '.join(started)}) but is not marked slow",
                    pytrace=False)


@pytest.fixture(scope="session", autouse=True)
def _own_cache_dir(tmp_path_factory):
    """What the processes of the tests cache (terminal sets) goes to the tests' own folder, not ~/.cache."""
    os.environ[CACHE_DIR_ENV] = str(tmp_path_factory.mktemp("swarm-cache"))


@pytest.fixture
def scenario_variant(tmp_path):
    """Factory: tests/scenarios/<name>.toml with `with_overrides(...)` applied, written to tmp_path; returns
    the new file's path, e.g. scenario_variant("swap4-faults", clock="realtime", faults=[...])."""
    numbers = itertools.count()

    def make(base: str, /, **overrides) -> Path:  # (overrides may hold a new name=)
        scenario = with_overrides(load_scenario(scenario_file(base)), **overrides)
        return write_scenario(tmp_path / f"{base}-variant-{next(numbers)}.toml", scenario)

    return make
