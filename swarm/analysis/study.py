"""`swarm study {horizon,weights,penalty,constraints,interface,controllers,downwash}`: the paper's parameter
sweeps (section V), the comparison of the two control interfaces, of the controllers and of the wake
models, each setting flown headless through the real system (world, planner, recorder and one agent
process per drone, started by `swarm.services.supervisor.Supervisor` as `swarm up` does). This module
runs one: it builds the sweep (swarm.analysis.sweeps), flies its cases (swarm.analysis.cases), and writes
its tables (swarm.analysis.tables) and figures (swarm.analysis.figures). `swarm study montecarlo` is
swarm.analysis.montecarlo's.

Every study writes into `--out` (default `studies/<kind>-<time>`): `<kind>.csv` (comment lines
starting with `#` say what was run and define every derived column), PNG figures, `study.md` (the
table, the definitions and the figures) and `runs/<label>/` (each setting's full run directory; open
one with `swarm report` or `swarm view`). Settings run in a process pool (`--jobs`, default half the
cores; swarm.analysis.cases says why the horizon study is best run with `--jobs 1`).
"""

from __future__ import annotations

from pathlib import Path

from swarm.analysis.cases import default_jobs, out_dir_for, run_cases
from swarm.analysis.executor import check_cluster, open_executor
from swarm.analysis.figures import PLOTTERS
from swarm.analysis.sweeps import BUILDERS, DERIVED, Study
from swarm.analysis.tables import write_csv, write_markdown
from swarm.shell.runtime import UsageError

MONTECARLO_FLAGS = ("drones", "count", "seed", "settings", "clock", "obstacles")  # montecarlo's flags, which a sweep refuses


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
    """`swarm study SWEEP [--out DIR] [--jobs N] [--quick] [--cluster ...]`: 0 when every setting ran (whatever its outcome)."""
    from rich.console import Console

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
