"""The engine of the studies: a case (one setting of a study, as scenario overrides), flown headless
through the real system (world, planner, recorder and one agent process per drone, started by
`swarm.services.supervisor.Supervisor` as `swarm up` does), and judged by the per-run metrics below.

Cases run through swarm.analysis.executor (a dask cluster, local by default; `--jobs`, default half the
cores): each run is itself 3 + N processes, and parallel runs share the CPU, which inflates solve times —
the horizon study, which measures them, is best run with `--jobs 1`. A run that takes longer than
case_timeout_s on the wall clock counts as hung. Each run's directory (`runs/<label>/` of the study)
can be opened with `swarm report` or `swarm view`.

Derived metrics (per run; several drones: mean over drones unless said otherwise):
- state_error_m_s: Σ_k |p_k − p_goal| Δt_k over every world tick of the run (Δt = 1/control_hz),
  i.e. ∫ |p − p_goal| dt in m·s, from t = 0 to the end of the run;
- position_rms_m: sqrt(mean_k |p_k − p_goal|²) over the same ticks;
- overshoot_m: max over the run of (p − p_goal)·u, u the unit vector from start to goal, floored at 0
  (how far past the goal the drone went along its direction of travel); max over drones;
- final_error_m: |p − p_goal| at the last tick; max over drones;
- tracking_rms_m: from summary.json, RMS distance to the reference point the MPC tracked (both as used by
  each tick's plan); max over drones.
"""

from __future__ import annotations

import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from swarm.analysis.executor import Job
from swarm.core.scenario import Scenario, load_scenario
from swarm.shell.runtime import RunDir, UsageError

if TYPE_CHECKING:  # swarm.analysis.report (matplotlib) is imported on use: the CLI's parser imports the sweeps
    from swarm.analysis.report import RunData

RUN_START_UP_S = 60.0  # a run's wall-clock allowance for starting its processes (on a busy machine)
DEFAULT_DURATION_S = 30.0  # the simulated duration assumed for a timeout when a scenario sets none
# the metrics of one run (run_metrics, run_case), as each study's CSV comment lines and study.md define them
DEFINITIONS = {
    "state_error_m_s": "sum over world ticks of |p - p_goal| * dt (dt = 1/control_hz), i.e. the integral of the "
                       "position error to the goal in m*s, t = 0 to the end of the run; mean over drones",
    "position_rms_m": "sqrt(mean over ticks of |p - p_goal|^2); mean over drones",
    "overshoot_m": "max over the run of (p - p_goal).u, u = unit vector start->goal, floored at 0; max over drones",
    "final_error_m": "|p - p_goal| at the last tick; max over drones",
    "tracking_rms_m": "summary.json: RMS distance between each plan's measured position and the reference "
                      "point it tracked; max over drones",
    "tracking_max_m": "summary.json: the largest of those distances; max over drones",
    "time_to_goal_s": "summary.json: first time within 0.1 m of the goal and slower than 0.1 m/s; max over drones "
                      "(empty: some drone never got there)",
    "solve_p50_ms": "summary.json: median MPC solve time over every plan of every drone (p99, max alike)",
    "wall_time_s": "summary.json: wall time from the agents' start to the summary (start-up, ticking, shutdown)",
    "ticking_wall_s": "sim_time_s / real_time_factor: wall time of the ticking alone",
    "cpu_agent_ms_per_s": "CPU time (all threads) of the median agent per simulated second while the world ticked "
                          "(ms CPU / s simulated): per tick times the control rate, so rates compare",
    "cpu_world_ms_per_s": "the same for the world process",
}

# the CSV's metric columns, in order (after the swept ones)
METRIC_COLUMNS = (
    "success", "reason", "collisions", "min_separation_m", "time_to_goal_s", "state_error_m_s", "position_rms_m",
    "overshoot_m", "final_error_m", "tracking_rms_m", "tracking_max_m", "slack_max_m", "solve_p50_ms", "solve_p99_ms",
    "solve_max_ms", "breaches", "plans", "qp_failures", "fallbacks", "deadline_misses", "sim_time_s", "wall_time_s",
    "ticking_wall_s", "real_time_factor", "cpu_agent_ms_per_s", "cpu_world_ms_per_s", "run_dir",
)


@dataclass(frozen=True)
class Case:
    """One setting of a study: the scenario, its overrides, where its run goes."""

    label: str  # file-system safe, unique within the study, e.g. "H=10"
    params: dict  # the swept values, as CSV columns
    scenario: str  # built-in name or file
    overrides: dict  # swarm.core.scenario.with_overrides keys
    run_dir: str
    until_done: bool = False  # stop when every drone has reached its goal (else: the whole duration)


