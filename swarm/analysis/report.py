"""`swarm report RUN_DIR`: PNG plots and a markdown report of a finished run.

Reads the run directory's `summary.json`, `states.npz` and `scenario.toml` (all three are required)
and, when present, `recording.rrd` for the per-plan solve times (the recorder keeps every 4th plan's
solve time per drone; without a readable recording the solve-time figure shows the summary's
p50/p99/max instead, and the report says so).

Figures (written to `--out`, default `RUN_DIR/report`):
- `trajectories_top.png`: x-y view of every drone's flown path, starts, goals, obstacles, bounds;
- `trajectories_3d.png`: the same in 3-D;
- `positions.png`: x, y, z over time per drone with the goal coordinates dashed;
- `distance_to_goal.png`: |p - p_goal| over time with the 0.1 m goal tolerance;
- `separation.png`: closest pair distance over time with the safety radius (two or more drones);
- `solve_time.png`: solve time per drone over time and as a histogram.

Plotting uses matplotlib's object API (`matplotlib.figure.Figure`, Agg canvas): no pyplot, no display.
The helpers `load_run`, `tracks_by_drone`, `draw_obstacles_xy` and `save_figure` are shared with the
studies (`swarm.analysis.cases`, `swarm.analysis.figures`).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from swarm.core.scenario import Obstacle, Scenario, ScenarioError, load_scenario
from swarm.services.metrics import GOAL_TOLERANCE_M
from swarm.shell.runtime import RunDir, UsageError

log = logging.getLogger(__name__)

FIGURE_DPI = 110
SOLVE_SAMPLE_NOTE = "every 4th plan per drone, as kept by the recorder"
COLUMN_ALIASES = {"x": "x_m", "y": "y_m", "z": "z_m", "vx": "vx_mps", "vy": "vy_mps", "vz": "vz_mps"}


# ---------------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DroneTrack:
    """One drone's rows of the state table, in tick order (world frame, SI units)."""

    drone_id: int
    time_s: np.ndarray  # (T,)
    position_m: np.ndarray  # (T, 3)
    velocity_mps: np.ndarray  # (T, 3)
    mode: np.ndarray  # (T,) 0 flown, 1 hover-hold, 2 waiting


@dataclass(frozen=True)
class RunData:
    """Everything a report needs from a run directory."""

    path: Path
    summary: dict
    scenario: Scenario
    tracks: dict[int, DroneTrack]
    separation: np.ndarray  # (ticks, 2): sim_time_s, closest pair distance [m]

    def goal_m(self, drone_id: int) -> np.ndarray | None:
        """The scenario goal of a drone, or None for a drone that joined later (not in the scenario)."""
        try:
            return np.asarray(self.scenario.drone(drone_id).goal, float)
        except KeyError:
            return None


def _required(run_dir: Path, name: str) -> Path:
    path = run_dir / name
    if not path.is_file():
        raise UsageError(f"swarm report: {path} not found (is {run_dir} a finished run directory?)")
    return path


def _read_summary(path: Path) -> dict:
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f"swarm report: {path}: not readable JSON ({err})") from None
    if not isinstance(summary, dict):
        raise UsageError(f"swarm report: {path}: expected a JSON object")
    return summary


def _column_index(columns: list[str], name: str) -> int:
    """Index of a state column, accepting both `x` and `x_m` spellings."""
    for candidate in (name, COLUMN_ALIASES.get(name, name)):
        if candidate in columns:
            return columns.index(candidate)
    raise KeyError(name)


