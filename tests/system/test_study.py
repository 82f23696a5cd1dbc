"""`swarm study horizon --quick`: real swarm runs (world, planner, recorder, agent) per horizon, CSV + PNGs."""

from __future__ import annotations

import csv
import io
import subprocess

import pytest

from swarm.analysis import sweeps
from tests.system.processes import kill_run_processes, swarm_cmd

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _csv_rows(path) -> tuple[list[str], list[dict]]:
    """(comment lines, data rows) of a study CSV."""
    lines = path.read_text().splitlines()
    comments = [line for line in lines if line.startswith("#")]
    rows = list(csv.DictReader(io.StringIO("\n".join(line for line in lines if not line.startswith("#")))))
    return comments, rows


def _quick_study(kind: str, tmp_path, jobs: int = 1):
    """`swarm study KIND --quick --jobs JOBS` into tmp_path/KIND: (that folder, the finished process).
    Lockstep runs fly the same whatever else runs beside them, so a study that measures no time can
    fly two at once."""
    out = tmp_path / kind
    try:
        done = subprocess.run(swarm_cmd("study", kind, "--quick", "--jobs", str(jobs), "--out", str(out)), cwd=tmp_path,
                              capture_output=True, text=True, timeout=240, stdin=subprocess.DEVNULL)
    finally:
        kill_run_processes(tmp_path)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return out, done


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_quick_horizon_study_writes_one_row_per_horizon_and_pngs(tmp_path):
    out, done = _quick_study("horizon", tmp_path)
    comments, rows = _csv_rows(out / "horizon.csv")
    assert [int(r["horizon"]) for r in rows] == list(sweeps.HORIZONS_QUICK)
    assert any(c.startswith("# state_error_m_s:") for c in comments)
    for row in rows:
        assert float(row["solve_p50_ms"]) > 0.0
        assert float(row["state_error_m_s"]) > 0.0
        assert row["collisions"] == "0"
    for name in ("horizon.png", "horizon_trajectories.png"):
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5_000, name
    assert "| paper: computation time |" in done.stdout  # the markdown table next to the paper's
    assert (out / "study.md").is_file()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_quick_controllers_study_flies_each_controller_with_and_without_a_mass_error(tmp_path):
    out, done = _quick_study("controllers", tmp_path, jobs=2)
    _comments, rows = _csv_rows(out / "controllers.csv")
    assert [(r["scenario"], r["controller"], float(r["mass_error"])) for r in rows] == [
        ("hover", setting.name, m) for setting in sweeps.CONTROLLERS for m in sweeps.MASS_ERRORS]
    for row in rows:
        assert row["collisions"] == "0" and row["qp_failures"] == "0", row
        assert float(row["solve_p50_ms"]) > 0.0 and float(row["position_rms_m"]) > 0.0
    # as modelled, every controller ends at its goal; 20 % heavier, the observer is what takes out the sag
    final = {(r["controller"], float(r["mass_error"])): float(r["final_error_m"]) for r in rows}
    assert all(final[(setting.name, 0.0)] < 0.02 for setting in sweeps.CONTROLLERS), final
    assert final[("output", 0.2)] < 0.5 * final[("output, no observer", 0.2)], final
    assert all(float(r["tracking_max_m"]) >= float(r["tracking_rms_m"]) > 0.0 for r in rows)
    for name in ("controllers_hover_goal_distance.png", "controllers_hover_positions.png"):
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5_000, name
    assert "| controller |" in done.stdout and (out / "study.md").is_file()


def test_bad_out_is_a_usage_error(tmp_path):
    (tmp_path / "file").write_text("x")
    done = subprocess.run(swarm_cmd("study", "horizon", "--quick", "--out", str(tmp_path / "file")), cwd=tmp_path,
                          capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert done.returncode == 2
    assert "not a directory" in done.stderr and len(done.stderr.strip().splitlines()) == 1


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_quick_downwash_study_shows_the_lower_drone_dipping_only_with_the_wake(tmp_path):
    out, done = _quick_study("downwash", tmp_path, jobs=2)
    _comments, rows = _csv_rows(out / "downwash.csv")
    dips = {(r["aero"], r["predict_wakes"]): float(r["dip_m"]) for r in rows}
    assert set(dips) == {("True", "True"), ("True", "False"), ("False", "False")}, rows
    assert all(r["success"] == "True" for r in rows), rows
    no_wake, unpredicted, predicted = dips[("False", "False")], dips[("True", "False")], dips[("True", "True")]
    assert no_wake < 0.002 < unpredicted < 0.1, dips  # a wake 0.4 m below pushes it down; none without
    assert predicted < 0.5 * unpredicted, dips  # seen coming, it is met
    rises = {(r["aero"], r["predict_wakes"]): float(r["rise_m"]) for r in rows}
    assert rises[("True", "True")] < 0.5 * unpredicted, rises  # and not made up for twice (no lift past it)
    data = (out / "downwash.png").read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 5_000
    assert "| worst dip [m] |" in done.stdout
