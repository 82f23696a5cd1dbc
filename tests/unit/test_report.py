"""swarm.analysis.report on a synthetic run directory (no sockets, no processes): files, PNGs, the markdown table."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis import report
from swarm.core.scenario import load_scenario
from swarm.shell.runtime import UsageError
from tests.helpers import copy_scenario, load_states

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
MIN_PNG_BYTES = 5_000
CONTROL_HZ = 48
DURATION_S = 4.0
STARTS = {0: (-1.0, 0.0, 1.0), 1: (1.0, 0.0, 1.0)}
GOALS = {0: (1.0, 0.0, 1.0), 1: (-1.0, 0.0, 1.0)}

def _path(drone_id: int, t_s: np.ndarray) -> np.ndarray:
    """A smooth swap along x with a sideways bulge (drone 0 to +y, drone 1 to -y)."""
    start, goal = np.array(STARTS[drone_id]), np.array(GOALS[drone_id])
    progress = np.clip(t_s / 3.0, 0.0, 1.0)
    blend = 3 * progress**2 - 2 * progress**3
    position = start + blend[:, None] * (goal - start)
    position[:, 1] += (0.15 if drone_id == 0 else -0.15) * np.sin(np.pi * progress)
    return position


def _states_table() -> tuple[np.ndarray, np.ndarray]:
    """(rows, 10) states in the README's column order and (ticks, 2) closest-pair rows."""
    ticks = np.arange(int(DURATION_S * CONTROL_HZ) + 1)
    t_s = ticks / CONTROL_HZ
    rows = []
    positions = {}
    for drone_id in STARTS:
        p = _path(drone_id, t_s)
        v = np.gradient(p, t_s, axis=0)
        positions[drone_id] = p
        rows.append(np.column_stack([ticks, t_s, np.full_like(t_s, drone_id), p, v, np.zeros_like(t_s)]))
    table = np.vstack(rows)
    separation = np.column_stack([t_s, np.linalg.norm(positions[0] - positions[1], axis=1)])
    return table, separation