def _read_states(path: Path) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(states table, its column names, separation rows) from states.npz."""
    try:
        with np.load(path, allow_pickle=False) as data:
            table = np.asarray(data["states"], float).reshape(-1, 10)
            columns = [str(c) for c in data["columns"]] if "columns" in data.files else [
                "tick", "sim_time_s", "id", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "mode"]
            separation = np.asarray(data["separation"], float).reshape(-1, 2) if "separation" in data.files \
                else np.zeros((0, 2))
    except (OSError, ValueError, KeyError) as err:
        raise UsageError(f"swarm report: {path}: not a states file ({err})") from None
    return table, columns, separation


def tracks_by_drone(table: np.ndarray, columns: list[str]) -> dict[int, DroneTrack]:
    """Split the state table into one DroneTrack per drone id, each sorted by tick."""
    col = {name: _column_index(columns, name) for name in
           ("tick", "sim_time_s", "id", "x", "y", "z", "vx", "vy", "vz", "mode")}
    tracks = {}
    for drone_id in np.unique(table[:, col["id"]]).astype(int):
        rows = table[table[:, col["id"]] == drone_id]
        rows = rows[np.argsort(rows[:, col["tick"]], kind="stable")]
        tracks[int(drone_id)] = DroneTrack(
            drone_id=int(drone_id),
            time_s=rows[:, col["sim_time_s"]],
            position_m=rows[:, [col["x"], col["y"], col["z"]]],
            velocity_mps=rows[:, [col["vx"], col["vy"], col["vz"]]],
            mode=rows[:, col["mode"]].astype(int),
        )
    return tracks


def load_run(run_dir: Path) -> RunData:
    """Read a finished run directory; UsageError naming the first missing or unreadable file."""
    if not run_dir.is_dir():
        raise UsageError(f"swarm report: {run_dir} is not a directory")
    summary = _read_summary(_required(run_dir, "summary.json"))
    table, columns, separation = _read_states(_required(run_dir, "states.npz"))
    scenario_path = _required(run_dir, "scenario.toml")
    try:
        scenario = load_scenario(scenario_path, allow_no_drones=True)
    except ScenarioError as err:
        raise UsageError(f"swarm report: {err}") from None
    try:
        tracks = tracks_by_drone(table, columns)
    except KeyError as err:
        raise UsageError(f"swarm report: {run_dir / 'states.npz'}: no column {err}") from None
    return RunData(run_dir, summary, scenario, tracks, separation)


def read_solve_times(recording: Path | list[Path], drone_ids: list[int]) -> dict[int, np.ndarray] | None:
    """{drone id: (S, 2) rows [sim_time_s, solve_ms]} from the recording's plots/solve_ms/<id>, over
    all its parts when given a list; None when it is missing or unreadable."""
    if isinstance(recording, list):
        read = [r for r in (read_solve_times(part, drone_ids) for part in recording) if r is not None]
        return {i: np.vstack([r[i] for r in read]) for i in drone_ids} if read else None
    if not recording.is_file():
        return None
    try:
        from swarm.recording.reader import read_component
    except ImportError as err:  # rerun-sdk is a dependency, but a report must not need it
        log.warning("cannot read %s: %s", recording, err)
        return None
    out = {}
    try:
        for drone_id in drone_ids:
            rows = read_component(recording, f"plots/solve_ms/{drone_id}", "Scalars:scalars", "sim_time")
            samples = [(t, float(v.ravel()[0])) for t, v in rows if t is not None and v.size]
            out[drone_id] = np.asarray(samples, float).reshape(-1, 2)
    except (OSError, ValueError, RuntimeError) as err:
        log.warning("cannot read solve times from %s: %s", recording, err)
        return None
    return out if any(len(v) for v in out.values()) else None


# ---------------------------------------------------------------------------------------------------
# Drawing helpers (shared with swarm.analysis.figures)
# ---------------------------------------------------------------------------------------------------


def new_figure(width_in: float = 7.0, height_in: float = 5.0) -> Figure:
    """A pyplot-free figure with constrained layout."""
    return Figure(figsize=(width_in, height_in), dpi=FIGURE_DPI, layout="constrained")


def save_figure(fig: Figure, path: Path) -> Path:
    """Write the figure as PNG and return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    return path


def drone_colour(index: int) -> str:
    """A stable colour per drone index (matplotlib's tab10 cycle)."""
    return f"C{index % 10}"


def draw_obstacles_xy(ax, obstacles: tuple[Obstacle, ...]) -> None:
    """Obstacles seen from above: boxes as rectangles, spheres and cylinders as discs."""
    for obstacle in obstacles:
        cx, cy, _ = obstacle.center
        if obstacle.kind == "box":
            sx, sy, _ = obstacle.size
            patch = Rectangle((cx - sx / 2, cy - sy / 2), sx, sy)
        else:
            patch = Circle((cx, cy), obstacle.size[0])
        patch.set(facecolor="0.6", edgecolor="0.3", alpha=0.6, zorder=1)
        ax.add_patch(patch)


def draw_bounds_xy(ax, scenario: Scenario) -> None:
    """The flight volume's x-y outline."""
    (x0, y0, _), (x1, y1, _) = scenario.world.bounds
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor="0.7", linestyle=":", zorder=0))


def _box_edges(center, size) -> list[np.ndarray]:
    """The 12 edges of an axis-aligned box as (2, 3) segments."""
    c, h = np.asarray(center, float), np.asarray(size, float) / 2.0
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
    edges = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(corners[i] != corners[j]) == 1:
                edges.append(corners[[i, j]])
    return edges


