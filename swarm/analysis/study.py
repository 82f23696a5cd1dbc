"""`swarm study {horizon,weights,penalty,constraints,interface}`: the paper's parameter sweeps (section V)
and the comparison of the two control interfaces, each setting flown headless through the real system
(world, planner, recorder and one agent process per drone, started by `swarm.services.supervisor.Supervisor` as `swarm up` does).

Every study writes into `--out` (default `studies/<kind>-<time>`): `<kind>.csv` (comment lines
starting with `#` say what was run and define every derived column), PNG figures, `study.md` (the
table, the definitions and the figures) and `runs/<label>/` (each setting's full run directory; open
one with `swarm report` or `swarm view`). Settings run in a process pool (`--jobs`, default half the
cores): each run is itself 3 + N processes, and parallel runs share the CPU, which inflates solve
times — the horizon study, which measures them, is best run with `--jobs 1`.

The paper's sweeps (the first four) fly the paper's controller, motor speeds at 48 Hz:
- horizon (Table I, Fig. 8): H = 1, 5, 10, 20, 50 on `hover`;
- weights (Figs. 6-7): q_position = 15, 50, 150, 500 at r_input = 10, and r_input = 1, 10, 100, 1000 at
  q_position = 150, on `hover`;
- penalty (Fig. 11): slack_weight = 1e1 … 1e6 on `crossing-soft`;
- constraints (Fig. 10): hard, soft and none on the head-on crossing;
- interface: motor commands at 48 Hz against attitude setpoints at 48, 24 and 12 Hz, each on `swap4`
  in realtime with 0, 20 and 50 ms of delay on the states and plans every agent hears (and the
  quick version 0 and 50 ms); CPU per tick is measured as `swarm bench swarm` does.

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

import csv
import math
import os
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm.analysis import report
from swarm.analysis.executor import Job, check_cluster, open_executor
from swarm.core.choices import Clock, ConstraintMode, ControlInterface, FaultKind, FaultLink, MpcController
from swarm.core.scenario import Scenario, load_scenario
from swarm.core.vehicle import CF2X
from swarm.services.metrics import GOAL_TOLERANCE_M
from swarm.shell.runtime import RunDir, UsageError

# ---------------------------------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------------------------------

HORIZONS = (1, 5, 10, 20, 50)
HORIZONS_QUICK = (1, 5, 20)
PAPER_TABLE_I = {1: (9.31, 123.9), 5: (13.8, 114.2), 10: (20.8, 88.1), 20: (31.1, 64.6), 50: (67.2, 52.3)}
Q_POSITIONS = (15.0, 50.0, 150.0, 500.0)
R_INPUTS = (1.0, 10.0, 100.0, 1000.0)
Q_POSITIONS_QUICK = (15.0, 500.0)
R_INPUTS_QUICK = (1.0, 1000.0)
Q_FIXED, R_FIXED = 150.0, 10.0
SLACK_WEIGHTS = (1e1, 1e2, 1e3, 1e4, 1e5, 1e6)
SLACK_WEIGHTS_QUICK = (1e1, 1e5)
CONSTRAINT_MODES = (ConstraintMode.HARD, ConstraintMode.SOFT, ConstraintMode.NONE)  # the sweep's order
INTERFACES = ((ControlInterface.MOTORS, 48), (ControlInterface.ATTITUDE, 48), (ControlInterface.ATTITUDE, 24),
              (ControlInterface.ATTITUDE, 12))
LINK_DELAYS_MS = (0.0, 20.0, 50.0)
LINK_DELAYS_MS_QUICK = (0.0, 50.0)
HOVER_QUICK_DURATION_S = 3.0
RUN_START_UP_S = 60.0  # a run's wall-clock allowance for starting its processes (on a busy machine)
DEFAULT_DURATION_S = 30.0  # the simulated duration assumed for a timeout when a scenario sets none
CROSSING_QUICK_DURATION_S = 6.0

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

METRIC_COLUMNS = (
    "success", "reason", "collisions", "min_separation_m", "time_to_goal_s", "state_error_m_s", "position_rms_m",
    "overshoot_m", "final_error_m", "tracking_rms_m", "tracking_max_m", "slack_max_m", "solve_p50_ms", "solve_p99_ms",
    "solve_max_ms", "breaches", "plans", "qp_failures", "fallbacks", "deadline_misses", "sim_time_s", "wall_time_s",
    "ticking_wall_s", "real_time_factor", "cpu_agent_ms_per_s", "cpu_world_ms_per_s", "run_dir",
)


@dataclass(frozen=True)
class Case:
    """One setting of a sweep: the scenario, its overrides, where its run goes."""

    label: str  # file-system safe, unique within the study, e.g. "H=10"
    params: dict  # the swept values, as CSV columns
    scenario: str  # built-in name or file
    overrides: dict  # swarm.core.scenario.with_overrides keys
    run_dir: str
    until_done: bool = False  # stop when every drone has reached its goal (else: the whole duration)


def case_to_dict(case: Case) -> dict:
    return {"label": case.label, "params": case.params, "scenario": case.scenario, "overrides": case.overrides,
            "run_dir": case.run_dir, "until_done": case.until_done}


def case_from_dict(d: dict) -> Case:
    return Case(label=d["label"], params=d["params"], scenario=d["scenario"], overrides=d["overrides"],
                run_dir=d["run_dir"], until_done=bool(d.get("until_done", False)))


@dataclass
class Study:
    """A sweep: its cases and how to present them."""

    kind: str
    scenario: str
    duration_s: float | None
    param_columns: tuple[str, ...]
    cases: list[Case] = field(default_factory=list)
    clock: Clock = Clock.LOCKSTEP
    derived_columns: tuple[str, ...] = ()  # columns DERIVED[kind] adds from each run's directory


# ---------------------------------------------------------------------------------------------------
# Building the sweeps
# ---------------------------------------------------------------------------------------------------


# The paper's sweeps fly the paper's controller: motor speeds at 48 Hz (the run default is attitude
# setpoints at 24 Hz).
PAPER_FLIGHT = {"interface": ControlInterface.MOTORS, "control_hz": 48}
# ... and every sweep but the downwash study the paper's plant: no aerodynamics (gym-pybullet-drones'
# plain PyBullet physics; the run default has ground effect, drag and wakes). The README's figures are
# flown so.
STUDY_PLANT = {"aero": False}


def _case(study: Study, out_dir: Path, label: str, params: dict, scenario: str | None = None, **overrides) -> None:
    """scenario: this case's, when not the study's."""
    flight = PAPER_FLIGHT if study.kind != "interface" else {}
    study.cases.append(Case(label, params, scenario or study.scenario,
                            {"duration_s": study.duration_s, **STUDY_PLANT, **flight, **overrides},
                            str(out_dir / "runs" / label)))


def horizon_study(out_dir: Path, quick: bool) -> Study:
    """Table I / Fig. 8: the prediction horizon on the single-drone step."""
    study = Study("horizon", "hover", HOVER_QUICK_DURATION_S if quick else None, ("horizon",))
    for horizon in HORIZONS_QUICK if quick else HORIZONS:
        _case(study, out_dir, f"H={horizon}", {"horizon": horizon}, horizon=horizon)
    return study


def weights_study(out_dir: Path, quick: bool) -> Study:
    """Figs. 6-7: q_position at fixed r_input, then r_input at fixed q_position (the shared point once)."""
    study = Study("weights", "hover", HOVER_QUICK_DURATION_S + 1.0 if quick else None,
                  ("sweep", "q_position", "r_input"))
    seen = set()
    for sweep, settings in (("q", [(q, R_FIXED) for q in (Q_POSITIONS_QUICK if quick else Q_POSITIONS)]),
                            ("r", [(Q_FIXED, r) for r in (R_INPUTS_QUICK if quick else R_INPUTS)])):
        for q, r in settings:
            label = f"q={q:g},r={r:g}"
            if label in seen:
                continue
            seen.add(label)
            _case(study, out_dir, label, {"sweep": sweep, "q_position": q, "r_input": r}, q_position=q, r_input=r)
    return study


def penalty_study(out_dir: Path, quick: bool) -> Study:
    """Fig. 11: the slack weight of the soft collision constraints on the head-on crossing."""
    study = Study("penalty", "crossing-soft", CROSSING_QUICK_DURATION_S if quick else None, ("slack_weight",))
    for weight in SLACK_WEIGHTS_QUICK if quick else SLACK_WEIGHTS:
        _case(study, out_dir, f"w={weight:.0e}", {"slack_weight": weight}, slack_weight=weight, constraints="soft")
    return study


def constraints_study(out_dir: Path, quick: bool) -> Study:
    """Fig. 10: hard vs soft vs no collision constraints on the head-on crossing."""
    study = Study("constraints", "crossing-soft", CROSSING_QUICK_DURATION_S if quick else None, ("constraints",))
    for mode in CONSTRAINT_MODES:
        _case(study, out_dir, mode, {"constraints": mode}, constraints=mode)
    return study


def interface_study(out_dir: Path, quick: bool) -> Study:
    """Motor commands vs attitude setpoints at several rates, realtime, under link delay."""
    study = Study("interface", "swap4", None, ("interface", "control_hz", "delay_ms"), clock=Clock.REALTIME)
    for interface, control_hz in INTERFACES:
        for delay_ms in LINK_DELAYS_MS_QUICK if quick else LINK_DELAYS_MS:
            faults = [{"at_s": 0.0, "kind": FaultKind.DELAY, "key": link, "delay_ms": delay_ms}
                      for link in (FaultLink.STATES, FaultLink.PLANS)] if delay_ms else []
            _case(study, out_dir, f"{interface}@{control_hz},{delay_ms:g}ms",
                  {"interface": str(interface), "control_hz": control_hz, "delay_ms": delay_ms},
                  interface=interface, control_hz=control_hz, clock=Clock.REALTIME, faults=faults)
    return study


@dataclass(frozen=True)
class ControllerSetting:
    """One controller of the Fig. 9 comparison, as scenario keys."""

    name: str
    controller: MpcController
    observer: bool = True  # the output MPC's disturbance observer (the regular MPC has none)
    terminal_set: bool = False
    horizon: int | None = None  # None: the scenario's
    interface: ControlInterface = ControlInterface.MOTORS  # the paper's: motor speeds at 48 Hz
    control_hz: int = 48


# Fig. 9: the controllers, as designed and with the drone 20 % heavier than their model. The regular MPC
# with its terminal set needs a horizon that reaches the set from the start (scenario `regular`).
CONTROLLERS = (ControllerSetting("output", MpcController.OUTPUT),
               ControllerSetting("output, no observer", MpcController.OUTPUT, observer=False),
               ControllerSetting("regular", MpcController.REGULAR),
               ControllerSetting("regular+terminal set", MpcController.REGULAR, terminal_set=True, horizon=40),
               # the output MPC as `swarm up` flies it: setpoints to each drone's attitude loop
               ControllerSetting("output, attitude@24", MpcController.OUTPUT, interface=ControlInterface.ATTITUDE,
                                 control_hz=24))
MASS_ERRORS = (0.0, 0.2)
# the paper's step, and a long path (where the output MPC's reference and the regular MPC's fixed target
# differ most); --quick flies the step only
CONTROLLER_SCENARIOS = ("hover", "track")


def controllers_study(out_dir: Path, quick: bool) -> Study:
    """Fig. 9: the output MPC with and without its disturbance observer vs the regular MPC without and
    with its terminal set, on the single-drone step and a long path; each as modelled and with a 20 %
    mass error."""
    study = Study("controllers", "hover", HOVER_QUICK_DURATION_S + 1.0 if quick else None,
                  ("scenario", "controller", "mass_error"))
    for scenario_name in CONTROLLER_SCENARIOS[:1] if quick else CONTROLLER_SCENARIOS:
        spec = load_scenario(scenario_name).drones[0]
        for setting in CONTROLLERS:
            for mass_error in MASS_ERRORS:
                drone = {"id": spec.id, "start": list(spec.start), "goal": list(spec.goal),
                         "mass_kg": round(CF2X.mass_kg * (1.0 + mass_error), 6)}
                name = setting.name.replace("+", "-").replace(", ", "-").replace(" ", "-")
                _case(study, out_dir, f"{scenario_name},{name},mass{round(100 * mass_error):+d}pct",
                      {"scenario": scenario_name, "controller": setting.name, "mass_error": mass_error},
                      scenario=scenario_name, controller=setting.controller, observer=setting.observer,
                      terminal_set=setting.terminal_set, drones=[drone], interface=setting.interface,
                      control_hz=setting.control_hz,
                      **({"horizon": setting.horizon} if setting.horizon else {}))
    return study


# Issue 17's experiment: one drone hovers, another passes below it at 0.5 m/s; how far does the lower
# one dip? With aero off (no wake at all) as the floor. Attitude setpoints at 24 Hz, as `swarm up` flies.
DOWNWASH_DEPTHS_M = (0.25, 0.4)
DOWNWASH_HOVER_M = (0.0, 0.0, 1.5)
DOWNWASH_PASS_SPEED_MPS = 0.5
DOWNWASH_PASS_HALF_LENGTH_M = 1.5
DOWNWASH_NEAR_M = 0.6  # the dip is measured while the lower drone is this close (in x-y) under the other
# (the world's wake model, the agents' prediction of it, how hard the world's wakes push against the model
# the agents predict with): with it, without the prediction, no wake at all; then a world whose wakes push
# half as hard again as the agents expect (a turbulent wake matches no mean model), with and without
DOWNWASH_CASES = ((True, True, 1.0), (True, False, 1.0), (False, False, 1.0), (True, True, 1.5), (True, False, 1.5))
DOWNWASH_QUICK_CASES = DOWNWASH_CASES[:3]
# the planes a ball: stretched out of the wakes (the default with aero) they would keep the lower drone
# 0.30 m below, and the study is of the pass at the depth it names
DOWNWASH_VERTICAL_SCALE = 1.0


def downwash_study(out_dir: Path, quick: bool) -> Study:
    """A drone passing DOWNWASH_DEPTHS_M below a hovering one, with the wake model on and off."""
    study = Study("downwash", "crossing-soft", None, ("depth_m", "aero", "predict_wakes", "wake_strength"),
                  derived_columns=("dip_m", "rise_m", "lowest_z_m"))
    hx, hy, hz = DOWNWASH_HOVER_M
    duration_s = 2 * DOWNWASH_PASS_HALF_LENGTH_M / DOWNWASH_PASS_SPEED_MPS + 3.0
    for depth in DOWNWASH_DEPTHS_M[-1:] if quick else DOWNWASH_DEPTHS_M:
        for aero, predict, strength in DOWNWASH_QUICK_CASES if quick else DOWNWASH_CASES:
            drones = [{"id": 0, "start": [hx, hy, hz], "goal": [hx, hy, hz]},
                      {"id": 1, "start": [hx - DOWNWASH_PASS_HALF_LENGTH_M, hy, hz - depth],
                       "goal": [hx + DOWNWASH_PASS_HALF_LENGTH_M, hy, hz - depth]}]
            label = (f"depth={depth:g},aero={'on' if aero else 'off'}" + (",predicted" if predict else "")
                     + (f",wake x{strength:g}" if strength != 1.0 else ""))
            _case(study, out_dir, label, {"depth_m": depth, "aero": aero, "predict_wakes": predict,
                                          "wake_strength": strength},
                  drones=drones, aero=aero, predict_wakes=predict, wake_strength=strength,
                  max_speed_mps=DOWNWASH_PASS_SPEED_MPS,
                  duration_s=duration_s, interface=ControlInterface.ATTITUDE, control_hz=24,
                  vertical_scale=DOWNWASH_VERTICAL_SCALE)
    return study


def downwash_dips(rows: list[dict]) -> list[dict]:
    """Each row with the lower drone's worst dip below its flight level while it passes under the
    other (dip_m), its worst rise above it (rise_m: a wake made up for twice, or too early, lifts it)
    and its lowest height there."""
    out = []
    for row in rows:
        run = report.load_run(Path(row["run_dir"]))
        track = run.tracks.get(1)
        if track is None:
            out.append({**row, "dip_m": None, "rise_m": None, "lowest_z_m": None})
            continue
        level = DOWNWASH_HOVER_M[2] - row["depth_m"]
        near = np.linalg.norm(track.position_m[:, :2] - np.asarray(DOWNWASH_HOVER_M[:2]), axis=1) < DOWNWASH_NEAR_M
        lowest = float(track.position_m[near, 2].min()) if np.any(near) else None
        highest = float(track.position_m[near, 2].max()) if np.any(near) else None
        out.append({**row, "lowest_z_m": lowest, "dip_m": None if lowest is None else max(0.0, level - lowest),
                    "rise_m": None if highest is None else max(0.0, highest - level)})
    return out


DERIVED = {"downwash": downwash_dips}


BUILDERS = {"horizon": horizon_study, "weights": weights_study, "penalty": penalty_study,
            "constraints": constraints_study, "interface": interface_study, "controllers": controllers_study,
            "downwash": downwash_study}


# ---------------------------------------------------------------------------------------------------
# One run (in a worker process)
# ---------------------------------------------------------------------------------------------------


def run_case(case: Case) -> dict:
    """Fly one setting through the real system; returns its CSV row (params + metrics)."""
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


def goal_errors(run: report.RunData) -> dict[int, dict]:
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


def run_metrics(run: report.RunData) -> dict:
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
# Running the sweep
# ---------------------------------------------------------------------------------------------------


def default_jobs() -> int:
    """Half the cores (each run is itself several processes), at least one."""
    return max(1, (os.cpu_count() or 2) // 2)


def _one_line(row: dict) -> str:
    """What the progress log says about a finished case."""
    ok = "success" if row.get("success") else f"failed ({row.get('reason')})"
    parts = [ok, f"solve p50 {report.fmt(row.get('solve_p50_ms'), 2)} ms"]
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


# ---------------------------------------------------------------------------------------------------
# Output: CSV, markdown
# ---------------------------------------------------------------------------------------------------


def _csv_cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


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


def write_csv(study: Study, rows: list[dict], path: Path, jobs: int) -> Path:
    """One row per setting; `#` comment lines say what ran and define every derived column."""
    header = [f"# swarm study {study.kind}: scenario {study.scenario}, {study.clock}, "
              f"duration {'scenario default' if study.duration_s is None else f'{study.duration_s:g} s'}, "
              f"{jobs} run(s) in parallel on {os.cpu_count()} cores, source {source_version()}"]
    header += [f"# {name}: {text}" for name, text in DEFINITIONS.items()]
    columns = [*study.param_columns, *study.derived_columns, *METRIC_COLUMNS, "case_wall_s"]
    with path.open("w", newline="") as stream:
        stream.write("\n".join(header) + "\n")
        writer = csv.writer(stream)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_csv_cell(row.get(c)) for c in columns])
    return path


def markdown_table(columns: list[tuple[str, str, int]], rows: list[dict]) -> list[str]:
    """columns: (row key, heading, digits)."""
    lines = ["| " + " | ".join(h for _, h, _ in columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        lines.append("| " + " | ".join(report.fmt(row.get(k), d) for k, _, d in columns) + " |")
    return lines


HORIZON_COLUMNS = [("horizon", "H", 0), ("solve_p50_ms", "solve p50 [ms]", 2), ("solve_p99_ms", "solve p99 [ms]", 2),
                   ("wall_time_s", "wall [s]", 1), ("ticking_wall_s", "ticking wall [s]", 2),
                   ("state_error_m_s", "∫|p−p_goal|dt [m·s]", 3), ("position_rms_m", "RMS to goal [m]", 3),
                   ("overshoot_m", "overshoot [m]", 4), ("time_to_goal_s", "time to goal [s]", 2),
                   ("paper_time", "paper: computation time", 2), ("paper_error", "paper: state error", 1)]
WEIGHTS_COLUMNS = [("sweep", "sweep", 0), ("q_position", "q_position", 0), ("r_input", "r_input", 0),
                   ("time_to_goal_s", "time to goal [s]", 2), ("overshoot_m", "overshoot [m]", 4),
                   ("final_error_m", "final error [m]", 4), ("state_error_m_s", "∫|p−p_goal|dt [m·s]", 3),
                   ("solve_p50_ms", "solve p50 [ms]", 2)]
PENALTY_COLUMNS = [("slack_weight_text", "slack weight", 0), ("success", "success", 0), ("collisions", "collisions", 0),
                   ("min_separation_m", "min separation [m]", 3), ("slack_max_m", "max slack [m]", 3),
                   ("time_to_goal_s", "time to goal [s]", 2), ("qp_failures", "QP failures", 0),
                   ("fallbacks", "fallbacks", 0), ("solve_p50_ms", "solve p50 [ms]", 2)]
CONSTRAINTS_COLUMNS = [("constraints", "constraints", 0), ("success", "success", 0), ("collisions", "collisions", 0),
                       ("min_separation_m", "min separation [m]", 3), ("qp_failures", "QP failures", 0),
                       ("fallbacks", "fallbacks", 0), ("slack_max_m", "max slack [m]", 3),
                       ("time_to_goal_s", "time to goal [s]", 2), ("solve_p50_ms", "solve p50 [ms]", 2),
                       ("solve_p99_ms", "solve p99 [ms]", 2)]
INTERFACE_COLUMNS = [("interface", "interface", 0), ("control_hz", "rate [Hz]", 0), ("delay_ms", "link delay [ms]", 0),
                     ("success", "success", 0), ("collisions", "collisions", 0),
                     ("min_separation_m", "min separation [m]", 3), ("tracking_rms_m", "tracking RMS [m]", 4),
                     ("time_to_goal_s", "time to goal [s]", 2), ("solve_p50_ms", "solve p50 [ms]", 2),
                     ("solve_p99_ms", "solve p99 [ms]", 2), ("cpu_agent_ms_per_s", "agent CPU [ms/s]", 0),
                     ("cpu_world_ms_per_s", "world CPU [ms/s]", 0), ("deadline_misses", "deadline misses", 0)]
CONTROLLERS_COLUMNS = [("scenario", "scenario", 0), ("controller", "controller", 0), ("mass_error", "mass error", 2),
                       ("success", "success", 0), ("tracking_rms_m", "tracking RMS [m]", 3),
                       ("tracking_max_m", "tracking max [m]", 3), ("position_rms_m", "RMS to goal [m]", 3),
                       ("overshoot_m", "overshoot [m]", 3),
                       ("final_error_m", "final error [m]", 4), ("time_to_goal_s", "time to goal [s]", 2),
                       ("solve_p50_ms", "solve p50 [ms]", 2), ("solve_p99_ms", "solve p99 [ms]", 2),
                       ("qp_failures", "QP failures", 0)]
DOWNWASH_COLUMNS = [("depth_m", "below by [m]", 2), ("aero", "wake model", 0), ("predict_wakes", "predicted", 0),
                    ("wake_strength", "world's wakes [x model]", 1),
                    ("dip_m", "worst dip [m]", 4), ("rise_m", "worst rise [m]", 4),
                    ("lowest_z_m", "lowest height [m]", 3), ("success", "success", 0), ("collisions", "collisions", 0),
                    ("min_separation_m", "min separation [m]", 3), ("solve_p50_ms", "solve p50 [ms]", 2)]
TABLE_COLUMNS = {"horizon": HORIZON_COLUMNS, "weights": WEIGHTS_COLUMNS, "penalty": PENALTY_COLUMNS,
                 "constraints": CONSTRAINTS_COLUMNS, "interface": INTERFACE_COLUMNS, "controllers": CONTROLLERS_COLUMNS,
                 "downwash": DOWNWASH_COLUMNS}


def table_rows(kind: str, rows: list[dict]) -> list[dict]:
    """The rows as shown in the markdown table (the horizon study gains the paper's Table I)."""
    if kind == "penalty":
        return [{**row, "slack_weight_text": f"{row['slack_weight']:.0e}"} for row in rows]
    if kind != "horizon":
        return rows
    return [{**row, "paper_time": PAPER_TABLE_I.get(row["horizon"], (None, None))[0],
             "paper_error": PAPER_TABLE_I.get(row["horizon"], (None, None))[1]} for row in rows]


NOTES = {
    "horizon": ["Paper values: TABLE I of the paper (Regular MPC, units unstated; the time is presumably ms per "
                "step of their Python solver). Ours: the output MPC following the planner's path (trapezoidal "
                "speed profile, ≤ 0.8 m/s, 1 m/s²), OSQP, one agent process; solve times are wall-clock per "
                "plan and depend on what else the machine runs.",
                "State error here: ∫|p − p_goal| dt over the whole run in m·s (Σ_k |p_k − p_goal|·Δt, "
                "Δt = 1/48 s). Because the reference is the speed-limited path, not the goal itself, most of "
                "this integral is set by the reference profile, not by H; overshoot and final error show the "
                "controller's own share. Trajectories, and so every column but the timings, are deterministic "
                "in lockstep (the same every run)."],
    "weights": ["q_position is the position weight (q_other = 8 for the other states), r_input the input weight; "
                "overshoot is measured along the start→goal direction."],
    "penalty": ["slack_weight penalises the slack of the soft separating-plane constraints (quadratic and "
                "linear). Safety radius 0.2 m centre to centre: a min separation below it means the "
                "constraint was traded for tracking."],
    "constraints": ["hard: plane constraints without slack (infeasible QPs fall back to the shifted previous "
                    "plan or an LQR hold); soft: with slack; none: no neighbour constraints at all."],
    "downwash": ["One drone hovers at 1.5 m; another flies 3 m straight under it at 0.5 m/s, the given depth "
                 "lower (attitude setpoints at 24 Hz). worst dip: how far below its flight level the lower drone "
                 "sank while within 0.6 m (x-y) of the hovering one, worst rise: how far above it rose there. "
                 "wake model off: no aerodynamics at all (the "
                 "floor: what the controller does by itself). predicted: each agent predicts its neighbours' "
                 "wakes over its horizon from their shared plans and gives them to its MPC as a known "
                 "disturbance (`[mpc] predict_wakes`); without it, only the disturbance observer fights the wake. "
                 "world's wakes: how hard the world's wakes push against the model the agents predict with "
                 "(`[world] wake_strength`; at 1.5 the prediction misses a third of the push)."],
    "controllers": ["output: the output MPC with optimal target selection following the planner's path "
                    "(speed-limited), with its disturbance observer (and without it: `[mpc] observer = false`); "
                    "regular: the paper's fixed-target MPC straight to the goal (no path, no observer), without "
                    "and with the terminal set on the last stage (N = 40: from the start the set is out of reach "
                    "of N = 20). mass error: the drone in PyBullet is that much heavier than every controller's "
                    "model. Motors at 48 Hz, but `output, attitude@24`: the output MPC sending setpoints to the "
                    "drone's own attitude loop at 24 Hz (the default of `swarm up`). The paper's Fig. 9 compares "
                    "the tracking of its controllers: tracking error is to the reference each MPC tracked (the "
                    "path's point for the output MPC, the goal for the regular one); the RMS to the goal is over "
                    "the whole run."],
    "interface": ["motors: the paper's MPC commands motor speeds, so the attitude is closed through the bus; "
                  "attitude: the MPC sends thrust, roll, pitch and yaw-rate setpoints to each drone's own attitude "
                  "loop (240 Hz, in the world) and plans on the model of the drone with that loop. The delay is "
                  "added to the states and plans every agent hears (realtime clock: it is flown late by as much). "
                  "CPU is per simulated second, so a slower rate's saving shows."],
}


def write_markdown(study: Study, rows: list[dict], images: list[Path], out_dir: Path, errors: dict) -> str:
    """study.md: what ran, the table, the definitions, the figures; returns the table text."""
    table = "\n".join(markdown_table(TABLE_COLUMNS[study.kind], table_rows(study.kind, rows)))
    lines = [f"# swarm study {study.kind}", "", f"Scenario `{study.scenario}`, {study.clock} clock; one run per setting "
             f"(run directories under `runs/`).", "", table, "", *NOTES[study.kind], "", "## Definitions", ""]
    lines += [f"- `{name}`: {text}" for name, text in DEFINITIONS.items()]
    if errors:
        lines += ["", "## Settings that could not run", ""] + [f"- {k}: {v}" for k, v in errors.items()]
    lines += ["", "## Figures", ""] + [f"![{p.stem}]({p.relative_to(out_dir).as_posix()})\n" for p in images]
    (out_dir / "study.md").write_text("\n".join(lines) + "\n")
    return table


# ---------------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------------


def _runs(rows: list[dict]) -> list[report.RunData]:
    return [report.load_run(Path(row["run_dir"])) for row in rows]


def plot_horizon(rows: list[dict], out_dir: Path) -> list[Path]:
    """Fig. 8 and Table I: computation time and state error against H, ours next to the paper's."""
    horizons = [r["horizon"] for r in rows]
    fig = report.new_figure(15.0, 4.5)
    ax_time, ax_err, ax_over = fig.subplots(1, 3)
    ax_time.plot(horizons, [r["solve_p50_ms"] for r in rows], "o-", label="ours: solve p50 [ms]")
    ax_time.plot(horizons, [r["solve_p99_ms"] for r in rows], "s--", label="ours: solve p99 [ms]")
    paper_h = sorted(PAPER_TABLE_I)
    ax_time.plot(paper_h, [PAPER_TABLE_I[h][0] for h in paper_h], "k^:", label="paper Table I (units unstated)")
    ax_time.set(xlabel="prediction horizon H [steps]", ylabel="computation time per step", yscale="log",
                title="computation time")
    _plot_relative(ax_err, horizons, rows)
    ax_over.plot(horizons, [r["overshoot_m"] for r in rows], "o-", color="C3", label="overshoot along start→goal [m]")
    ax_over.set(xlabel="prediction horizon H [steps]", ylabel="overshoot [m]", title="overshoot and time to goal")
    ax_over.set_ylim(bottom=0.0)
    twin = ax_over.twinx()
    twin.plot(horizons, [np.nan if r["time_to_goal_s"] is None else r["time_to_goal_s"] for r in rows], "s--",
              color="C4", label="time to goal [s]")
    twin.set_ylabel("time to goal [s]")
    for ax in (ax_time, ax_err, ax_over):
        ax.grid(True, alpha=0.3)
        ax.set_xscale("log")
        ax.set_xticks(horizons, [str(h) for h in horizons])
    ax_time.legend(fontsize="small")
    ax_err.legend(fontsize="small")
    (h1, l1), (h2, l2) = ax_over.get_legend_handles_labels(), twin.get_legend_handles_labels()
    ax_over.legend(h1 + h2, l1 + l2, fontsize="small")
    paths = [report.save_figure(fig, out_dir / "horizon.png")]
    paths.append(plot_goal_distance(_runs(rows), [f"H={r['horizon']}" for r in rows],
                                    out_dir / "horizon_trajectories.png", "prediction horizon"))
    return paths


def _relative(values: list, reference) -> list[float]:
    """values / reference (NaN where either is missing or the reference is 0)."""
    if reference in (None, 0):
        return [float("nan")] * len(values)
    return [float("nan") if v is None else v / reference for v in values]


def _plot_relative(ax, horizons: list[int], rows: list[dict]) -> None:
    """State error relative to the smallest horizon's: ours (∫|p − p_goal| dt) and the paper's."""
    values = [r["state_error_m_s"] for r in rows]
    ax.plot(horizons, _relative(values, values[0]), "o-", color="C2", label="ours: ∫|p−p_goal|dt")
    paper_h = [h for h in sorted(PAPER_TABLE_I) if h >= horizons[0]]
    if paper_h:
        paper = [PAPER_TABLE_I[h][1] for h in paper_h]
        ax.plot(paper_h, _relative(paper, paper[0]), "k^:", label="paper Table I state error")
    ax.set(xlabel="prediction horizon H [steps]", ylabel=f"relative to H = {horizons[0]}",
           title="state error, relative to the smallest H")
    ax.set_ylim(bottom=0.0)


def plot_goal_distance(runs: list[report.RunData], labels: list[str], path: Path, what: str) -> Path:
    """Distance to goal of the first drone over time, one line per setting: linear and log scale."""
    fig = report.new_figure(10.0, 4.5)
    ax_lin, ax_log = fig.subplots(1, 2)
    for k, (run, label) in enumerate(zip(runs, labels)):
        drone_id = min(run.tracks)
        track, goal = run.tracks[drone_id], run.goal_m(drone_id)
        distance_m = np.linalg.norm(track.position_m - goal, axis=1)
        for ax in (ax_lin, ax_log):
            ax.plot(track.time_s, distance_m, color=f"C{k}", label=label)
    ax_log.axhline(GOAL_TOLERANCE_M, color="k", linestyle="--", linewidth=0.8, label="goal tolerance")
    ax_lin.set(xlabel="sim time [s]", ylabel="|p − p_goal| [m]", title=f"distance to goal per {what}")
    ax_log.set(xlabel="sim time [s]", ylabel="|p − p_goal| [m]", yscale="log", title="the same, log scale")
    for ax in (ax_lin, ax_log):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    return report.save_figure(fig, path)


def plot_weights(rows: list[dict], out_dir: Path) -> list[Path]:
    """Figs. 6-7: x and z over time per q_position (r fixed) and per r_input (q fixed)."""
    paths = []
    sweeps = (("q", "q_position", "r_input", R_FIXED), ("r", "r_input", "q_position", Q_FIXED))
    for sweep, name, fixed_name, fixed_value in sweeps:
        chosen = sorted((r for r in rows if r[fixed_name] == fixed_value), key=lambda r: r[name])
        fixed = f"{fixed_name} = {fixed_value:g}"
        if not chosen:
            continue
        runs = _runs(chosen)
        fig = report.new_figure(10.0, 6.5)
        axes = fig.subplots(2, 1, sharex=True)
        for k, (row, run) in enumerate(zip(chosen, runs)):
            track = run.tracks[min(run.tracks)]
            for ax, axis in zip(axes, (0, 2)):
                ax.plot(track.time_s, track.position_m[:, axis], color=f"C{k}", label=f"{name} = {row[name]:g}")
        goal = runs[0].goal_m(min(runs[0].tracks))
        for ax, axis, coord in zip(axes, (0, 2), "xz"):
            ax.axhline(goal[axis], color="k", linestyle="--", linewidth=0.8, label="goal")
            ax.set_ylabel(f"{coord} [m]")
            ax.grid(True, alpha=0.3)
        axes[0].set_title(f"effect of {name} ({fixed}), hover step")
        axes[0].legend(fontsize="small")
        axes[-1].set_xlabel("sim time [s]")
        paths.append(report.save_figure(fig, out_dir / f"weights_{sweep}.png"))
    return paths


def plot_paths_grid(runs: list[report.RunData], labels: list[str], path: Path, title: str) -> Path:
    """Small multiples of the top view, one panel per setting (Figs. 10-11)."""
    columns = min(3, len(runs))
    rows_n = math.ceil(len(runs) / columns)
    fig = report.new_figure(4.2 * columns, 3.6 * rows_n)
    axes = np.atleast_1d(fig.subplots(rows_n, columns, squeeze=False)).ravel()
    for ax, run, label in zip(axes, runs, labels):
        report.draw_obstacles_xy(ax, run.scenario.world.obstacles)
        for k, (drone_id, track) in enumerate(sorted(run.tracks.items())):
            ax.plot(track.position_m[:, 0], track.position_m[:, 1], color=report.drone_colour(k))
            goal = run.goal_m(drone_id)
            if goal is not None:
                ax.plot(*goal[:2], "*", color=report.drone_colour(k), markersize=10, markeredgecolor="k")
        min_sep = run.summary.get("min_separation_m")
        ax.set_title(f"{label}: min sep {report.fmt(min_sep, 3)} m, collisions {run.summary.get('collisions')}",
                     fontsize="small")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.set(xlabel="x [m]", ylabel="y [m]")
    for ax in axes[len(runs):]:
        ax.set_visible(False)
    fig.suptitle(title)
    return report.save_figure(fig, path)


def plot_separations(runs: list[report.RunData], labels: list[str], path: Path, title: str) -> Path:
    """Closest pair distance over time, one line per setting, with the safety radius."""
    fig = report.new_figure(9.0, 4.5)
    ax = fig.add_subplot()
    for k, (run, label) in enumerate(zip(runs, labels)):
        if len(run.separation):
            ax.plot(run.separation[:, 0], run.separation[:, 1], color=f"C{k}", label=label)
    if runs:
        radius_m = runs[0].scenario.mpc.safety_radius_m
        ax.axhline(radius_m, color="k", linestyle="--", linewidth=0.8, label=f"safety radius {radius_m:g} m")
    ax.set(xlabel="sim time [s]", ylabel="closest pair distance [m]", title=title)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return report.save_figure(fig, path)


def plot_penalty(rows: list[dict], out_dir: Path) -> list[Path]:
    """Fig. 11: min separation and time to goal against the slack weight, paths and separations."""
    rows = sorted(rows, key=lambda r: r["slack_weight"])
    weights = [r["slack_weight"] for r in rows]
    fig = report.new_figure(10.0, 4.2)
    ax_sep, ax_time = fig.subplots(1, 2)
    ax_sep.plot(weights, [r["min_separation_m"] for r in rows], "o-")
    runs = _runs(rows)
    if runs:
        ax_sep.axhline(runs[0].scenario.mpc.safety_radius_m, color="k", linestyle="--", linewidth=0.8,
                       label="safety radius")
        ax_sep.legend(fontsize="small")
    ax_time.plot(weights, [r["time_to_goal_s"] if r["time_to_goal_s"] is not None else np.nan for r in rows], "o-",
                 color="C1")
    ax_sep.set(xscale="log", xlabel="slack weight", ylabel="min separation [m]", title="closest approach")
    ax_time.set(xscale="log", xlabel="slack weight", ylabel="time to goal [s] (slowest drone)", title="time to goal")
    for ax in (ax_sep, ax_time):
        ax.grid(True, alpha=0.3)
    labels = [f"w = {w:.0e}" for w in weights]
    return [report.save_figure(fig, out_dir / "penalty.png"),
            plot_paths_grid(runs, labels, out_dir / "penalty_paths.png", "head-on crossing per slack weight"),
            plot_separations(runs, labels, out_dir / "penalty_separation.png", "closest pair per slack weight")]


def plot_constraints(rows: list[dict], out_dir: Path) -> list[Path]:
    """Fig. 10: paths and separations for hard, soft and no collision constraints, plus a bar summary."""
    runs = _runs(rows)
    labels = [r["constraints"] for r in rows]
    fig = report.new_figure(13.0, 3.8)
    axes = fig.subplots(1, 4)
    panels = (("min_separation_m", "min separation [m]", "{:.3f}"), ("collisions", "collisions", "{:.0f}"),
              ("qp_failures", "QP failures", "{:.0f}"), ("fallbacks", "fallbacks", "{:.0f}"))
    for ax, (key, heading, label_format) in zip(axes, panels):
        values = [r.get(key) or 0 for r in rows]
        bars = ax.bar(labels, values, color=[f"C{k}" for k in range(len(rows))])
        ax.bar_label(bars, labels=[label_format.format(v) for v in values])
        ax.set_ylim(0.0, max(1.0 if key != "min_separation_m" else 0.25, 1.2 * max(values, default=0.0)))
        ax.set_title(heading)
        ax.grid(True, axis="y", alpha=0.3)
    if runs:
        axes[0].axhline(runs[0].scenario.mpc.safety_radius_m, color="k", linestyle="--", linewidth=0.8)
    return [report.save_figure(fig, out_dir / "constraints.png"),
            plot_paths_grid(runs, labels, out_dir / "constraints_paths.png", "head-on crossing per constraint mode"),
            plot_separations(runs, labels, out_dir / "constraints_separation.png", "closest pair per constraint mode")]


def plot_interface(rows: list[dict], out_dir: Path) -> list[Path]:
    """Min separation, tracking error and agent CPU per setting, one group per delay."""
    labels = list(dict.fromkeys(f"{r['interface']}@{r['control_hz']}" for r in rows))
    delays = sorted({r["delay_ms"] for r in rows})
    fig = report.new_figure(13.0, 4.0)
    axes = fig.subplots(1, 3)
    panels = (("min_separation_m", "min separation [m]"), ("tracking_rms_m", "tracking RMS [m]"),
              ("cpu_agent_ms_per_s", "agent CPU [ms per simulated s]"))
    width = 0.8 / max(len(delays), 1)
    x = np.arange(len(labels))
    for ax, (key, heading) in zip(axes, panels):
        for k, delay in enumerate(delays):
            by_label = {f"{r['interface']}@{r['control_hz']}": r for r in rows if r["delay_ms"] == delay}
            values = [np.nan if (v := by_label.get(label, {}).get(key)) is None else v for label in labels]
            failed = [not by_label.get(label, {}).get("success", False) for label in labels]
            bars = ax.bar(x + (k - (len(delays) - 1) / 2) * width, values, width, label=f"{delay:g} ms", color=f"C{k}")
            for bar, bad in zip(bars, failed):
                if bad:
                    bar.set_hatch("//")
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_title(heading)
        ax.grid(True, axis="y", alpha=0.3)
    runs = _runs(rows[:1])
    if runs:
        axes[0].axhline(runs[0].scenario.mpc.safety_radius_m, color="k", linestyle="--", linewidth=0.8)
    axes[0].legend(fontsize="small", title="link delay (hatched: failed)")
    return [report.save_figure(fig, out_dir / "interface.png")]


def plot_controllers(rows: list[dict], out_dir: Path) -> list[Path]:
    """Per scenario: distance to goal over time, and the paths flown, one line per controller and mass."""
    paths = []
    for scenario_name in dict.fromkeys(row["scenario"] for row in rows):
        chosen = [row for row in rows if row["scenario"] == scenario_name]
        runs = _runs(chosen)
        labels = [f"{row['controller']}, mass {row['mass_error']:+.0%}" for row in chosen]
        paths.append(plot_goal_distance(runs, labels, out_dir / f"controllers_{scenario_name}_goal_distance.png",
                                        f"controller ({scenario_name})"))
        paths.append(plot_positions(runs, chosen, out_dir / f"controllers_{scenario_name}_positions.png",
                                    f"positions per controller ({scenario_name}; dashed: 20 % heavier)"))
    return paths


def plot_positions(runs: list[report.RunData], rows: list[dict], path: Path, title: str) -> Path:
    """x, y and z of the first drone over time, a colour per controller, dashed with a mass error (Fig. 9)."""
    fig = report.new_figure(12.0, 4.0)
    axes = fig.subplots(1, 3, sharex=True)
    colours = {name: f"C{k}" for k, name in enumerate(dict.fromkeys(row["controller"] for row in rows))}
    for run, row in zip(runs, rows):
        track = run.tracks[min(run.tracks)]
        style = "-" if row["mass_error"] == 0 else "--"
        for axis, ax in enumerate(axes):
            ax.plot(track.time_s, track.position_m[:, axis], style, color=colours[row["controller"]],
                    label=f"{row['controller']}" if row["mass_error"] == 0 else None)
    goal = runs[0].goal_m(min(runs[0].tracks)) if runs else None
    for axis, ax in enumerate(axes):
        if goal is not None:
            ax.axhline(goal[axis], color="k", linestyle=":", linewidth=0.8)
        ax.set(xlabel="sim time [s]", ylabel=f"{'xyz'[axis]} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize="small")
    fig.suptitle(title)
    return report.save_figure(fig, path)


def plot_downwash(rows: list[dict], out_dir: Path) -> list[Path]:
    """The lower drone's height against x as it passes under the hovering one, one line per case."""
    fig = report.new_figure(8.0, 4.5)
    ax = fig.subplots()
    for k, row in enumerate(rows):
        track = report.load_run(Path(row["run_dir"])).tracks.get(1)
        if track is None:
            continue
        colour = f"C{DOWNWASH_DEPTHS_M.index(row['depth_m']) if row['depth_m'] in DOWNWASH_DEPTHS_M else k}"
        strength = row.get("wake_strength", 1.0)
        ax.plot(track.position_m[:, 0], track.position_m[:, 2] - (DOWNWASH_HOVER_M[2] - row["depth_m"]),
                "-" if row["predict_wakes"] else ("--" if row["aero"] else ":"), color=colour,
                linewidth=2.5 if strength != 1.0 else 1.2,
                label=f"{row['depth_m']:g} m below, " + ("wake predicted" if row["predict_wakes"] else
                                                        "wake not predicted" if row["aero"] else "no wake")
                + (f", world's wakes x{strength:g}" if strength != 1.0 else ""))
    ax.axvspan(DOWNWASH_HOVER_M[0] - DOWNWASH_NEAR_M, DOWNWASH_HOVER_M[0] + DOWNWASH_NEAR_M, color="0.9", label="under it")
    ax.set(xlabel="x [m]", ylabel="height above the flight level [m]", title="passing under a hovering drone")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return [report.save_figure(fig, out_dir / "downwash.png")]


PLOTTERS = {"horizon": plot_horizon, "weights": plot_weights, "penalty": plot_penalty,
            "constraints": plot_constraints, "interface": plot_interface, "controllers": plot_controllers,
            "downwash": plot_downwash}


# ---------------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------------


MONTECARLO_FLAGS = ("drones", "count", "seed", "settings", "clock", "obstacles")


def out_dir_for(args) -> Path:
    default = Path("studies") / f"{args.kind}-{time.strftime('%Y%m%d-%H%M%S')}"
    out = Path(args.out) if getattr(args, "out", None) else default
    out = out.resolve()
    if out.exists() and not out.is_dir():
        raise UsageError(f"swarm study: --out {out} exists and is not a directory")
    if (out / "runs").is_dir() and any((out / "runs").iterdir()):
        raise UsageError(f"swarm study: --out {out} already holds study runs (choose another directory)")
    return out


def run_study(kind: str, out_dir: Path, quick: bool, jobs: int, console,
              cluster: str | None = None) -> tuple[Study, list[dict], dict, list[Path]]:
    """Build the sweep, fly it, write the CSV, figures and study.md."""
    study = BUILDERS[kind](out_dir, quick)
    (out_dir / "runs").mkdir(parents=True, exist_ok=True)
    jobs = max(1, min(jobs, len(study.cases)))
    executor = open_executor(cluster, jobs)
    try:
        by_label, errors = run_cases(study.cases, executor, console)
    finally:
        executor.close()
    rows = [by_label[c.label] for c in study.cases if c.label in by_label and c.label not in errors]
    rows = DERIVED.get(kind, lambda r: r)(rows)
    write_csv(study, rows, out_dir / f"{kind}.csv", executor.workers)
    images = PLOTTERS[kind](rows, out_dir) if rows else []
    return study, rows, errors, images


def main(args) -> int:
    """`swarm study KIND [--out DIR] [--jobs N] [--quick]`: 0 when every setting ran (whatever its outcome)."""
    from rich.console import Console

    if args.kind == "montecarlo":
        from swarm.analysis import montecarlo

        return montecarlo.main(args)
    if args.kind not in BUILDERS:
        raise UsageError(f"swarm study: unknown study {args.kind!r} (expected {', '.join(BUILDERS)}, montecarlo)")
    for flag in MONTECARLO_FLAGS:
        if getattr(args, flag, None) is not None:
            raise UsageError(f"swarm study {args.kind}: --{flag.replace('_', '-')} is for swarm study montecarlo")
    check_cluster(getattr(args, "cluster", None))
    out_dir = out_dir_for(args)
    jobs = args.jobs or default_jobs()
    err_console, console = Console(stderr=True), Console()
    study, rows, errors, images = run_study(args.kind, out_dir, args.quick, jobs, err_console,
                                            getattr(args, "cluster", None))
    table = write_markdown(study, rows, images, out_dir, errors)
    console.print(table, markup=False, highlight=False, soft_wrap=True)
    console.print(f"\n{out_dir / (args.kind + '.csv')}", markup=False, highlight=False, soft_wrap=True)
    for image in images:
        console.print(str(image), markup=False, highlight=False, soft_wrap=True)
    console.print(str(out_dir / "study.md"), markup=False, highlight=False, soft_wrap=True)
    return 1 if errors or not rows else 0