SUMMARY = {
    "run_id": "20990101-000000-test", "scenario": "synthetic-crossing", "drones": 2, "clock": "lockstep",
    "sim_time_s": DURATION_S, "wall_time_s": 2.5, "real_time_factor": 3.2, "startup_s": 1.0,
    "success": True, "reason": "duration reached", "collisions": 0, "contacts": [],
    "min_separation_m": 0.3, "min_separation_pair": [0, 1],
    "reached_goal": {"0": True, "1": True}, "time_to_goal_s": {"0": 2.8125, "1": 2.9375},
    "path_length_m": {"0": 2.05, "1": 2.05},
    "final_position_m": {"0": [1.0, 0.0, 1.0], "1": [-1.0, 0.0, 1.0]},
    "tracking_error_m": {"0": {"rms": 0.0123, "max": 0.05}, "1": {"rms": 0.0124, "max": 0.06}},
    "slack_max_m": {"0": 0.0, "1": 0.0}, "solve_ms": {"p50": 0.6789, "p99": 4.321, "max": 9.9},
    "qp_failures": 3, "fallbacks": 2, "plans": 384, "deadline_misses": 7, "faults": [],
    "rejected_messages": {}, "recording": "recording.rrd",
}


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    """A finished run as swarm up leaves it, minus the recording (so solve times fall back to the summary)."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps(SUMMARY))
    scenario = load_scenario(copy_scenario("synthetic-crossing", run / "scenario.toml"))
    assert {d.id: (d.start, d.goal) for d in scenario.drones} == {i: (STARTS[i], GOALS[i]) for i in STARTS}
    table, separation = _states_table()
    columns = np.array(["tick", "sim_time_s", "id", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "mode"])
    np.savez_compressed(run / "states.npz", states=table, columns=columns, separation=separation)
    return run


def _args(run: Path, out: Path | None = None) -> argparse.Namespace:
    return argparse.Namespace(run_dir=str(run), out=None if out is None else str(out))


def _assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > MIN_PNG_BYTES, f"{path} is only {len(data)} bytes"


def test_report_writes_every_figure_and_the_markdown(run_dir: Path, tmp_path: Path):
    out = tmp_path / "out"
    assert report.main(_args(run_dir, out)) == 0
    for name in ("trajectories_top.png", "trajectories_3d.png", "positions.png", "distance_to_goal.png",
                 "separation.png", "solve_time.png"):
        _assert_png(out / name)
    text = (out / "report.md").read_text()
    for name in ("trajectories_top.png", "trajectories_3d.png", "separation.png", "solve_time.png"):
        assert f"]({name})" in text
    for cell in ("| success | yes |", "| collisions | 0 |", "| min separation [m] | 0.3000 |",
                 "| solve p50 [ms] | 0.679 |", "| solve p99 [ms] | 4.321 |", "| QP failures | 3 |",
                 "| fallbacks | 2 |", "| deadline misses | 7 |"):
        assert cell in text, cell
    assert "| 0 | yes | 2.812 |" in text and "| 1 | yes | 2.938 |" in text  # time to goal per drone
    assert "summary's p50/p99/max" in text  # no recording: the fallback is said


def test_single_drone_run_has_no_separation_figure_and_defaults_to_run_dir_report(run_dir: Path):
    drone_0 = load_states(run_dir).rows_of(0).rows  # saved without `columns`: read in the default order
    np.savez(run_dir / "states.npz", states=drone_0, separation=np.zeros((0, 2)))
    assert report.main(_args(run_dir)) == 0
    out = run_dir / "report"
    _assert_png(out / "trajectories_top.png")
    assert not (out / "separation.png").exists()
    assert "no pairwise distance" in (out / "report.md").read_text()


def test_contacts_are_listed():
    summary = {**SUMMARY, "contacts": [{"t": 1.5, "kind": "drone-drone", "a": 0, "b": 1}]}
    assert "| 1.500 | drone-drone | 0 | 1 |" in report.contacts_lines(summary)
    assert report.contacts_lines(SUMMARY) == []


def test_study_state_error_on_a_known_trajectory(run_dir: Path):
    """A drone that never leaves its start, 2 m from its goal, for 4 s: ∫|p - p_goal| dt = 8 m·s exactly."""
    from swarm.analysis import cases

    ticks = np.arange(int(DURATION_S * CONTROL_HZ) + 1)
    t_s = ticks / CONTROL_HZ
    still = np.column_stack([ticks, t_s, np.zeros_like(t_s), np.tile(STARTS[0], (len(t_s), 1)),
                             np.zeros((len(t_s), 3)), np.zeros_like(t_s)])
    np.savez(run_dir / "states.npz", states=still, separation=np.zeros((0, 2)))
    errors = cases.goal_errors(report.load_run(run_dir))
    assert errors[0]["state_error_m_s"] == pytest.approx(2.0 * DURATION_S)
    assert errors[0]["position_rms_m"] == pytest.approx(2.0)
    assert errors[0]["overshoot_m"] == 0.0 and errors[0]["final_error_m"] == pytest.approx(2.0)


def test_study_overshoot_along_the_direction_of_travel(run_dir: Path):
    from swarm.analysis import cases

    run = report.load_run(run_dir)
    track = run.tracks[0]
    past = track.position_m.copy()
    past[len(past) // 2, 0] = GOALS[0][0] + 0.07  # 7 cm past the goal along +x, once
    shifted = report.RunData(run.path, run.summary, run.scenario, {0: report.DroneTrack(
        0, track.time_s, past, track.velocity_mps, track.mode)}, run.separation)
    assert cases.goal_errors(shifted)[0]["overshoot_m"] == pytest.approx(0.07)


@pytest.mark.parametrize("missing", ["summary.json", "states.npz", "scenario.toml"])
def test_missing_file_is_a_usage_error_naming_it(run_dir: Path, missing: str):
    (run_dir / missing).unlink()
    with pytest.raises(UsageError, match=missing.replace(".", r"\.")):
        report.main(_args(run_dir))


def test_not_a_directory_is_a_usage_error(tmp_path: Path):
    with pytest.raises(UsageError, match="not a directory"):
        report.main(_args(tmp_path / "nowhere"))


def test_corrupt_summary_is_a_usage_error(run_dir: Path):
    (run_dir / "summary.json").write_text("{not json")
    with pytest.raises(UsageError, match="summary.json"):
        report.main(_args(run_dir))


def test_a_setting_whose_run_flew_nothing_leaves_no_line_in_the_goal_distance_figure(run_dir: Path, tmp_path: Path):
    from swarm.analysis import figures

    run = report.load_run(run_dir)
    empty = report.RunData(run.path, run.summary, run.scenario, {}, run.separation)
    path = figures.plot_goal_distance([run, empty], ["flew", "failed to start"], tmp_path / "goal.png", "setting")
    assert path.exists() and path.stat().st_size > 0
