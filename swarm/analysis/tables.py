"""What a sweep writes besides its figures: `<kind>.csv` (comment lines starting with `#` say what was
run and define every derived column; one row per setting) and `study.md` (what ran, the table, the
notes, the definitions and the figures); markdown_table also lays out montecarlo's tables.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

from swarm.analysis import report
from swarm.analysis.cases import DEFINITIONS, METRIC_COLUMNS, source_version
from swarm.analysis.sweeps import PAPER_TABLE_I, Study

# ---------------------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------------------


def _csv_cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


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


# ---------------------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------------------


def markdown_table(columns: list[tuple[str, str, int]], rows: list[dict]) -> list[str]:
    """columns: (row key, heading, digits)."""
    lines = ["| " + " | ".join(h for _, h, _ in columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        lines.append("| " + " | ".join(report.fmt(row.get(k), d) for k, _, d in columns) + " |")
    return lines


# each sweep's table in study.md and on the console: (row key, heading, digits)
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


# what each sweep's table needs said beside it in study.md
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
