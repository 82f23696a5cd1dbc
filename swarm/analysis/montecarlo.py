"""`swarm study montecarlo`: how often do N random drones all arrive, and how close do they come?

C random transitions (starts and goals drawn in the bounds, at least 2.5 safety radii apart or `--spacing`,
all at one height or each at its own: alternately by default, or as `--heights` says), each flown by the
whole system in its own process tree (lockstep by default) and judged by its summary, for every setting
compared (`--set`), on the same transitions. The runs go through swarm.analysis.executor: a dask cluster,
local by default.

The statistics (Wilson's score interval for a success rate, Newcombe's hybrid score interval for the
difference of two) and the sampling are pure functions, unit-tested.
"""

from __future__ import annotations

import csv
import math
import os
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm.core.choices import Clock, Heights, ObstacleKind, PlannerAlgorithm
from swarm.core.scenario import DEFAULT_BOUNDS, MpcConfig, Scenario, ScenarioError, scenario_from_dict, to_toml
from swarm.shell.runtime import UsageError

Z_95 = 1.959963984540054  # the standard normal's 97.5 % quantile
SPACING_SAFETY_RADII = 2.5  # starts (and goals) at least this many safety radii apart
MIN_TRAVEL_M = 1.0  # every drone flies at least this far
EDGE_MARGIN_M = 0.3  # from the bounds' sides
HEIGHT_RANGE_M = (0.6, 1.8)  # where starts and goals are drawn (inside the bounds)
PILLAR_RADIUS_M = 0.15
PILLAR_CLEARANCE_M = 0.45  # from every start and goal, in x-y
DURATION_S = 20.0  # simulated seconds each transition has to arrive
MAX_DRAWS = 20_000  # per point before a layout counts as impossible
KIND = "montecarlo"  # swarm study KIND


DEFAULTS = {"drones": 8, "count": 40, "seed": 1, "obstacles": 0, "clock": Clock.LOCKSTEP,
            "heights": Heights.ALTERNATE, "spacing": SPACING_SAFETY_RADII}
SECTIONS = ("world", "mpc", "planner")  # what --set may change


# ---------------------------------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------------------------------


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson's score interval for a binomial proportion (95 % by default); (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z / denominator * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def difference_interval(k1: int, n1: int, k2: int, n2: int, z: float = Z_95) -> tuple[float, float, float]:
    """p1 - p2 with Newcombe's hybrid score interval (his method 10, from the two Wilson intervals).
    It treats the samples as independent; on the same seeds (paired runs) it is conservative."""
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = wilson_interval(k1, n1, z)
    l2, u2 = wilson_interval(k2, n2, z)
    d = p1 - p2
    return d, d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)


# ---------------------------------------------------------------------------------------------------
# Settings and sampling
# ---------------------------------------------------------------------------------------------------


def _toml_value(text: str):
    """A --set value as TOML reads it (numbers, true/false, lists, quoted strings), else the bare word."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_setting(text: str) -> dict[str, dict]:
    """ "mpc.constraints=hard mpc.slack_weight=1e3" -> {"mpc": {"constraints": "hard", "slack_weight": 1000.0}}."""
    changes: dict[str, dict] = {}
    for item in text.split():
        key, sep, value = item.partition("=")
        section, dot, name = key.partition(".")
        if not sep or not dot or not name or not value:
            raise UsageError(f"swarm study: --set {item!r}: expected SECTION.KEY=VALUE, e.g. mpc.constraints=hard")
        if section not in SECTIONS:
            raise UsageError(f"swarm study: --set {item!r}: {section!r} is not one of {', '.join(SECTIONS)}")
        changes.setdefault(section, {})[name] = _toml_value(value)
    if not changes:
        raise UsageError("swarm study: --set needs at least one SECTION.KEY=VALUE")
    return changes


@dataclass(frozen=True)
class Transition:
    """One random scenario: the drones' starts and goals (and pillars)."""

    starts_m: np.ndarray  # (N, 3)
    goals_m: np.ndarray  # (N, 3)
    same_height: bool
    pillars_xy_m: np.ndarray  # (K, 2)