def case_to_dict(case: Case) -> dict:
    """The case as JSON-ready data (what a runner process is handed)."""
    return {"label": case.label, "params": case.params, "scenario": case.scenario, "overrides": case.overrides,
            "run_dir": case.run_dir, "until_done": case.until_done}


def case_from_dict(d: dict) -> Case:
    """The case case_to_dict wrote."""
    return Case(label=d["label"], params=d["params"], scenario=d["scenario"], overrides=d["overrides"],
                run_dir=d["run_dir"], until_done=bool(d.get("until_done", False)))


# ---------------------------------------------------------------------------------------------------
# One run (in a worker process)
# ---------------------------------------------------------------------------------------------------


def run_case(case: Case) -> dict:
    """Fly one setting through the real system; returns its CSV row (params + metrics)."""
    from swarm.analysis import report
    from swarm.analysis.bench_swarm import TickingProbe, cpu_ms_per_tick, sample
    from swarm.core.scenario import load_scenario, with_overrides
    from swarm.services.supervisor import Supervisor, new_run_id

    scenario = with_overrides(load_scenario(case.scenario), **case.overrides)
    run_dir = RunDir(Path(case.run_dir))
    probes: list[TickingProbe] = []

    def make_probe(sup: Supervisor) -> TickingProbe:
        probes.append(TickingProbe(sup))
        return probes[-1]

    sup = Supervisor(scenario, run_dir, new_run_id(), duration_s=scenario.world.duration_s, status_table=make_probe,
                     until_done=case.until_done)
    started_s = time.monotonic()
    per_tick: dict = {}
    try:
        sup.start()
        sup.watch()
        per_tick, _ticks = cpu_ms_per_tick(probes[0].start if probes else None, sample(sup, children_first=False))
    except RuntimeError as err:  # start-up failed: the summary still says why
        sup.failure_reason = str(err)
        sup.finish("start-up failed")
    finally:
        sup.shutdown()
    sup.write_summary()
    row = {**case.params, **run_metrics(report.load_run(run_dir.path))}
    hz = scenario.world.control_hz
    for name, key in (("agent_p50", "cpu_agent_ms_per_s"), ("world", "cpu_world_ms_per_s")):
        row[key] = None if per_tick.get(name) is None else round(per_tick[name] * hz, 2)
    row["case_wall_s"] = round(time.monotonic() - started_s, 2)
    return row


def _max_over(values) -> float | None:
    kept = [v for v in values if v is not None]
    return max(kept) if kept else None


def goal_errors(run: RunData) -> dict[int, dict]:
    """Per drone: state error integral [m*s], RMS error [m], overshoot [m] and final error [m] to the goal."""
    out = {}
    for drone_id, track in run.tracks.items():
        goal = run.goal_m(drone_id)
        if goal is None or len(track.time_s) < 2:
            continue
        error_m = np.linalg.norm(track.position_m - goal, axis=1)
        direction = goal - track.position_m[0]
        unit = direction / np.linalg.norm(direction) if np.linalg.norm(direction) > 1e-9 else np.zeros(3)
        out[drone_id] = {
            "state_error_m_s": float(np.sum(error_m[:-1] * np.diff(track.time_s))),
            "position_rms_m": float(np.sqrt(np.mean(error_m**2))),
            "overshoot_m": max(0.0, float(np.max((track.position_m - goal) @ unit))),
            "final_error_m": float(error_m[-1]),
        }
    return out


