"""Child processes of a run: start one in its own process group, signal it, tell whether a pid lives, say
how it exited, and read what it used from /proc."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterable
from pathlib import Path


def spawn(name: str, cmd: list[str], log_path: Path, env=None) -> subprocess.Popen:
    """Start `cmd` in a new session (its own process group), its output appended to log_path."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    out = open(log_path, "ab", buffering=0)
    try:
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, env=env)
    finally:
        out.close()


def describe_exit(code: int) -> str:
    """A child's return code in words: "exit status 1", "killed by SIGKILL"."""
    if code >= 0:
        return f"exit status {code}"
    try:
        return f"killed by {signal.Signals(-code).name}"
    except ValueError:
        return f"killed by signal {-code}"


def pid_alive(pid) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def signal_group(pid: int, sig: int) -> None:
    """Signal the process group led by pid (else the process alone); gone already is fine."""
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        try:
            os.kill(pid, sig)
        except (ProcessLookupError, PermissionError):
            pass


def process_usage(processes: Iterable[tuple[str, int]]) -> dict[str, dict]:
    """CPU seconds and peak RSS (MB) of each (name, pid) still running, read from /proc (Linux)."""
    usage = {}
    ticks_per_s = os.sysconf("SC_CLK_TCK")
    for name, pid in processes:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            status = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            continue
        hwm_kb = next((int(line.split()[1]) for line in status.splitlines() if line.startswith("VmHWM:")), 0)
        usage[name] = {"cpu_s": (int(fields[11]) + int(fields[12])) / ticks_per_s, "rss_mb": hwm_kb / 1024}
    return usage