def draw_obstacles_3d(ax, obstacles: tuple[Obstacle, ...]) -> None:
    """Obstacles as wireframes: box edges, sphere meridians, cylinder rims and sides."""
    angle = np.linspace(0.0, 2.0 * math.pi, 40)
    for obstacle in obstacles:
        c = np.asarray(obstacle.center, float)
        if obstacle.kind == "box":
            for edge in _box_edges(c, obstacle.size):
                ax.plot(*edge.T, color="0.4", linewidth=1.0)
        elif obstacle.kind == "sphere":
            r = obstacle.size[0]
            for phi in np.linspace(0.0, math.pi, 5, endpoint=False):
                ax.plot(c[0] + r * np.cos(angle) * np.cos(phi), c[1] + r * np.cos(angle) * np.sin(phi),
                        c[2] + r * np.sin(angle), color="0.5", linewidth=0.7)
            ax.plot(c[0] + r * np.cos(angle), c[1] + r * np.sin(angle), np.full_like(angle, c[2]),
                    color="0.5", linewidth=0.7)
        else:
            r, height = obstacle.size
            for z in (c[2] - height / 2, c[2] + height / 2):
                ax.plot(c[0] + r * np.cos(angle), c[1] + r * np.sin(angle), np.full_like(angle, z),
                        color="0.4", linewidth=1.0)
            for a in angle[::10]:
                ax.plot([c[0] + r * np.cos(a)] * 2, [c[1] + r * np.sin(a)] * 2,
                        [c[2] - height / 2, c[2] + height / 2], color="0.4", linewidth=0.7)


# ---------------------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------------------


def contact_points(run: RunData) -> np.ndarray:
    """(C, 3) positions of the drones involved in each recorded contact, at the contact time."""
    points = []
    for contact in run.summary.get("contacts") or []:
        ids = [contact.get("a")] + ([contact.get("b")] if contact.get("kind") == "drone-drone" else [])
        for drone_id in ids:
            track = run.tracks.get(drone_id) if isinstance(drone_id, int) else None
            if track is None or not len(track.time_s) or not isinstance(contact.get("t"), (int, float)):
                continue
            points.append(track.position_m[int(np.argmin(np.abs(track.time_s - contact["t"])))])
    return np.asarray(points, float).reshape(-1, 3)


def plot_top_view(run: RunData, path: Path) -> Path:
    """x-y paths, start (circle) and goal (star) per drone, obstacles and bounds."""
    fig = new_figure(6.5, 6.0)
    ax = fig.add_subplot()
    draw_bounds_xy(ax, run.scenario)
    draw_obstacles_xy(ax, run.scenario.world.obstacles)
    for k, (drone_id, tr) in enumerate(sorted(run.tracks.items())):
        colour = drone_colour(k)
        ax.plot(tr.position_m[:, 0], tr.position_m[:, 1], color=colour, linewidth=1.5, label=f"drone {drone_id}")
        ax.plot(*tr.position_m[0, :2], "o", color=colour, markersize=6)
        goal = run.goal_m(drone_id)
        if goal is not None:
            ax.plot(*goal[:2], "*", color=colour, markersize=13, markeredgecolor="k")
    contacts = contact_points(run)
    if len(contacts):
        ax.plot(contacts[:, 0], contacts[:, 1], "x", color="red", markersize=12, markeredgewidth=2.5, label="contact")
    ax.set(xlabel="x [m]", ylabel="y [m]", title=f"{run.scenario.name}: top view (o start, ★ goal, x contact)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    _legend(ax, len(run.tracks) + 1)
    return save_figure(fig, path)


def plot_3d_view(run: RunData, path: Path) -> Path:
    """3-D paths with starts, goals and obstacle wireframes."""
    fig = new_figure(7.0, 6.0)
    ax = fig.add_subplot(projection="3d")
    draw_obstacles_3d(ax, run.scenario.world.obstacles)
    for k, (drone_id, tr) in enumerate(sorted(run.tracks.items())):
        colour = drone_colour(k)
        ax.plot(*tr.position_m.T, color=colour, linewidth=1.5, label=f"drone {drone_id}")
        ax.scatter(*tr.position_m[0], color=colour, marker="o", s=25)
        goal = run.goal_m(drone_id)
        if goal is not None:
            ax.scatter(*goal, color=colour, marker="*", s=140, edgecolors="k")
    contacts = contact_points(run)
    if len(contacts):
        ax.scatter(*contacts.T, color="red", marker="x", s=120, linewidths=2.5, label="contact")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title=f"{run.scenario.name}: 3-D view")
    _legend(ax, len(run.tracks))
    return save_figure(fig, path)


