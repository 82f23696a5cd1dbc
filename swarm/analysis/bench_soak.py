"""`swarm bench soak`: a long run with drones joining, leaving, crashing and rejoining; memory over time.

A swarm of `drones` flies its circle swap and then hovers; every `join_every_s` one more agent joins
on a reused id and, half a period later, leaves: gracefully (TERM) two times in three, else it
crashes (KILL) and the next period's agent takes the held drone back (a rejoin). The RSS of the
world, the recorder and the supervisor (this process) is sampled every second; after the warm-up
the drift (last minus first sample), the slope in MB per hour and in MB per join are reported.
"""

from __future__ import annotations

import os
import signal
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm.core.scenario import circle_swap, with_overrides
from swarm.services.processes import spawn
from swarm.services.supervisor import Supervisor, agent_command, new_run_id
from swarm.shell.runtime import RunDir

SOAK_PROCESSES = ("world", "recorder", "supervisor")
SAMPLE_EVERY_S = 1.0
CHURN_ID_OFFSET = 100  # the churning drone's id: clear of the swarm's own
CHURN_START_M = (-0.5, 0.0, 1.8)  # above the circle's crossing height
CHURN_GOAL_M = (0.5, 0.0, 1.8)


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


@dataclass
class Churn:
    """What the soak's churn did: joins, leaves, kills, rejoins, failed starts and a timeline of events."""

    joins: int = 0
    leaves: int = 0
    kills: int = 0
    rejoins: int = 0
    failed_starts: int = 0
    events: list[tuple[float, str]] = field(default_factory=list)  # (wall s since start, what)


def _churn(sup: Supervisor, run_dir: RunDir, n_drones: int, every_s: float, stop: threading.Event,
           t0: float, churn: Churn) -> None:
    drone_id = n_drones + CHURN_ID_OFFSET
    held = False  # the last agent crashed: its drone waits for the next one
    cycle = 0
    while not stop.wait(every_s / 2.0 if cycle else every_s):
        name = f"agent-{drone_id}"
        cmd = agent_command(sup.endpoint, sup.run_id, drone_id, CHURN_START_M, CHURN_GOAL_M, run_dir.path)
        proc = spawn(name, cmd, run_dir.log_file(name))
        churn.joins += 1
        churn.rejoins += held
        churn.events.append((time.monotonic() - t0, "rejoin" if held else "join"))
        if stop.wait(every_s / 2.0):
            proc.terminate()
            proc.wait(timeout=30)
            break
        if proc.poll() is not None:
            churn.failed_starts += 1
            held = False
        elif cycle % 3 == 2:
            proc.send_signal(signal.SIGKILL)
            churn.kills += 1
            held = True
            churn.events.append((time.monotonic() - t0, "kill"))
        else:
            proc.terminate()
            churn.leaves += 1
            held = False
            churn.events.append((time.monotonic() - t0, "leave"))
        proc.wait(timeout=30)
        cycle += 1


def _pids(sup: Supervisor) -> dict[str, int]:
    pids = {child.name: child.popen.pid for child in sup.children if child.name in SOAK_PROCESSES}
    pids["supervisor"] = os.getpid()
    return pids


def _fit(times_s: np.ndarray, values: np.ndarray) -> float | None:
    ok = np.isfinite(values)
    if ok.sum() < 3 or np.ptp(times_s[ok]) <= 0:
        return None
    return float(np.polyfit(times_s[ok], values[ok], 1)[0])


