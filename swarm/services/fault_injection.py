"""The supervisor's side of scenario `[[faults]]`: kill / stop / resume an agent at a sim time.

The signal goes to the agent's pid as registered in procs/agent-<id>.json (a restarted or re-added
agent is found there too) and is written to kills.jsonl like `swarm kill` does, so the detection
latency of the resulting fault is measured the same way. A stop with duration_s is followed by a
resume that long (sim time) later. Drop and delay faults are the world's (world/link_faults.py).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass

from swarm.core.choices import SIGNAL_FAULTS, Role
from swarm.core.scenario import FaultSpec
from swarm.shell.runtime import RunDir, process_name

log = logging.getLogger(Role.SUPERVISOR)

SIGNALS = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "resume": signal.SIGCONT}


@dataclass(frozen=True)
class SignalFault:
    """One signal the supervisor sends an agent at a sim time: kill, stop or resume (a scenario's fault)."""

    at_s: float
    kind: str  # kill | stop | resume
    drone_id: int


def signal_schedule(faults: tuple[FaultSpec, ...]) -> list[SignalFault]:
    """The signals to send, in sim-time order (a stop with a duration brings its own resume)."""
    due = []
    for fault in faults:
        if fault.kind not in SIGNAL_FAULTS:
            continue
        due.append(SignalFault(fault.at_s, fault.kind, fault.drone_id))
        if fault.kind == "stop" and fault.duration_s is not None:
            due.append(SignalFault(fault.at_s + fault.duration_s, "resume", fault.drone_id))
    return sorted(due, key=lambda f: f.at_s)


class SignalInjector:
    """Sends each scheduled signal once the run's sim time reaches it; `sent` lists what happened."""

    def __init__(self, faults: tuple[FaultSpec, ...], run_dir: RunDir):
        self.pending = signal_schedule(faults)
        self.run_dir = run_dir
        self.sent: list[dict] = []
        self._lock = threading.Lock()

    def on_sim_time(self, sim_time_s: float) -> list[dict]:
        """Fire every signal due by sim_time_s; returns their records (also kept in `sent`)."""
        with self._lock:
            due = [f for f in self.pending if f.at_s <= sim_time_s + 1e-9]
            if not due:
                return []
            self.pending = self.pending[len(due):]
            records = [self._fire(f, sim_time_s) for f in due]
            self.sent.extend(records)
        return records

    def _fire(self, fault: SignalFault, sim_time_s: float) -> dict:
        record = {"t": round(sim_time_s, 4), "at_s": fault.at_s, "kind": fault.kind, "id": fault.drone_id,
                  "signal": SIGNALS[fault.kind].name}
        pid = self._agent_pid(fault.drone_id)
        if pid is None:
            log.warning("fault %s of drone %d at %.2f s: no agent registered", fault.kind, fault.drone_id, fault.at_s)
            return {**record, "pid": None, "sent": False}
        sent_unix_s = time.time()  # before the signal: detection latency is measured from here
        try:
            os.kill(pid, SIGNALS[fault.kind])
        except ProcessLookupError:
            log.warning("fault %s of drone %d: agent pid %d is gone", fault.kind, fault.drone_id, pid)
            return {**record, "pid": pid, "sent": False}
        self.run_dir.record_signal(fault.drone_id, SIGNALS[fault.kind].name[3:], pid, sent_unix_s, source="scenario")
        log.info("fault %s: SIG%s to agent %d (pid %d) at sim %.3f s", fault.kind, SIGNALS[fault.kind].name[3:],
                 fault.drone_id, pid, sim_time_s)
        return {**record, "pid": pid, "sent": True}

    def _agent_pid(self, drone_id: int) -> int | None:
        try:
            info = json.loads((self.run_dir.procs / f"{process_name('agent', drone_id)}.json").read_text())
        except (OSError, ValueError):
            return None
        pid = info.get("pid")
        return pid if isinstance(pid, int) and pid > 0 else None