def plot_positions(run: RunData, path: Path) -> Path:
    """x, y, z against time per drone; goal coordinates dashed."""
    fig = new_figure(8.0, 7.0)
    axes = fig.subplots(3, 1, sharex=True)
    for k, (drone_id, tr) in enumerate(sorted(run.tracks.items())):
        goal = run.goal_m(drone_id)
        for axis, ax in enumerate(axes):
            ax.plot(tr.time_s, tr.position_m[:, axis], color=drone_colour(k), label=f"drone {drone_id}")
            if goal is not None:
                ax.axhline(goal[axis], color=drone_colour(k), linestyle="--", linewidth=0.8)
    for ax, name in zip(axes, "xyz"):
        ax.set_ylabel(f"{name} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].set_title(f"{run.scenario.name}: position over time (goal dashed)")
    axes[-1].set_xlabel("sim time [s]")
    _legend(axes[0], len(run.tracks))
    return save_figure(fig, path)


def plot_distance_to_goal(run: RunData, path: Path) -> Path:
    """|p - p_goal| against time per drone, with the goal tolerance and each time to goal."""
    fig = new_figure(8.0, 4.5)
    ax = fig.add_subplot()
    times = run.summary.get("time_to_goal_s") or {}
    for k, (drone_id, tr) in enumerate(sorted(run.tracks.items())):
        goal = run.goal_m(drone_id)
        if goal is None:
            continue
        ax.plot(tr.time_s, np.linalg.norm(tr.position_m - goal, axis=1), color=drone_colour(k),
                label=f"drone {drone_id}")
        t_goal = times.get(str(drone_id))
        if t_goal is not None:
            ax.axvline(t_goal, color=drone_colour(k), linestyle=":", linewidth=1.0)
    ax.axhline(GOAL_TOLERANCE_M, color="k", linestyle="--", linewidth=0.8, label=f"goal tolerance {GOAL_TOLERANCE_M} m")
    ax.set(xlabel="sim time [s]", ylabel="distance to goal [m]",
           title=f"{run.scenario.name}: distance to goal (dotted: time to goal)")
    ax.set_yscale("symlog", linthresh=0.05)
    ax.grid(True, alpha=0.3)
    _legend(ax, len(run.tracks) + 1)
    return save_figure(fig, path)


def plot_separation(run: RunData, path: Path) -> Path:
    """Closest pair distance against time with the safety radius line."""
    fig = new_figure(8.0, 4.5)
    ax = fig.add_subplot()
    radius_m = run.scenario.mpc.safety_radius_m
    ax.plot(run.separation[:, 0], run.separation[:, 1], color="C0", label="closest pair")
    ax.axhline(radius_m, color="C3", linestyle="--", label=f"safety radius {radius_m:g} m")
    below = run.separation[:, 1] < radius_m
    if np.any(below):
        ax.fill_between(run.separation[:, 0], 0, run.separation[:, 1], where=below, color="C3", alpha=0.25,
                        label="inside safety radius")
    min_sep = run.summary.get("min_separation_m")
    title = f"{run.scenario.name}: minimum pairwise distance"
    if min_sep is not None:
        title += f" (min {min_sep:.3f} m, collisions {run.summary.get('collisions', '?')})"
    ax.set(xlabel="sim time [s]", ylabel="distance [m]", title=title)
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return save_figure(fig, path)


def plot_solve_times(run: RunData, samples: dict[int, np.ndarray] | None, path: Path) -> Path:
    """Solve time per drone over time and as a histogram; the summary's percentiles if no samples."""
    if samples is None:
        return _plot_solve_percentiles(run, path)
    fig = new_figure(10.0, 4.5)
    ax_time, ax_hist = fig.subplots(1, 2, width_ratios=[2, 1])
    all_ms = np.concatenate([s[:, 1] for s in samples.values() if len(s)])
    bins = np.logspace(np.log10(max(all_ms.min(), 1e-3)), np.log10(max(all_ms.max(), 1e-2)), 40)
    for k, (drone_id, s) in enumerate(sorted(samples.items())):
        ax_time.plot(s[:, 0], s[:, 1], ".", markersize=3, color=drone_colour(k), label=f"drone {drone_id}")
        ax_hist.hist(s[:, 1], bins=bins, histtype="step", color=drone_colour(k))
    solve = run.summary.get("solve_ms") or {}
    for name, style in (("p50", "--"), ("p99", ":")):
        if solve.get(name) is not None:
            ax_time.axhline(solve[name], color="k", linestyle=style, linewidth=0.8,
                            label=f"{name} {solve[name]:.2f} ms")
            ax_hist.axvline(solve[name], color="k", linestyle=style, linewidth=0.8)
    ax_time.set(xlabel="sim time [s]", ylabel="solve time [ms]", yscale="log",
                title=f"MPC solve time ({SOLVE_SAMPLE_NOTE})")
    ax_hist.set(xlabel="solve time [ms]", ylabel="plans", xscale="log", title="histogram")
    for ax in (ax_time, ax_hist):
        ax.grid(True, alpha=0.3)
    _legend(ax_time, len(samples) + 2)
    return save_figure(fig, path)


def _plot_solve_percentiles(run: RunData, path: Path) -> Path:
    """Fallback: bars of the summary's solve-time p50, p99 and max (all drones together)."""
    fig = new_figure(6.0, 4.0)
    ax = fig.add_subplot()
    solve = run.summary.get("solve_ms") or {}
    names = [n for n in ("p50", "p99", "max") if solve.get(n) is not None]
    ax.bar(names, [solve[n] for n in names], color="C0")
    ax.set(ylabel="solve time [ms]", title="MPC solve time, all drones (summary; no recording samples)")
    ax.grid(True, axis="y", alpha=0.3)
    return save_figure(fig, path)


def _legend(ax, entries: int) -> None:
    """A legend only when it helps (up to 12 entries)."""
    if 0 < entries <= 12:
        ax.legend(loc="best", fontsize="small")


# ---------------------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------------------


def fmt(value, digits: int = 3) -> str:
    """A table cell: numbers rounded, None as an em dash."""
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}f}" if math.isfinite(value) else str(value)
    return str(value)


