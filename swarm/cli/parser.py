"""The `swarm` command line. Every bad flag or value is one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from agents.flags import add_agent_arguments
from swarm.analysis import montecarlo
from swarm.analysis.executor import LOCAL, PROCESSES
from swarm.analysis.sweeps import BUILDERS
from swarm.core.choices import AgentSignal, Clock, ControlInterface, ExitCode, Heights, Layout, Viewer
from swarm.shell.args import drone_id, endpoint, non_negative_int, positive_float, positive_int, speed, vec3
from swarm.shell.runtime import UsageError

UP_DRONES = 4  # `swarm up` without --scenario: a circle swap of this many drones


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message
        raise UsageError(f"{self.prog}: {message}")


def _bind_address(text: str) -> str:
    import ipaddress

    try:
        return str(ipaddress.IPv4Address(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an IPv4 address: {text!r}") from None


def port_number(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"not a port number (1-65535): {text!r}")
    return value


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("swarm")
    except PackageNotFoundError:
        return "(not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="swarm", description="A distributed quadrotor swarm flown by one MPC per drone.")
    parser.add_argument("--version", action="version", version=f"swarm {_version()}")
    commands = parser.add_subparsers(dest="command", parser_class=_Parser, required=True, metavar="COMMAND")

    up = commands.add_parser("up", help="start a swarm: world, planner, recorder and one agent per drone")
    up.add_argument("--drones", type=positive_int, default=None, help=f"number of drones (default {UP_DRONES})")
    up.add_argument("--scenario", default=None, help="built-in scenario name or TOML file")
    up.add_argument("--layout", choices=[layout.value for layout in Layout], default=None,
                    help=f"without --scenario, where the drones start: {Layout.CIRCLE} (the default: a circle, each "
                         f"to the antipode), {Layout.SPHERE} (each through the centre to its antipode) or "
                         f"{Layout.GRID_SWAP} (two facing grids flying through each other; even --drones)")
    up.add_argument("--clock", choices=[c.value for c in Clock], default=None)
    up.add_argument("--speed", type=speed, default=None, metavar="auto|S",
                    help="realtime: fly at S (0.05..1) of real time, or auto: measure what this machine holds over "
                         "the first 2 s and fly that, slower whenever agents fall behind (default: the scenario's, 1)")
    up.add_argument("--duration", type=positive_float, default=None, help="simulated seconds to run")
    up.add_argument("--until-done", action="store_true", help="stop when every drone reached its goal")
    up.add_argument("--viewer", nargs="?", const=Viewer.NATIVE.value, choices=[v.value for v in Viewer], default=None,
                    help="also stream to a live rerun viewer: native (the default) or web (prints the URL to open)")
    up.add_argument("--run-dir", default=None, help="where to write the run (default runs/<run_id>)")
    up.add_argument("--listen", type=endpoint, default=None, help="Zenoh endpoint of the run (default: a free loopback port)")
    up.add_argument("--quiet", action="store_true", help="no live table, only the summary")

    add = commands.add_parser("add", help="add one agent to a running swarm")
    add.add_argument("--run", default=None, help="run id or run directory (default: the latest run)")
    add.add_argument("--id", type=drone_id, default=None)
    add.add_argument("--start", type=vec3, required=True)
    add.add_argument("--goal", type=vec3, required=True)

    agent = commands.add_parser("agent", help="run one agent in the foreground (e.g. from another host)")
    add_agent_arguments(agent)

    kill = commands.add_parser("kill", help="end or freeze one agent")
    kill.add_argument("id", type=drone_id)
    kill.add_argument("--run", default=None)
    kill.add_argument("--signal", choices=[s.value for s in AgentSignal], default=AgentSignal.TERM.value)

    ls = commands.add_parser("ls", help="list the processes of a run")
    ls.add_argument("--run", default=None)

    down = commands.add_parser("down", help="stop a run gracefully")
    down.add_argument("--run", default=None)

    view = commands.add_parser("view", help="open a recording in the rerun viewer")
    view.add_argument("target", nargs="?", default=None, help="run directory or .rrd file (default: latest run)")
    view.add_argument("--web", action="store_true", help="serve rerun's web viewer of it and print the URL to open")
    view.add_argument("--listen", type=_bind_address, default=None,
                      help="address the web viewer binds (default 127.0.0.1; 0.0.0.0: reachable from other hosts)")
    view.add_argument("--port", type=port_number, default=None, help="the web viewer's HTTP port (default: a free one)")

    commands.add_parser("scenarios", help="list the built-in scenarios")

    tset = commands.add_parser("terminal-set", help="the MPC's terminal set for a scenario: stability report and pictures")
    tset.add_argument("--scenario", default="regular", help="built-in scenario name or TOML file (default: %(default)s)")
    tset.add_argument("--out", default=None, help="also write PNG slices of the set around the goal here")
    tset.add_argument("--json", action="store_true", help="print the report as JSON")

    report = commands.add_parser("report", help="plots (PNG) and a short markdown report of a finished run")
    report.add_argument("run_dir", help="the run directory")
    report.add_argument("--out", default=None, help="where to write (default: RUN_DIR/report)")

    study = commands.add_parser("study", help="parameter sweeps of the paper's experiments (CSV + PNG)")
    study.add_argument("kind", choices=[*BUILDERS, montecarlo.KIND])
    study.add_argument("--out", default=None, help="output directory (default: studies/<kind>-<time>)")
    study.add_argument("--jobs", type=positive_int, default=None,
                       help="runs in parallel on a local cluster (default: cores / 2; montecarlo: cores)")
    study.add_argument("--quick", action="store_true", help="fewer, shorter runs (for tests and a first look)")
    study.add_argument("--cluster", default=None,
                       help=f"{LOCAL} (a dask LocalCluster, the default), {PROCESSES} (no dask) or a dask scheduler "
                            "address, e.g. tcp://HOST:8786")
    study.add_argument("--run-timeout", type=positive_float, default=None,
                       help="wall-clock seconds one run may take before it counts as hung (default: from its duration)")
    mc = study.add_argument_group(montecarlo.KIND)
    mc_defaults = montecarlo.DEFAULTS
    mc.add_argument("--drones", type=positive_int, default=None,
                    help=f"drones per random transition (default {mc_defaults['drones']})")
    mc.add_argument("--count", type=positive_int, default=None,
                    help=f"random transitions per setting (default {mc_defaults['count']})")
    mc.add_argument("--seed", type=non_negative_int, default=None, help=f"the study's seed (default {mc_defaults['seed']})")
    mc.add_argument("--set", dest="settings", action="append", default=None, metavar="KEY=VALUE[ KEY=VALUE...]",
                    help="one setting to compare, e.g. mpc.constraints=hard (repeat for each setting)")
    mc.add_argument("--clock", choices=[c.value for c in Clock], default=None, help=f"default {mc_defaults['clock']}")
    mc.add_argument("--obstacles", type=non_negative_int, default=None,
                    help=f"random pillars per transition (default {mc_defaults['obstacles']})")
    mc.add_argument("--heights", "--layout", dest="heights", choices=[h.value for h in Heights], default=None,
                    help=f"{Heights.SAME}: every start and goal of a run at one height; "
                         f"{Heights.MIXED}: each at its own; {Heights.ALTERNATE} (the default): "
                         "even runs one height, odd runs mixed")
    mc.add_argument("--spacing", type=positive_float, default=None, metavar="RADII",
                    help="least distance between any two starts (and any two goals), in safety radii "
                         f"(default {mc_defaults['spacing']:g})")

    bench = commands.add_parser("bench", help="benchmarks that print JSON")
    bench_kinds = bench.add_subparsers(dest="bench", parser_class=_Parser, required=True)
    mpc = bench_kinds.add_parser("mpc", help="per-step MPC update+solve time of one agent")
    mpc.add_argument("--horizon", type=positive_int, default=20)
    mpc.add_argument("--neighbours", type=non_negative_int, default=8)
    mpc.add_argument("--steps", type=positive_int, default=500)
    mpc.add_argument("--baseline", choices=["cvxpy"], default=None)
    mpc.add_argument("--baseline-samples", type=positive_int, default=40,
                     help="how many steps of the sequence the (slow) baseline is timed on")
    mpc.add_argument("--json", action="store_true", help="print only the JSON object")
    sw = bench_kinds.add_parser("swarm", help="headless lockstep swarms: real-time factor, solve times, CPU")
    sw.add_argument("--drones", default="1,4,16", help="comma-separated drone counts")
    sw.add_argument("--duration", type=positive_float, default=10.0)
    sw.add_argument("--clock", choices=[c.value for c in Clock], default=Clock.LOCKSTEP.value)
    sw.add_argument("--speed", type=speed, default=None, metavar="auto|S",
                    help="with --clock realtime: the fraction of real time to fly at, or auto (default 1)")
    sw.add_argument("--interface", default=f"{ControlInterface.MOTORS}@48,{ControlInterface.ATTITUDE}@24",
                    metavar="INTERFACE@HZ,...",
                    help="what the agents send and how often, each flown at every drone count (default %(default)s)")
    sw.add_argument("--aero", default="", metavar="on,off",
                    help="the world's aerodynamics (ground effect, drag, wakes), each flown at every drone count "
                         "(default: the scenario's, on)")
    sw.add_argument("--floor", action="store_true",
                    help="also fly each row's drones in one process pinned to one core (pilots and physics, no bus "
                         "or services): floor_rtf, and distribution_overhead = floor_rtf / real_time_factor")
    sw.add_argument("--json", action="store_true")
    sw.add_argument("--plot", default=None, metavar="FILE.png",
                    help="also write a PNG: real-time factor and CPU ms per tick per process vs drone count")
    soak = bench_kinds.add_parser("soak", help="a long run with joins, leaves, crashes and rejoins: memory over time")
    soak.add_argument("--drones", type=positive_int, default=4)
    soak.add_argument("--duration", type=positive_float, default=600.0, help="seconds to run")
    soak.add_argument("--join-every", type=positive_float, default=5.0, help="seconds between joins")
    soak.add_argument("--clock", choices=[c.value for c in Clock], default=Clock.REALTIME.value)
    soak.add_argument("--json", action="store_true")
    soak.add_argument("--plot", default=None, metavar="FILE.png", help="also write a PNG: RSS over time per process")
    return parser


def _png_path(command: str, value: str | None) -> Path | None:
    """--plot FILE.png, checked before minutes of benchmark, not after."""
    if value is None:
        return None
    plot = Path(value)
    if plot.suffix.lower() != ".png" or not plot.parent.is_dir():
        raise UsageError(f"swarm bench {command}: --plot: expected FILE.png in an existing directory, got {value!r}")
    return plot


def _progress(args):
    """Progress lines on stderr for a bench (none with --json: stdout is the JSON object alone)."""
    return None if args.json else (lambda text: print(f"... {text}", file=sys.stderr))


def _print_json(result: dict, args) -> None:
    """A bench's result on stdout: plain JSON, not the rich console (which would wrap and style it)."""
    print(json.dumps(result, indent=None if args.json else 2))


