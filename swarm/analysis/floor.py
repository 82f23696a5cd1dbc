"""The floor under `swarm bench swarm`: the same drones' pilots and the world's physics in one process,
with no bus, no world process and no services (`swarm bench swarm --floor`).

Each tick every pilot gets what a lockstep agent gets: the states of this tick and the others' predicted
trajectories of the tick before (`agents.node` builds the same `Neighbours` from a states message); its
command then flies for one control period of PyBullet steps. The ratio of the swarm's real-time factor
to this one's is what one process per drone, the bus and the services cost.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.control.config import pilot_config
from agents.control.pilot import Pilot
from agents.control.planes import Neighbours
from swarm.core.choices import ControlInterface
from swarm.core.geometry import min_pairwise_distance
from swarm.core.scenario import Scenario, load_scenario
from world.aero import aero_params
from world.physics import PhysicsWorld


@dataclass
class FloorRun:
    """One in-process floor flight on one core: its sim and wall time, closest approach, final positions and solve p50."""

    sim_time_s: float
    wall_time_s: float
    min_separation_m: float
    final_positions_m: np.ndarray  # (n, 3) in the scenario's drone order
    solve_ms_p50: float
    ticks: int = 0

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def pin_to_one_core() -> None:
    """Run this process on one core only (the floor's rule: one process, one core)."""
    if hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[0]})


def fly_floor(scenario: Scenario, duration_s: float) -> FloorRun:
    """Fly `scenario`'s drones for duration_s of sim time in this process (lockstep, no faults)."""
    w = scenario.world
    config = pilot_config(scenario)
    physics = PhysicsWorld(physics_hz=w.physics_hz, bounds=w.bounds, aero=w.aero, aero_params=aero_params(w.wake_strength))
    try:
        for ob in w.obstacles:
            physics.add_obstacle(ob.kind, ob.center, ob.size)
        drones = sorted(scenario.drones, key=lambda d: d.id)
        for d in drones:
            physics.add_drone(d.id, d.start, mass_kg=d.mass_kg)
        pilots = [Pilot(d.id, d.start, d.goal, config) for d in drones]
        ids = np.array([d.id for d in drones], dtype=np.int64)
        n, stages = len(drones), config.mpc.horizon + 1
        trajectories = np.zeros((n, stages, 3))  # the plans of the tick before, as relayed
        planned = np.zeros((n, stages, 3))  # this tick's
        plan_ticks = np.full(n, -1, dtype=np.int64)
        attitude = config.interface is ControlInterface.ATTITUDE
        ticks = int(round(duration_s / w.control_dt_s))
        solve_ms = np.full(ticks * n, np.nan)  # NaN: coasted (no solve)
        min_sep = np.inf
        flown = None
        others_of = ~np.eye(n, dtype=bool)  # row i: every drone but i
        started = time.perf_counter()
        for tick in range(ticks):
            st = physics.states()
            x = st.state12
            min_sep = min(min_sep, min_pairwise_distance(st.position))
            for i, pilot in enumerate(pilots):
                others = others_of[i]
                neighbours = Neighbours.at_tick(tick, ids[others], st.position[others], st.velocity[others],
                                                plans_m=trajectories[others], plan_ticks=plan_ticks[others])
                step = pilot.step(tick, x[i], neighbours, 0, None if flown is None else flown[i])
                if not step.result.coasted:
                    solve_ms[tick * n + i] = step.result.solve_ms
                if attitude:
                    physics.set_setpoint(int(ids[i]), step.command)
                else:
                    physics.set_rpm(int(ids[i]), step.command)
                planned[i, : len(step.trajectory_m)] = step.trajectory_m
            trajectories, planned = planned, trajectories  # seen by all at the next tick, as the world relays them
            plan_ticks[:] = tick
            flown = physics.all_setpoints() if attitude else np.array([pilot.model.mixer.wrench_from_rpm(r)
                                                                        for pilot, r in zip(pilots, physics.all_rpm())])
            physics.step(w.physics_steps_per_control)
        wall = time.perf_counter() - started
        final = physics.states().position.copy()
    finally:
        physics.close()
    return FloorRun(sim_time_s=ticks * w.control_dt_s, wall_time_s=wall, min_separation_m=float(min_sep),
                    final_positions_m=final, solve_ms_p50=float(np.nanmedian(solve_ms)) if np.isfinite(solve_ms).any() else 0.0,
                    ticks=ticks)


def floor_row(run: FloorRun) -> dict:
    """What `swarm bench swarm --floor` adds to a row from this flight."""
    return {"floor_rtf": round(run.real_time_factor, 3), "floor_min_separation_m": round(run.min_separation_m, 4),
            "floor_solve_ms_p50": round(run.solve_ms_p50, 4),
            "floor_ms_per_tick": round(run.wall_time_s * 1e3 / max(run.ticks, 1), 3)}


def measure_in_own_process(scenario_toml: str, duration_s: float, timeout_s: float = 3600.0) -> dict:
    """floor_row of the scenario (TOML text) flown by `python -m swarm.analysis.floor` pinned to one core:
    a process of its own, so the pinning and its PyBullet client go with it. The row comes back in a file,
    as a study's runner hands back its row (swarm.analysis.runner)."""
    with tempfile.TemporaryDirectory(prefix="swarm-floor-") as tmp:
        scenario_path, row_path = Path(tmp) / "scenario.toml", Path(tmp) / "row.json"
        scenario_path.write_text(scenario_toml)
        done = subprocess.run([sys.executable, "-m", "swarm.analysis.floor", str(scenario_path), str(row_path),
                               "--duration", repr(duration_s)],
                              capture_output=True, text=True, timeout=timeout_s, check=False, stdin=subprocess.DEVNULL)
        if done.returncode != 0 or not row_path.is_file():
            raise RuntimeError(f"the floor flight failed ({done.returncode}): {done.stderr.strip()[-500:]}")
        return json.loads(row_path.read_text())


def main(argv: list[str] | None = None) -> int:
    """Fly SCENARIO (TOML) for --duration s on one core; write its floor_row to ROW (JSON)."""
    parser = argparse.ArgumentParser(prog="python -m swarm.analysis.floor")
    parser.add_argument("scenario", type=Path)
    parser.add_argument("row", type=Path)
    parser.add_argument("--duration", type=float, required=True)
    args = parser.parse_args(argv)
    scenario = load_scenario(str(args.scenario))
    pin_to_one_core()
    args.row.write_text(json.dumps(floor_row(fly_floor(scenario, args.duration))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