def summary_table(summary: dict) -> list[str]:
    """The run-level table: outcome, safety, timing."""
    solve = summary.get("solve_ms") or {}
    rows = [
        ("success", fmt(summary.get("success"))),
        ("reason", fmt(summary.get("reason"))),
        ("drones", fmt(summary.get("drones"))),
        ("sim time [s]", fmt(summary.get("sim_time_s"), 2)),
        ("wall time [s]", fmt(summary.get("wall_time_s"), 2)),
        ("real-time factor", fmt(summary.get("real_time_factor"), 2)),
        ("collisions", fmt(summary.get("collisions"))),
        ("min separation [m]", fmt(summary.get("min_separation_m"), 4)),
        ("closest pair", fmt(summary.get("min_separation_pair"))),
        ("solve p50 [ms]", fmt(solve.get("p50"), 3)),
        ("solve p99 [ms]", fmt(solve.get("p99"), 3)),
        ("solve max [ms]", fmt(solve.get("max"), 3)),
        ("plans", fmt(summary.get("plans"))),
        ("QP failures", fmt(summary.get("qp_failures"))),
        ("fallbacks", fmt(summary.get("fallbacks"))),
        ("deadline misses", fmt(summary.get("deadline_misses"))),
    ]
    return ["| metric | value |", "|---|---|", *(f"| {name} | {value} |" for name, value in rows)]


def drone_table(summary: dict, drone_ids: list[int]) -> list[str]:
    """One row per drone: goal reached, time to goal, path, tracking error, slack, final position."""
    def per(key: str, drone_id: int):
        return (summary.get(key) or {}).get(str(drone_id))

    lines = ["| drone | reached goal | time to goal [s] | path length [m] | tracking RMS [m] | tracking max [m] "
             "| max slack [m] | final position [m] |", "|---|---|---|---|---|---|---|---|"]
    for drone_id in drone_ids:
        tracking = per("tracking_error_m", drone_id) or {}
        final = per("final_position_m", drone_id)
        final_text = "—" if final is None else ", ".join(f"{v:+.3f}" for v in final)
        lines.append(f"| {drone_id} | {fmt(per('reached_goal', drone_id))} | {fmt(per('time_to_goal_s', drone_id), 3)} "
                     f"| {fmt(per('path_length_m', drone_id), 3)} | {fmt(tracking.get('rms'), 4)} "
                     f"| {fmt(tracking.get('max'), 4)} | {fmt(per('slack_max_m', drone_id), 4)} | {final_text} |")
    return lines


