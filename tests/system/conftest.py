"""Helpers for tests of the whole system: real `swarm` processes, real zenoh on loopback, real PyBullet."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


def swarm_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarm.cli", *args]


class SwarmProcess:
    """A `swarm ...` command in its own process group, always killed at the end of the test."""

    def __init__(self, args: list[str], cwd: Path):
        self.log = cwd / f"swarm-{os.getpid()}-{time.monotonic_ns()}.out"
        self.out = open(self.log, "wb")
        self.popen = subprocess.Popen(swarm_cmd(*args), cwd=cwd, stdout=self.out, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True)

    def wait(self, timeout_s: float) -> int:
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"swarm did not finish within {timeout_s} s:\n{self.output()[-3000:]}") from None

    def output(self) -> str:
        self.out.flush()
        return self.log.read_text(errors="replace")

    def kill(self) -> None:
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.popen.wait(timeout=10)
        self.out.close()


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
        _kill_run_processes(tmp_path)


def _kill_run_processes(root: Path) -> None:
    """Belt and braces: no process of any run under root may outlive its test."""
    for info in root.glob("**/procs/*.json"):
        try:
            pid = json.loads(info.read_text())["pid"]
            os.kill(pid, signal.SIGKILL)
        except (OSError, ValueError, KeyError):
            continue


def load_summary(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())


def load_states(run_dir: Path) -> dict[int, np.ndarray]:
    """{drone id: (T, 10) rows of the state table, in tick order}."""
    data = np.load(run_dir / "states.npz")
    table = data["states"]
    return {int(i): table[table[:, 2] == i] for i in np.unique(table[:, 2])}


def wait_for(predicate, timeout_s: float, what: str, interval_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