def _draw_apart(rng: np.random.Generator, n: int, low: np.ndarray, high: np.ndarray, spacing_m: float,
                fixed_z: float | None, avoid: np.ndarray | None = None, min_travel_from: np.ndarray | None = None
                ) -> np.ndarray:
    """n points uniform in [low, high], pairwise >= spacing_m apart; each at least MIN_TRAVEL_M from its
    row of `min_travel_from`; z = fixed_z when given."""
    points = np.empty((n, 3))
    for i in range(n):
        for _ in range(MAX_DRAWS):
            p = rng.uniform(low, high)
            if fixed_z is not None:
                p[2] = fixed_z
            if i and np.min(np.linalg.norm(points[:i] - p, axis=1)) < spacing_m:
                continue
            if min_travel_from is not None and np.linalg.norm(p - min_travel_from[i]) < MIN_TRAVEL_M:
                continue
            if avoid is not None and len(avoid) and np.min(np.linalg.norm(avoid - p[:2], axis=1)) < PILLAR_CLEARANCE_M:
                continue
            points[i] = p
            break
        else:
            raise ValueError(f"cannot place {n} drones {spacing_m:.2f} m apart in these bounds")
    return points


def sample_transition(rng: np.random.Generator, n_drones: int, safety_radius_m: float, same_height: bool,
                      pillars: int = 0, bounds=DEFAULT_BOUNDS,
                      spacing_safety_radii: float = SPACING_SAFETY_RADII) -> Transition:
    """Starts and goals in the bounds (EDGE_MARGIN_M from the sides, z in HEIGHT_RANGE_M), starts pairwise
    and goals pairwise at least spacing_safety_radii safety radii apart, each drone MIN_TRAVEL_M or more
    from start to goal; `pillars` vertical cylinders PILLAR_CLEARANCE_M clear of all of them."""
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    low = np.array([lo[0] + EDGE_MARGIN_M, lo[1] + EDGE_MARGIN_M, max(lo[2], HEIGHT_RANGE_M[0])])
    high = np.array([hi[0] - EDGE_MARGIN_M, hi[1] - EDGE_MARGIN_M, min(hi[2], HEIGHT_RANGE_M[1])])
    spacing = spacing_safety_radii * safety_radius_m
    pillars_xy = np.zeros((0, 2))
    for _ in range(pillars):
        for _ in range(MAX_DRAWS):
            xy = rng.uniform(low[:2], high[:2])
            if not len(pillars_xy) or np.min(np.linalg.norm(pillars_xy - xy, axis=1)) >= 2 * PILLAR_CLEARANCE_M:
                pillars_xy = np.vstack([pillars_xy, xy])
                break
        else:
            raise ValueError(f"cannot place {pillars} pillars in these bounds")
    z = float(rng.uniform(low[2], high[2])) if same_height else None
    starts = _draw_apart(rng, n_drones, low, high, spacing, z, pillars_xy)
    goals = _draw_apart(rng, n_drones, low, high, spacing, z, pillars_xy, min_travel_from=starts)
    return Transition(starts, goals, same_height, pillars_xy)


def transition_rng(seed: int, run: int) -> np.random.Generator:
    """The generator of run `run` of a study seeded `seed`: the same transition whatever else changes."""
    return np.random.default_rng([seed, run])


def draw_transitions(drones: int, count: int, seed: int, pillars: int = 0, heights: Heights = Heights.ALTERNATE,
                     spacing_safety_radii: float = SPACING_SAFETY_RADII) -> list[Transition]:
    """The study's `count` transitions (run i from transition_rng(seed, i)), at the default safety radius;
    a usage error naming the flags when the drones cannot be placed."""
    if not spacing_safety_radii > 0:
        raise UsageError(f"swarm study: --spacing: must be a positive number of safety radii, got {spacing_safety_radii:g}")
    radius = MpcConfig().safety_radius_m  # the same transitions for every setting
    transitions = []
    for run in range(count):
        try:
            transitions.append(sample_transition(transition_rng(seed, run), drones, radius, heights.same_height(run),
                                                 pillars=pillars, spacing_safety_radii=spacing_safety_radii))
        except ValueError as err:
            raise UsageError(f"swarm study: --drones {drones} --spacing {spacing_safety_radii:g}: {err}") from None
    return transitions


def transition_scenario(name: str, transition: Transition, setting: dict[str, dict], clock: Clock,
                        source: str = "montecarlo") -> Scenario:
    """The scenario that flies `transition` with `setting` (--set's changes) applied, validated."""
    bounds = DEFAULT_BOUNDS
    height = bounds[1][2] - bounds[0][2]
    obstacles = [{"kind": str(ObstacleKind.CYLINDER), "center": [float(x), float(y), bounds[0][2] + height / 2],
                  "size": [PILLAR_RADIUS_M, height]} for x, y in transition.pillars_xy_m]
    d: dict = {
        "name": name,
        "description": f"swarm study montecarlo: {len(transition.starts_m)} drones, "
                       f"{'one height' if transition.same_height else 'mixed heights'}"
                       + (f", {len(obstacles)} pillars" if obstacles else ""),
        "world": {"clock": str(clock), "duration_s": DURATION_S, "bounds": [list(bounds[0]), list(bounds[1])],
                  "obstacles": obstacles},
        "planner": {"algorithm": str(PlannerAlgorithm.ASTAR if obstacles else PlannerAlgorithm.STRAIGHT)},
        "mpc": {},
        "drones": [{"id": i, "start": [round(float(v), 4) for v in s], "goal": [round(float(v), 4) for v in g]}
                   for i, (s, g) in enumerate(zip(transition.starts_m, transition.goals_m))],
    }
    for section, changes in setting.items():
        d.setdefault(section, {}).update(changes)
    try:
        return scenario_from_dict(d, source)
    except ScenarioError as err:
        raise UsageError(f"swarm study: {err}") from None