def run_metrics(run: RunData) -> dict:
    """The study's metric columns of one finished run (definitions in DEFINITIONS)."""
    s = run.summary
    errors = goal_errors(run)
    solve = s.get("solve_ms") or {}
    times = (s.get("time_to_goal_s") or {}).values()
    rtf = s.get("real_time_factor")

    def mean_of(key: str) -> float | None:
        return float(np.mean([e[key] for e in errors.values()])) if errors else None

    return {
        "success": s.get("success"),
        "reason": s.get("reason"),
        "collisions": s.get("collisions"),
        "min_separation_m": s.get("min_separation_m"),
        "time_to_goal_s": None if not times or None in times else max(times),
        "state_error_m_s": mean_of("state_error_m_s"),
        "position_rms_m": mean_of("position_rms_m"),
        "overshoot_m": _max_over(e["overshoot_m"] for e in errors.values()),
        "final_error_m": _max_over(e["final_error_m"] for e in errors.values()),
        "tracking_rms_m": _max_over(t.get("rms") for t in (s.get("tracking_error_m") or {}).values()),
        "tracking_max_m": _max_over(t.get("max") for t in (s.get("tracking_error_m") or {}).values()),
        "slack_max_m": _max_over((s.get("slack_max_m") or {}).values()),
        "solve_p50_ms": solve.get("p50"),
        "solve_p99_ms": solve.get("p99"),
        "solve_max_ms": solve.get("max"),
        "plans": s.get("plans"),
        "qp_failures": s.get("qp_failures"),
        "breaches": (s.get("separation_breaches") or {}).get("pair_ticks"),
        "fallbacks": s.get("fallbacks"),
        "deadline_misses": s.get("deadline_misses"),
        "sim_time_s": s.get("sim_time_s"),
        "wall_time_s": s.get("wall_time_s"),
        "ticking_wall_s": round(s["sim_time_s"] / rtf, 3) if rtf and s.get("sim_time_s") else None,
        "real_time_factor": rtf,
        "run_dir": str(run.path),
    }


# ---------------------------------------------------------------------------------------------------
# Running the cases
# ---------------------------------------------------------------------------------------------------


def default_jobs() -> int:
    """Half the cores (each run is itself several processes), at least one."""
    return max(1, (os.cpu_count() or 2) // 2)


def _one_line(row: dict) -> str:
    """What the progress log says about a finished case."""
    from swarm.analysis.report import fmt

    ok = "success" if row.get("success") else f"failed ({row.get('reason')})"
    parts = [ok, f"solve p50 {fmt(row.get('solve_p50_ms'), 2)} ms"]
    if row.get("min_separation_m") is not None:
        parts.append(f"min separation {row['min_separation_m']:.3f} m")
    if row.get("state_error_m_s") is not None:
        parts.append(f"state error {row['state_error_m_s']:.3f} m·s")
    return ", ".join(parts)


def case_timeout_s(scenario: Scenario) -> float:
    """How long one run may take on the wall clock before it counts as hung: its simulated duration
    at a tenth of real time, plus start-up."""
    return RUN_START_UP_S + 10.0 * (scenario.world.duration_s or DEFAULT_DURATION_S)


def run_cases(cases: list[Case], executor, console, timeout_s: float | None = None) -> tuple[dict[str, dict], dict[str, str]]:
    """Every case through the executor (swarm.analysis.executor) with a progress bar; ({label: row},
    {label: why it has no row}). A run that timed out or crashed is a row that failed, with its reason.
    timeout_s: per run (default case_timeout_s of its scenario)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from swarm.core.scenario import with_overrides

    rows, errors = {}, {}
    jobs = []
    for case in cases:
        limit = timeout_s or case_timeout_s(with_overrides(load_scenario(case.scenario), **case.overrides))
        jobs.append(Job(case.label, case.run_dir, case_to_dict(case), limit))
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=False) as progress:
        task = progress.add_task(f"{len(cases)} runs on {executor.description}", total=len(cases))
        try:
            for job, row in executor.run(jobs):
                rows[job.label] = row
                if row.get("ran") is False:
                    errors[job.label] = row["reason"]
                    progress.console.print(f"  {job.label}: [red]could not run[/] ({row['reason']})", highlight=False)
                else:
                    progress.console.print(f"  {job.label}: {_one_line(row)}", highlight=False)
                progress.advance(task)
        except KeyboardInterrupt:
            progress.console.print("[yellow]interrupted: stopping the runs[/]")
            executor.cancel()
            raise
    return rows, errors



def source_version() -> str:
    """`<commit>[+changes]` of the source tree this package runs from, or "unknown" outside git."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return commit + ("+uncommitted changes" if dirty else "")


def out_dir_for(args) -> Path:
    """A study's output directory: --out, else studies/<kind>-<time>; a usage error when it is a file or
    already holds a study's runs."""
    default = Path("studies") / f"{args.kind}-{time.strftime('%Y%m%d-%H%M%S')}"
    out = Path(args.out) if getattr(args, "out", None) else default
    out = out.resolve()
    if out.exists() and not out.is_dir():
        raise UsageError(f"swarm study: --out {out} exists and is not a directory")
    if (out / "runs").is_dir() and any((out / "runs").iterdir()):
        raise UsageError(f"swarm study: --out {out} already holds study runs (choose another directory)")
    return out