def _bench_mpc(args) -> int:
    from swarm.analysis import bench_mpc

    if args.baseline == "cvxpy":
        try:
            import cvxpy  # noqa: F401
        except ImportError:
            raise UsageError("swarm bench mpc: --baseline cvxpy needs cvxpy: pip install '.[bench]'") from None
    progress = _progress(args)
    result = bench_mpc.run(args.horizon, args.neighbours, args.steps, args.baseline, args.baseline_samples, progress)
    _print_json(result, args)
    return 0


MAX_BENCH_DRONES = 128  # largest count `swarm bench swarm --drones` takes (inclusive): 128 agents join on 2 cores


def _bench_swarm(args) -> int:
    from swarm.analysis import bench_swarm
    from swarm.core.scenario import ScenarioError, circle_swap, with_overrides

    try:
        counts = [int(x) for x in args.drones.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"swarm bench swarm: --drones: expected counts like 1,4,16, got {args.drones!r}") from None
    if not counts or min(counts) < 1 or max(counts) > MAX_BENCH_DRONES:
        raise UsageError(f"swarm bench swarm: --drones: counts must be 1..{MAX_BENCH_DRONES}, got {args.drones!r}")
    try:
        flights = bench_swarm.parse_flights(args.interface)
        for flight in flights:  # the scenario's own rule for each interface's rate, before any run
            with_overrides(circle_swap(1), interface=flight.interface, control_hz=flight.control_hz)
    except (ValueError, ScenarioError) as err:
        raise UsageError(f"swarm bench swarm: --interface: {err}") from None
    try:
        aero = bench_swarm.parse_aero(args.aero)
    except ValueError as err:
        raise UsageError(f"swarm bench swarm: --aero: {err}") from None
    plot = _png_path("swarm", args.plot)
    progress = _progress(args)
    if args.speed is not None and args.clock != Clock.REALTIME:
        raise UsageError("swarm bench swarm: --speed needs --clock realtime")
    result = bench_swarm.run(counts, args.duration, args.clock, progress, flights, aero, floor=args.floor,
                             speed=args.speed)
    if plot is not None:
        bench_swarm.plot(result["results"], plot)
    _print_json(result, args)
    return 0


MAX_SOAK_DRONES = 16


def _bench_soak(args) -> int:
    from swarm.analysis import bench_soak

    if args.drones > MAX_SOAK_DRONES:
        raise UsageError(f"swarm bench soak: --drones: at most {MAX_SOAK_DRONES}, got {args.drones}")
    if args.join_every < 2.0:
        raise UsageError(f"swarm bench soak: --join-every: at least 2 s (an agent needs time to join), got {args.join_every:g}")
    plot = _png_path("soak", args.plot)
    progress = _progress(args)
    result = bench_soak.run(args.drones, args.duration, args.join_every, args.clock, progress=progress)
    if plot is not None:
        bench_soak.plot(result, plot)
    if not args.json:
        result = {k: v for k, v in result.items() if k not in ("samples", "sample_columns")}
    _print_json(result, args)
    return 0


_BENCHES = {"mpc": _bench_mpc, "swarm": _bench_swarm, "soak": _bench_soak}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command == "bench":
            return _BENCHES[args.bench](args)
        from swarm.cli import commands

        return getattr(commands, args.command.replace("-", "_"))(args)
    except UsageError as err:
        print(str(err), file=sys.stderr)
        return ExitCode.USAGE
    except KeyboardInterrupt:
        return ExitCode.INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