def setting_name(setting: dict[str, dict]) -> str:
    return " ".join(f"{s}.{k}={v}" for s, changes in setting.items() for k, v in changes.items()) or "defaults"


# ---------------------------------------------------------------------------------------------------
# The study
# ---------------------------------------------------------------------------------------------------

ROW_COLUMNS = ("setting", "run", "seed", "layout", "obstacles", "success", "reason", "collisions", "min_separation_m",
               "breaches", "time_to_goal_s", "solve_p99_ms", "qp_failures", "real_time_factor", "case_wall_s", "run_dir")
DEFINITIONS = {
    "setting": "the --set changes this run flew with (defaults: none)",
    "run": "the transition's index; the same index is the same transition in every setting",
    "seed": "the study's seed: run i of seed s draws its starts and goals from numpy default_rng([s, i])",
    "layout": "same-height: every start and goal at one height; mixed-heights: each at its own",
    "success": "every drone reached its goal (0.1 m, slower than 0.1 m/s) with no contact, within 20 s simulated",
    "min_separation_m": "closest centre-to-centre distance of any pair at any tick",
    "breaches": "pair-ticks closer than the safety radius",
    "time_to_goal_s": "when the last drone first reached its goal (empty: some never did)",
    "solve_p99_ms": "99th percentile of every MPC solve of the run",
}


@dataclass(frozen=True)
class Plan:
    """What the study flies: its settings and the transitions' cases."""

    settings: list[dict]
    cases: list  # swarm.analysis.cases.Case
    heights: Heights = Heights.ALTERNATE  # the transitions' heights (--heights)
    spacing_safety_radii: float = SPACING_SAFETY_RADII  # their starts' and goals' spacing (--spacing)

    def layout_text(self) -> str:
        """The transitions' heights and spacing, as the outputs say them."""
        spacing_m = self.spacing_safety_radii * MpcConfig().safety_radius_m
        return f"heights {self.heights}, spacing {self.spacing_safety_radii:g} safety radii ({spacing_m:.3g} m)"


def build(out_dir: Path, drones: int, count: int, seed: int, settings_text: list[str], clock: Clock,
          pillars: int, heights: Heights = Heights.ALTERNATE, spacing_safety_radii: float = SPACING_SAFETY_RADII
          ) -> Plan:
    """Every (setting, run) as a case whose scenario is a TOML file under out_dir/scenarios (every
    transition is drawn first: one that cannot be is a usage error before anything is written)."""
    from swarm.analysis.cases import Case

    settings = [parse_setting(text) for text in settings_text] or [{}]
    names = [setting_name(s) for s in settings]
    if len(set(names)) != len(names):
        raise UsageError("swarm study: the same --set given twice")
    transitions = draw_transitions(drones, count, seed, pillars, heights, spacing_safety_radii)
    (out_dir / "scenarios").mkdir(parents=True, exist_ok=True)
    cases = []
    for run, transition in enumerate(transitions):
        for k, setting in enumerate(settings):
            label = f"s{k}-run{run:04d}"
            scenario = transition_scenario(f"montecarlo-{seed}-{run}", transition, setting, clock)
            path = out_dir / "scenarios" / f"{label}.toml"
            path.write_text(to_toml(scenario))
            params = {"setting": names[k], "run": run, "seed": seed,
                      "layout": "same-height" if transition.same_height else "mixed-heights", "obstacles": pillars}
            cases.append(Case(label, params, str(path), {}, str(out_dir / "runs" / label), until_done=True))
    return Plan(settings, cases, heights, spacing_safety_radii)


