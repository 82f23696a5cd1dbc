"""Real `swarm` processes for the system tests: the command line, a process group that is always killed,
and a sweep for any process of a run that outlived its test."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def swarm_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarm.cli", *args]


class SwarmProcess:
    """A `swarm ...` command in its own process group, always killed at the end of the test."""

    def __init__(self, args: list[str], cwd: Path, prefix: tuple[str, ...] = ()):
        """prefix: what runs the command, e.g. ("ip", "netns", "exec", NAME) for another network namespace."""
        self.log = cwd / f"swarm-{os.getpid()}-{time.monotonic_ns()}.out"
        self.out = open(self.log, "wb")
        self.popen = subprocess.Popen([*prefix, *swarm_cmd(*args)], cwd=cwd, stdout=self.out, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True)

    def wait(self, timeout_s: float, expect: int = 0) -> int:
        """Wait for the exit and assert its status is `expect` (0, success, unless told otherwise), with the
        tail of the output (where `swarm up` prints its summary) in the message; returns the status."""
        try:
            code = self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"swarm did not finish within {timeout_s} s:\n{self.output()[-3000:]}") from None
        assert code == expect, f"swarm exited with status {code}, not {expect}:\n{self.output()[-3000:]}"
        return code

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


def kill_run_processes(root: Path) -> None:
    """Belt and braces: no process of any run under root may outlive its test."""
    for info in root.glob("**/procs/*.json"):
        try:
            pid = json.loads(info.read_text())["pid"]
            os.kill(pid, signal.SIGKILL)
        except (OSError, ValueError, KeyError):
            continue
