"""swarm.analysis.montecarlo: the intervals against published values, the sampling (heights, spacing), the settings."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from swarm.analysis import montecarlo as mc
from swarm.core.choices import Clock
from swarm.core.scenario import DEFAULT_BOUNDS, MpcConfig
from swarm.shell.runtime import UsageError


@pytest.mark.parametrize("k, n, low, high", [
    (8, 10, 0.4902, 0.9433),   # Wilson's score interval, 95 %
    (0, 10, 0.0, 0.2775),
    (10, 10, 0.7225, 1.0),
    (81, 263, 0.2553, 0.3662),  # Newcombe (1998), Statist. Med. 17, 857: 81/263
])
def test_the_wilson_interval_matches_published_values(k, n, low, high):
    lo, hi = mc.wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=1e-4) and hi == pytest.approx(high, abs=1e-4)


def test_the_difference_interval_is_newcombe_s_method_10():
    d, lo, hi = mc.difference_interval(56, 70, 48, 80)  # Newcombe (1998), Statist. Med. 17, 873, example (a)
    assert d == pytest.approx(0.2)
    assert lo == pytest.approx(0.0524, abs=1e-4) and hi == pytest.approx(0.3339, abs=1e-4)


def test_settings_parse_as_toml_values_and_bad_ones_are_one_line_errors():
    assert mc.parse_setting("mpc.constraints=hard mpc.slack_weight=1e3 world.aero=true") == {
        "mpc": {"constraints": "hard", "slack_weight": 1000.0}, "world": {"aero": True}}
    for bad in ("constraints=hard", "mpc.constraints", "robot.speed=1", "mpc.=3", ""):
        with pytest.raises(UsageError) as err:
            mc.parse_setting(bad)
        assert "\n" not in str(err.value)


@pytest.mark.parametrize("same_height, pillars", [(True, 0), (False, 0), (False, 3)])
def test_a_transition_keeps_its_drones_apart_inside_the_bounds(same_height, pillars):
    radius = 0.2
    t = mc.sample_transition(mc.transition_rng(7, 3), 8, radius, same_height, pillars)
    lo, hi = np.asarray(DEFAULT_BOUNDS[0]), np.asarray(DEFAULT_BOUNDS[1])
    for points in (t.starts_m, t.goals_m):
        assert np.all(points >= lo) and np.all(points <= hi)
        for a, b in itertools.combinations(points, 2):
            assert np.linalg.norm(a - b) >= mc.SPACING_SAFETY_RADII * radius
        for xy in t.pillars_xy_m:
            assert np.min(np.linalg.norm(points[:, :2] - xy, axis=1)) >= mc.PILLAR_CLEARANCE_M
    assert np.all(np.linalg.norm(t.goals_m - t.starts_m, axis=1) >= mc.MIN_TRAVEL_M)
    heights = np.r_[t.starts_m[:, 2], t.goals_m[:, 2]]
    assert (np.ptp(heights) == 0.0) == same_height
    assert len(t.pillars_xy_m) == pillars


def test_the_same_seed_and_run_draw_the_same_transition_and_other_runs_do_not():
    a = mc.sample_transition(mc.transition_rng(1, 5), 4, 0.2, False)
    b = mc.sample_transition(mc.transition_rng(1, 5), 4, 0.2, False)
    c = mc.sample_transition(mc.transition_rng(1, 6), 4, 0.2, False)
    assert np.array_equal(a.starts_m, b.starts_m) and np.array_equal(a.goals_m, b.goals_m)
    assert not np.array_equal(a.starts_m, c.starts_m)


def test_too_many_drones_for_the_bounds_is_an_error_not_a_hang():
    with pytest.raises(ValueError, match="cannot place 200 drones"):
        mc.sample_transition(mc.transition_rng(1, 0), 200, 0.2, True)


def test_a_transition_scenario_carries_the_setting_and_rejects_bad_values_in_one_line():
    t = mc.sample_transition(mc.transition_rng(1, 0), 3, 0.2, False, pillars=1)
    scenario = mc.transition_scenario("t", t, {"mpc": {"constraints": "hard", "horizon": 15}}, Clock.LOCKSTEP)
    assert str(scenario.mpc.constraints) == "hard" and scenario.mpc.horizon == 15
    assert len(scenario.drones) == 3 and len(scenario.world.obstacles) == 1
    assert str(scenario.planner.algorithm) == "astar"  # around the pillars
    with pytest.raises(UsageError) as err:
        mc.transition_scenario("t", t, {"mpc": {"constraints": "sometimes"}}, Clock.LOCKSTEP)
    assert "mpc.constraints" in str(err.value) and "\n" not in str(err.value)


def test_the_summary_counts_successes_and_the_difference_is_against_the_first_setting():
    rows = [{"setting": "a", "success": s, "min_separation_m": 0.3 + 0.01 * i, "time_to_goal_s": 4.0, "collisions": 0,
             "breaches": 0} for i, s in enumerate([True] * 9 + [False])]
    rows += [{"setting": "b", "success": s, "min_separation_m": 0.1, "time_to_goal_s": None, "collisions": 1,
              "breaches": 5, "ran": s} for s in [True] * 5 + [False] * 5]
    summary = mc.summarise(rows, ["a", "b"])
    assert [(s["runs"], s["successes"]) for s in summary] == [(10, 9), (10, 5)]
    assert summary[0]["wilson_low"] == pytest.approx(mc.wilson_interval(9, 10)[0])
    assert summary[0]["min_separation_min_m"] == pytest.approx(0.3)
    assert summary[1]["collision_runs"] == 10 and summary[1]["did_not_run"] == 5
    assert summary[1]["time_to_goal_p50_s"] is None
    (diff,) = mc.differences(summary)
    assert diff["setting"] == "b" and diff["difference"] == pytest.approx(-0.4)
    assert diff["low"] < -0.4 < diff["high"]


# recorded with the code before --heights and --spacing existed: the default study must draw these still
SEED_1_DRAWS = [  # (run, same height, drone 0's start, drone 7's goal) of 8 drones, safety radius 0.2 m
    (0, True, [1.53157656750818, -1.2098573167532454, 1.2141859496403082],
     [1.2802261278163736, -0.09550695418011323, 1.2141859496403082]),
    (1, False, [-0.5716338676484585, 0.3804463103952396, 1.2091591918709],
     [0.6842560005935925, -1.6549459252707157, 1.2801724247866446]),
    (2, True, [-0.23500124234925224, -0.27200296006654656, 1.1380981719987264],
     [0.7667879036566576, -0.29101338600239, 1.1380981719987264]),
]
SEED_1_BUILT = [  # what build() wrote for 4 drones, 3 runs, seed 1: (layout, drone 0's start, drone 3's goal)
    ("same-height", (1.5316, -1.2099, 1.2142), (-1.1538, 1.5977, 1.2142)),
    ("mixed-heights", (-0.5716, 0.3804, 1.2092), (-1.6222, 0.9448, 0.7412)),
    ("same-height", (-0.235, -0.272, 1.1381), (-0.8765, -0.1104, 1.1381)),
]


@pytest.mark.parametrize("run, same_height, start_0, goal_7", SEED_1_DRAWS)
def test_the_default_draws_are_the_ones_recorded_before_the_heights_and_spacing_flags(run, same_height, start_0,
                                                                                       goal_7):
    t = mc.sample_transition(mc.transition_rng(1, run), 8, 0.2, same_height=run % 2 == 0)
    assert t.same_height == same_height
    assert t.starts_m[0].tolist() == start_0 and t.goals_m[-1].tolist() == goal_7


def test_the_default_study_builds_the_transitions_recorded_before_the_heights_and_spacing_flags(tmp_path):
    from swarm.core.scenario import load_scenario

    plan = mc.build(tmp_path, 4, 3, 1, [], Clock.LOCKSTEP, 0)
    built = []
    for case in plan.cases:
        drones = load_scenario(case.scenario).drones
        built.append((case.params["layout"], drones[0].start, drones[-1].goal))
    assert built == SEED_1_BUILT


def test_heights_alternate_is_the_old_even_odd_rule_and_same_and_mixed_fix_every_run():
    assert [mc.Heights.ALTERNATE.same_height(run) for run in range(4)] == [True, False, True, False]
    assert all(mc.Heights.SAME.same_height(run) for run in range(4))
    assert not any(mc.Heights.MIXED.same_height(run) for run in range(4))
    assert mc.DEFAULTS["heights"] is mc.Heights.ALTERNATE and mc.DEFAULTS["spacing"] == mc.SPACING_SAFETY_RADII


def test_the_default_transitions_drawn_for_a_study_are_the_recorded_ones():
    transitions = mc.draw_transitions(8, 3, 1)
    for t, (_run, same_height, start_0, goal_7) in zip(transitions, SEED_1_DRAWS):
        assert t.same_height == same_height
        assert t.starts_m[0].tolist() == start_0 and t.goals_m[-1].tolist() == goal_7


@pytest.mark.parametrize("heights, spacing", [(mc.Heights.SAME, 2.5), (mc.Heights.MIXED, 2.5), (mc.Heights.SAME, 4.0),
                                              (mc.Heights.MIXED, 4.0), (mc.Heights.ALTERNATE, 3.0)])
def test_the_drawn_transitions_keep_the_spacing_and_the_heights_asked_for(heights, spacing):
    radius = MpcConfig().safety_radius_m
    transitions = mc.draw_transitions(8, 4, 2, heights=heights, spacing_safety_radii=spacing)
    for run, t in enumerate(transitions):
        assert t.same_height == heights.same_height(run)
        heights_m = np.r_[t.starts_m[:, 2], t.goals_m[:, 2]]
        assert (np.ptp(heights_m) == 0.0) == t.same_height
        for points in (t.starts_m, t.goals_m):
            assert min(np.linalg.norm(a - b) for a, b in itertools.combinations(points, 2)) >= spacing * radius
    closest = min(np.linalg.norm(a - b) for t in mc.draw_transitions(8, 4, 2, spacing_safety_radii=4.0)
                  for a, b in itertools.combinations(t.starts_m, 2))
    assert closest >= 0.8  # wider than the 0.5 m of the default 2.5 radii


def test_a_spacing_the_drones_cannot_keep_or_not_above_zero_is_a_one_line_usage_error():
    with pytest.raises(UsageError) as err:
        mc.draw_transitions(8, 2, 1, spacing_safety_radii=20.0)
    assert str(err.value) == "swarm study: --drones 8 --spacing 20: cannot place 8 drones 4.00 m apart in these bounds"
    for bad in (0.0, -1.0):
        with pytest.raises(UsageError, match="--spacing: must be a positive number"):
            mc.draw_transitions(8, 2, 1, spacing_safety_radii=bad)


def test_the_same_heights_study_writes_its_heights_and_spacing_and_keeps_the_csv_words(tmp_path, monkeypatch):
    from swarm.analysis import cases

    monkeypatch.setattr(cases, "source_version", lambda: "test")
    plan = mc.build(tmp_path, 3, 2, 1, [], Clock.LOCKSTEP, 0, mc.Heights.SAME, 3.0)
    assert [c.params["layout"] for c in plan.cases] == ["same-height", "same-height"]
    assert plan.layout_text() == "heights same, spacing 3 safety radii (0.6 m)"
    rows = [{**c.params, "success": True, "min_separation_m": 0.4, "time_to_goal_s": 5.0, "collisions": 0,
             "breaches": 0, "run_dir": str(tmp_path / "runs" / c.label)} for c in plan.cases]
    mc.write_outputs(tmp_path, plan, rows, "local processes", 3, Clock.LOCKSTEP)
    assert "heights same, spacing 3 safety radii (0.6 m)" in (tmp_path / "study.md").read_text()
    csv_text = (tmp_path / "montecarlo.csv").read_text()
    assert "heights same, spacing 3 safety radii" in csv_text.splitlines()[0] and ",same-height," in csv_text


@pytest.mark.parametrize("flags, message", [
    (("--spacing", "0"), "swarm study: argument --spacing: must be a positive number, got 0"),
    (("--spacing", "-1"), "swarm study: argument --spacing: must be a positive number, got -1"),
    (("--spacing", "20"), "swarm study: --drones 8 --spacing 20: cannot place 8 drones 4.00 m apart in these bounds"),
    (("--heights", "tall"), "swarm study: argument --heights/--layout: invalid choice: 'tall' (choose from 'same', "
                            "'mixed', 'alternate')"),
])
def test_bad_montecarlo_layout_flags_are_refused_in_one_line_before_anything_runs(flags, message, tmp_path, capsys):
    from swarm.cli import parser

    out = tmp_path / "study"
    assert parser.main(["study", "montecarlo", "--out", str(out), *flags]) == 2
    assert capsys.readouterr().err.strip() == message
    assert not out.exists()


def test_layout_is_another_spelling_of_heights_and_a_sweep_refuses_both(capsys):
    from swarm.cli import parser

    args = parser.build_parser().parse_args(["study", "montecarlo", "--layout", "same", "--spacing", "3"])
    assert args.heights == "same" and args.spacing == 3.0
    assert parser.main(["study", "horizon", "--layout", "mixed"]) == 2
    assert capsys.readouterr().err.strip() == "swarm study horizon: --heights is for swarm study montecarlo"
    assert parser.main(["study", "horizon", "--spacing", "3"]) == 2