def contacts_lines(summary: dict) -> list[str]:
    """A short list of the world's recorded contacts (collisions), or nothing when there were none."""
    contacts = summary.get("contacts") or []
    if not contacts:
        return []
    lines = ["## Contacts", "", "| sim time [s] | kind | a | b |", "|---|---|---|---|"]
    for contact in contacts[:50]:
        lines.append(f"| {fmt(contact.get('t'), 3)} | {fmt(contact.get('kind'))} | {fmt(contact.get('a'))} "
                     f"| {fmt(contact.get('b'))} |")
    if len(contacts) > 50:
        lines.append(f"| … {len(contacts) - 50} more | | | |")
    return [*lines, ""]


def write_markdown(run: RunData, images: dict[str, Path], solve_note: str, out_dir: Path) -> Path:
    """report.md: the tables, the notes on what each figure shows, the images linked."""
    s = run.summary
    drone_ids = sorted({*run.tracks, *(int(k) for k in (s.get("reached_goal") or {}))})
    lines = [f"# Run {s.get('run_id', run.path.name)} — scenario {run.scenario.name}", "",
             run.scenario.description or "", "",
             f"Run directory: `{run.path}`; MPC horizon {run.scenario.mpc.horizon}, constraints "
             f"{run.scenario.mpc.constraints}, safety radius {run.scenario.mpc.safety_radius_m:g} m, "
             f"clock {run.scenario.world.clock}.", "", "## Summary", "", *summary_table(s), "",
             "## Per drone", "", *drone_table(s, drone_ids), "",
             "Time to goal: first time within 0.1 m of the goal and slower than 0.1 m/s. Tracking error: distance "
             "between the drone and the reference point its MPC tracked (RMS and max over the run; not available "
             "over time).", "", *contacts_lines(s), "## Figures", ""]
    captions = {
        "top": ("Top view", "Flown paths seen from above (o start, ★ goal), obstacles grey, bounds dotted."),
        "3d": ("3-D view", "The flown paths in 3-D, obstacles as wireframes."),
        "positions": ("Position over time", "x, y and z of every drone; the goal's coordinates dashed."),
        "distance": ("Distance to goal", "|p − p_goal| over time; the dashed line is the 0.1 m goal tolerance, "
                     "dotted verticals the times to goal."),
        "separation": ("Minimum pairwise distance", "Closest pair distance over time; the dashed line is the "
                       "safety radius (centre to centre), shaded where the pair was inside it."),
        "solve": ("Solve time", f"MPC solve time per drone. {solve_note}"),
    }
    for key, image in images.items():
        title, caption = captions[key]
        lines += [f"### {title}", "", caption, "", f"![{title}]({image.relative_to(out_dir).as_posix()})", ""]
    if "separation" not in images:
        lines += ["One drone only: no pairwise distance.", ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    return path


# ---------------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------------


def write_report(run_dir: Path, out_dir: Path) -> tuple[Path, dict[str, Path]]:
    """Load the run, draw every figure, write report.md; returns (report.md, {figure key: png})."""
    run = load_run(run_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    images = {
        "top": plot_top_view(run, out_dir / "trajectories_top.png"),
        "3d": plot_3d_view(run, out_dir / "trajectories_3d.png"),
        "positions": plot_positions(run, out_dir / "positions.png"),
        "distance": plot_distance_to_goal(run, out_dir / "distance_to_goal.png"),
    }
    if len(run.separation) and len(run.tracks) >= 2:
        images["separation"] = plot_separation(run, out_dir / "separation.png")
    samples = read_solve_times(RunDir(run_dir).recording_parts(), sorted(run.tracks))
    if samples is None:
        solve_note = "No readable recording.rrd: the figure shows the summary's p50/p99/max over all drones."
    else:
        solve_note = f"Per-plan samples from recording.rrd ({SOLVE_SAMPLE_NOTE}); p50/p99 lines from summary.json."
    images["solve"] = plot_solve_times(run, samples, out_dir / "solve_time.png")
    return write_markdown(run, images, solve_note, out_dir), images


def main(args) -> int:
    """`swarm report RUN_DIR [--out DIR]`."""
    from rich.console import Console

    run_dir = Path(args.run_dir)
    out_dir = Path(args.out) if getattr(args, "out", None) else run_dir / "report"
    report, images = write_report(run_dir, out_dir)
    console = Console()
    console.print(f"report: {report}", highlight=False)
    for image in images.values():
        console.print(f"  {image}", highlight=False)
    return 0