def run(n_drones: int, duration_s: float, join_every_s: float, clock: str = "realtime", warm_up_s: float | None = None,
        progress=None) -> dict:
    warm_up_s = min(120.0, 0.2 * duration_s) if warm_up_s is None else warm_up_s
    scenario = with_overrides(circle_swap(n_drones), clock=clock, duration_s=duration_s)
    with tempfile.TemporaryDirectory(prefix="swarm-soak-") as tmp:
        run_id = new_run_id()
        run_dir = RunDir(Path(tmp) / run_id)
        sup = Supervisor(scenario, run_dir, run_id, duration_s=duration_s)
        stop = threading.Event()
        churn = Churn()
        samples: list[tuple[float, dict[str, float | None]]] = []
        threads: list[threading.Thread] = []
        try:
            sup.start()
            t0 = time.monotonic()
            pids = _pids(sup)

            def sample() -> None:
                while not stop.wait(SAMPLE_EVERY_S):
                    pids.update(_pids(sup))  # a restarted process is followed
                    samples.append((time.monotonic() - t0, {name: rss_mb(pid) for name, pid in pids.items()}))

            threads += [threading.Thread(target=sample, name="soak-sample", daemon=True),
                        threading.Thread(target=_churn, args=(sup, run_dir, n_drones, join_every_s, stop, t0, churn),
                                         name="soak-churn", daemon=True)]
            for t in threads:
                t.start()
            if progress:
                progress(f"{n_drones} drones for {duration_s:g} s, a join every {join_every_s:g} s ({clock})")
            sup.watch()
        finally:
            stop.set()
            for t in threads:  # the churn's last agent is stopped before the run directory goes
                t.join(timeout=35.0)
            sup.shutdown()
        summary = sup.write_summary()
        recording_bytes = sum(p.stat().st_size for p in run_dir.recording_parts() if p.exists())
    times = np.array([t for t, _ in samples], float)
    joins_at = np.array([t for t, what in churn.events if what in ("join", "rejoin")], float)
    rss: dict[str, dict] = {}
    for name in SOAK_PROCESSES:
        values = np.array([np.nan if s.get(name) is None else s[name] for _, s in samples], float)
        after = times >= warm_up_s
        kept = values[after]
        drift = float(kept[np.isfinite(kept)][-1] - kept[np.isfinite(kept)][0]) if np.isfinite(kept).sum() >= 2 else None
        per_s = _fit(times[after], kept)
        joins_seen = np.searchsorted(joins_at, times[after])
        per_join = _fit(joins_seen.astype(float), kept) if len(joins_at) else None
        rss[name] = {
            "start_mb": None if not np.isfinite(values).any() else round(float(values[np.isfinite(values)][0]), 1),
            "end_mb": None if not np.isfinite(values).any() else round(float(values[np.isfinite(values)][-1]), 1),
            "drift_after_warm_up_mb": None if drift is None else round(drift, 2),
            "mb_per_hour": None if per_s is None else round(per_s * 3600.0, 2),
            "mb_per_join": None if per_join is None else round(per_join, 3),
        }
    return {
        "drones": n_drones, "duration_s": duration_s, "join_every_s": join_every_s, "clock": clock,
        "warm_up_s": warm_up_s,
        "churn": {"joins": churn.joins, "leaves": churn.leaves, "kills": churn.kills, "rejoins": churn.rejoins,
                  "failed_starts": churn.failed_starts},
        "rss": rss,
        "summary": {k: summary.get(k) for k in ("success", "reason", "collisions", "min_separation_m", "sim_time_s",
                                                 "real_time_factor", "restarts", "deadline_misses")},
        "recording_bytes": recording_bytes,
        "samples": [[round(t, 2)] + [None if s.get(n) is None else round(s[n], 1) for n in SOAK_PROCESSES]
                    for t, s in samples],
        "sample_columns": ["t_s", *SOAK_PROCESSES],
    }


def plot(result: dict, path: Path) -> Path:
    """RSS of each process over the run; the warm-up shaded."""
    from matplotlib.figure import Figure

    rows = np.array([[np.nan if v is None else v for v in row] for row in result["samples"]], float).reshape(-1, 4)
    fig = Figure(figsize=(8.0, 4.0), dpi=110, layout="constrained")
    ax = fig.subplots()
    for col, name in enumerate(SOAK_PROCESSES, start=1):
        ax.plot(rows[:, 0], rows[:, col], label=name)
    ax.axvspan(0, result["warm_up_s"], color="grey", alpha=0.15, label="warm-up")
    ax.set(xlabel="wall time [s]", ylabel="RSS [MB]",
           title=f"soak: {result['drones']} drones, a join every {result['join_every_s']:g} s ({result['clock']})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    path = Path(path)
    fig.savefig(path, format="png")
    return path
