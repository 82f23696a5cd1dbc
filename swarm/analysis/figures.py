"""The PNG figures of each sweep (PLOTTERS[kind]), drawn from its rows and their run directories with
swarm.analysis.report's helpers (matplotlib's object API: no pyplot, no display).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from swarm.analysis import report
from swarm.analysis.sweeps import DOWNWASH_DEPTHS_M, DOWNWASH_HOVER_M, DOWNWASH_NEAR_M, PAPER_TABLE_I, Q_FIXED, R_FIXED
from swarm.services.metrics import GOAL_TOLERANCE_M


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
        if not run.tracks:  # a run that flew nothing (it failed to start): no line, the table says why
            continue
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


# kind -> what draws its figures
PLOTTERS = {"horizon": plot_horizon, "weights": plot_weights, "penalty": plot_penalty,
            "constraints": plot_constraints, "interface": plot_interface, "controllers": plot_controllers,
            "downwash": plot_downwash}
