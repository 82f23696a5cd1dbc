"""Fixtures of the system tests: real `swarm` processes, real zenoh on loopback, real PyBullet
(the processes themselves are in tests/system/processes.py, the shared helpers in tests/helpers.py)."""

from __future__ import annotations

import pytest

from tests.system.processes import SwarmProcess, kill_run_processes


@pytest.fixture
def swarm_run(tmp_path):
    """Start `swarm up ...` (quiet, in tmp_path); returns a factory; every process is killed afterwards."""
    started: list[SwarmProcess] = []

    def start(*args: str) -> SwarmProcess:
        proc = SwarmProcess(["up", "--quiet", *args], tmp_path)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        proc.kill()
        kill_run_processes(tmp_path)
