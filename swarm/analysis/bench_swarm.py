"""`swarm bench swarm`: headless swarms of several sizes; real-time factor, solve times, CPU and memory."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from swarm.core.scenario import circle_swap, with_overrides
from swarm.services.supervisor import Supervisor, new_run_id
from swarm.shell.runtime import RunDir


def run_one(n_drones: int, duration_s: float, clock: str, root: Path) -> dict:
    scenario = with_overrides(circle_swap(n_drones), clock=clock, duration_s=duration_s)
    run_id = new_run_id()
    sup = Supervisor(scenario, RunDir(root / run_id), run_id, duration_s=duration_s)
    usage = {}
    try:
        sup.start()
        sup.watch()
        usage = sup.process_usage()
    finally:
        sup.shutdown()
    s = sup.write_summary()
    agents = [u for name, u in usage.items() if name.startswith("agent")]
    ticks = max(1, round(s["sim_time_s"] * scenario.world.control_hz))
    return {
        "drones": n_drones,
        "clock": clock,
        "sim_time_s": s["sim_time_s"],
        "wall_time_s": s["wall_time_s"],
        "real_time_factor": s["real_time_factor"],
        "solve_ms": {"p50": s["solve_ms"]["p50"], "p99": s["solve_ms"]["p99"]},
        "deadline_misses": s["deadline_misses"],
        "deadline_miss_rate": round(s["deadline_misses"] / (ticks * n_drones), 5) if s["deadline_misses"] is not None else None,
        "collisions": s["collisions"],
        "min_separation_m": s["min_separation_m"],
        "cpu_s": {
            "world": round(usage.get("world", {}).get("cpu_s", float("nan")), 3),
            "recorder": round(usage.get("recorder", {}).get("cpu_s", float("nan")), 3),
            "agents_mean": round(float(np.mean([a["cpu_s"] for a in agents])), 3) if agents else None,
        },
        "rss_mb": {
            "world": round(usage.get("world", {}).get("rss_mb", float("nan")), 1),
            "agents_max": round(max(a["rss_mb"] for a in agents), 1) if agents else None,
        },
    }


def run(counts: list[int], duration_s: float, clock: str = "lockstep", progress=None) -> dict:
    results = []
    with tempfile.TemporaryDirectory(prefix="swarm-bench-") as tmp:
        for n in counts:
            if progress:
                progress(f"{n} drones, {duration_s:g} s simulated, {clock}")
            results.append(run_one(n, duration_s, clock, Path(tmp)))
    return {"results": results}
