"""The floor under `swarm bench swarm --floor`: real pilots (OSQP) and real PyBullet in one process."""

import numpy as np
import pytest

from swarm.analysis.floor import fly_floor, measure_in_own_process
from swarm.core.scenario import circle_swap, to_toml, with_overrides


def test_the_floor_flies_a_head_on_pair_past_each_other_to_their_goals():
    scenario = circle_swap(2)
    run = fly_floor(scenario, duration_s=6.0)
    goals = np.array([d.goal for d in sorted(scenario.drones, key=lambda d: d.id)])
    assert np.linalg.norm(run.final_positions_m - goals, axis=1).max() < 0.1
    assert run.min_separation_m > scenario.mpc.safety_radius_m - 0.02  # the planes kept them apart
    assert run.ticks == 6 * scenario.world.control_hz and run.real_time_factor > 0


@pytest.mark.slow  # it flies in a subprocess
def test_the_floor_in_its_own_pinned_process_reports_its_row():
    scenario = with_overrides(circle_swap(2), interface="motors", control_hz=48)
    row = measure_in_own_process(to_toml(scenario), duration_s=0.5)
    assert set(row) == {"floor_rtf", "floor_min_separation_m", "floor_solve_ms_p50", "floor_ms_per_tick"}
    assert row["floor_rtf"] > 0 and row["floor_min_separation_m"] > 1.0  # 0.5 s: still far apart