def summarise(rows: list[dict], names: list[str]) -> list[dict]:
    """Per setting: runs, successes, the rate and its interval, min separation and time to goal percentiles."""
    out = []
    for name in names:
        chosen = [r for r in rows if r["setting"] == name]
        k, n = sum(bool(r.get("success")) for r in chosen), len(chosen)
        lo, hi = wilson_interval(k, n)
        seps = np.array([r["min_separation_m"] for r in chosen if r.get("min_separation_m") is not None], float)
        times = np.array([r["time_to_goal_s"] for r in chosen if r.get("time_to_goal_s") is not None], float)

        def pct(values: np.ndarray, q: float) -> float | None:
            return float(np.percentile(values, q)) if len(values) else None

        out.append({"setting": name, "runs": n, "successes": k, "success_rate": k / n if n else None,
                    "wilson_low": lo, "wilson_high": hi,
                    "collision_runs": sum(bool(r.get("collisions")) for r in chosen),
                    "breach_runs": sum(bool(r.get("breaches")) for r in chosen),
                    "did_not_run": sum(r.get("ran") is False for r in chosen),
                    "min_separation_min_m": float(seps.min()) if len(seps) else None,
                    "min_separation_p5_m": pct(seps, 5), "min_separation_p50_m": pct(seps, 50),
                    "min_separation_p95_m": pct(seps, 95),
                    "time_to_goal_p50_s": pct(times, 50), "time_to_goal_p95_s": pct(times, 95)})
    return out


def differences(summary: list[dict]) -> list[dict]:
    """Each later setting's success rate minus the first's, with Newcombe's interval."""
    base = summary[0]
    out = []
    for other in summary[1:]:
        if not (other["runs"] and base["runs"]):
            continue
        d, lo, hi = difference_interval(other["successes"], other["runs"], base["successes"], base["runs"])
        out.append({"setting": other["setting"], "against": base["setting"], "difference": d, "low": lo, "high": hi})
    return out


def _row(case, row: dict) -> dict:
    """The study's columns of one run's row."""
    return {**case.params, **{k: row.get(k) for k in ROW_COLUMNS if k not in case.params},
            "ran": row.get("ran", True)}


def write_outputs(out_dir: Path, plan: Plan, rows: list[dict], executor_description: str, drones: int,
                  clock: Clock) -> tuple[str, list[Path]]:
    """montecarlo.csv, summary table, PNGs, failures/*.toml, study.md; returns (the tables, the PNGs)."""
    from swarm.analysis.cases import source_version
    from swarm.analysis.tables import markdown_table

    names = [setting_name(s) for s in plan.settings]
    with (out_dir / "montecarlo.csv").open("w", newline="") as stream:
        stream.write(f"# swarm study montecarlo: {drones} drones, {len(rows)} runs, {clock} clock, "
                     f"{plan.layout_text()}, on {executor_description}, {os.cpu_count()} cores here, "
                     f"source {source_version()}\n")
        stream.writelines(f"# {k}: {v}\n" for k, v in DEFINITIONS.items())
        writer = csv.writer(stream)
        writer.writerow(ROW_COLUMNS)
        for row in rows:
            writer.writerow(["" if row.get(c) is None else (f"{row[c]:.6g}" if isinstance(row[c], float) else row[c])
                             for c in ROW_COLUMNS])
    failures_dir = out_dir / "failures"
    failed = [r for r in rows if not r.get("success")]
    by_label = {c.label: c for c in plan.cases}
    for row in failed:
        label = Path(row["run_dir"]).name.split(".retry")[0]
        case = by_label.get(label)
        if case is None:
            continue
        failures_dir.mkdir(exist_ok=True)
        target = failures_dir / f"{label}.toml"
        target.write_text(f"# swarm study montecarlo: {row['setting']}, run {row['run']}, seed {row['seed']}: "
                          f"{row.get('reason')}\n# replay: swarm up --scenario {target} --until-done\n"
                          + Path(case.scenario).read_text())
    summary = summarise(rows, names)
    summary_table = markdown_table(
        [("setting", "setting", 0), ("runs", "runs", 0), ("successes", "successes", 0),
         ("success_rate", "success", 3), ("wilson_low", "95 % low", 3), ("wilson_high", "95 % high", 3),
         ("collision_runs", "runs with contact", 0), ("breach_runs", "runs with breach", 0),
         ("did_not_run", "timed out / crashed", 0), ("min_separation_min_m", "min sep min [m]", 3),
         ("min_separation_p5_m", "min sep p5 [m]", 3), ("min_separation_p50_m", "min sep p50 [m]", 3),
         ("min_separation_p95_m", "min sep p95 [m]", 3), ("time_to_goal_p50_s", "time to goal p50 [s]", 2),
         ("time_to_goal_p95_s", "time to goal p95 [s]", 2)], summary)
    lines = list(summary_table)
    diffs = differences(summary)
    if diffs:
        lines += ["", *markdown_table([("setting", "setting", 0), ("against", "against", 0),
                                       ("difference", "success difference", 3), ("low", "95 % low", 3),
                                       ("high", "95 % high", 3)], diffs)]
    images = [_plot_histogram(rows, names, "min_separation_m", "min separation [m]",
                              out_dir / "montecarlo_min_separation.png", MpcConfig().safety_radius_m),
              _plot_histogram(rows, names, "time_to_goal_s", "time to goal [s]", out_dir / "montecarlo_time_to_goal.png")]
    tables = "\n".join(lines)
    md = ["# swarm study montecarlo", "", f"{drones} drones, {len(rows) // max(len(names), 1)} random transitions per "
          f"setting, {plan.layout_text()}, {clock} clock, on {executor_description}. Success rates with Wilson's "
          "95 % score interval; differences with Newcombe's hybrid score interval (independent samples: conservative for these "
          "paired runs).", "", tables, "", "## Definitions", ""]
    md += [f"- `{k}`: {v}" for k, v in DEFINITIONS.items()]
    if failed:
        md += ["", "## Failed runs", ""]
        md += [f"- {r['setting']}, run {r['run']}: {r.get('reason')} — `swarm up --scenario "
               f"{(failures_dir / Path(r['run_dir']).name.split('.retry')[0]).as_posix()}.toml --until-done`"
               for r in failed]
    md += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})\n" for p in images]
    (out_dir / "study.md").write_text("\n".join(md) + "\n")
    return tables, images


def _plot_histogram(rows: list[dict], names: list[str], key: str, label: str, path: Path,
                    line_at: float | None = None) -> Path:
    from swarm.analysis import report

    fig = report.new_figure(7.0, 4.0)
    ax = fig.subplots()
    values = [[r[key] for r in rows if r["setting"] == name and r.get(key) is not None] for name in names]
    flat = [v for vs in values for v in vs]
    bins = np.linspace(min(flat), max(flat), 21) if flat and min(flat) < max(flat) else 10
    for k, (name, vs) in enumerate(zip(names, values)):
        if vs:
            ax.hist(vs, bins=bins, histtype="step", linewidth=1.6, color=f"C{k}", label=f"{name} ({len(vs)})")
    if line_at is not None:
        ax.axvline(line_at, color="k", linestyle="--", linewidth=0.8, label="safety radius")
    ax.set(xlabel=label, ylabel="runs", title=f"{label} over the random transitions")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    return report.save_figure(fig, path)


def main(args) -> int:
    """`swarm study montecarlo ...`: 0 when every run has a row (whatever its outcome)."""
    from rich.console import Console

    from swarm.analysis.cases import out_dir_for, run_cases
    from swarm.analysis.executor import check_cluster, open_executor

    drones = args.drones or DEFAULTS["drones"]
    count = args.count or DEFAULTS["count"]
    seed = DEFAULTS["seed"] if args.seed is None else args.seed
    pillars = args.obstacles or DEFAULTS["obstacles"]
    clock = Clock(args.clock or DEFAULTS["clock"])
    heights = Heights(getattr(args, "heights", None) or DEFAULTS["heights"])
    spacing = getattr(args, "spacing", None) or DEFAULTS["spacing"]
    if args.quick:
        drones, count = min(drones, 2), min(count, 4)
    check_cluster(args.cluster)
    out_dir = out_dir_for(args)
    plan = build(out_dir, drones, count, seed, args.settings or [], clock, pillars, heights, spacing)
    err_console, console = Console(stderr=True), Console()
    executor = open_executor(args.cluster, args.jobs or os.cpu_count() or 1)
    started = time.monotonic()
    try:
        by_label, _errors = run_cases(plan.cases, executor, err_console, args.run_timeout)
    finally:
        executor.close()
    wall_s = time.monotonic() - started
    rows = [_row(c, by_label[c.label]) for c in plan.cases if c.label in by_label]
    tables, images = write_outputs(out_dir, plan, rows, executor.description, drones, clock)
    console.print(tables, markup=False, highlight=False, soft_wrap=True)
    console.print(f"\n{len(rows)} runs ({plan.layout_text()}) in {wall_s:.0f} s "
                  f"({60 * len(rows) / max(wall_s, 1e-9):.1f} runs per minute) on {executor.description}",
                  markup=False, highlight=False, soft_wrap=True)
    for path in (out_dir / "montecarlo.csv", *images, out_dir / "study.md"):
        console.print(str(path), markup=False, highlight=False, soft_wrap=True)
    return 0 if len(rows) == len(plan.cases) else 1
