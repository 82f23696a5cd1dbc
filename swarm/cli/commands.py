"""The `swarm` subcommands other than the benchmarks. Each takes the parsed args and returns an exit status."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from swarm.core.choices import Clock, Viewer
from swarm.recording.viewer import WebViewer, rerun_executable, start_native_viewer
from swarm.shell.runtime import RUNS_DIR, RunDir, UsageError, latest_run


def _console():
    from rich.console import Console

    return Console(stderr=False)


def _resolve_scenario(args):
    from swarm.cli.parser import UP_DRONES
    from swarm.core.choices import Layout
    from swarm.core.scenario import ScenarioError, circle_swap, grid_swap, load_scenario, sphere_swap, with_overrides

    layout = getattr(args, "layout", None)
    if layout is not None and args.scenario is not None:
        raise UsageError("swarm up: --layout cannot be used with --scenario (a scenario places its own drones)")
    n_drones = args.drones or UP_DRONES
    if layout == Layout.GRID_SWAP and n_drones % 2:
        raise UsageError(f"swarm up: --drones {n_drones}: --layout {Layout.GRID_SWAP} needs an even number of drones "
                         "(two facing grids of N/2)")
    builders = {Layout.CIRCLE: circle_swap, Layout.SPHERE: sphere_swap, Layout.GRID_SWAP: grid_swap}
    try:
        if args.scenario is None:
            scenario = builders[Layout(layout or Layout.CIRCLE)](n_drones)
        else:
            scenario = load_scenario(args.scenario)
            if args.drones is not None and args.drones != len(scenario.drones):
                scenario = with_overrides(scenario, n_drones=args.drones)
        changes = {}
        if args.clock:
            changes["clock"] = args.clock
        speed = getattr(args, "speed", None)
        if speed is not None:
            if (args.clock or scenario.world.clock) != Clock.REALTIME:
                raise UsageError("swarm up: --speed needs --clock realtime (the stepped clocks wait for every answer)")
            changes["speed"] = speed
        if args.duration:
            changes["duration_s"] = args.duration
        return with_overrides(scenario, **changes) if changes else scenario
    except ScenarioError as err:
        raise UsageError(f"swarm up: {err}") from None


def up(args) -> int:
    from swarm.cli.status_table import StatusTable
    from swarm.core.choices import StopReason
    from swarm.services.supervisor import Supervisor, new_run_id

    scenario = _resolve_scenario(args)
    run_id = new_run_id()
    run_dir = RunDir(Path(args.run_dir) if args.run_dir else RUNS_DIR / run_id)
    if run_dir.info_file.exists():
        raise UsageError(f"swarm up: --run-dir {run_dir.path} already holds a run")
    console = _console()
    web = None
    viewer_url = None
    if args.viewer == Viewer.NATIVE:
        viewer_url = start_native_viewer()
    elif args.viewer == Viewer.WEB:
        run_dir.logs.mkdir(parents=True, exist_ok=True)
        web = WebViewer(log_path=run_dir.logs / "web-viewer.log")
        try:
            web.wait_ready()
        except RuntimeError as err:
            web.stop()
            raise UsageError(f"swarm up: --viewer web: {err}") from None
        viewer_url = web.proxy
        console.print(f"live web viewer: {web.url}", markup=False, highlight=False, soft_wrap=True)
    sup = Supervisor(scenario, run_dir, run_id, listen=args.listen, until_done=args.until_done,
                     duration_s=args.duration, viewer_url=viewer_url,
                     status_table=None if args.quiet else (lambda sup: StatusTable(sup, console)))

    def on_signal(signum, _frame):
        sup.interrupted = True
        sup.finish(StopReason.INTERRUPTED if signum == signal.SIGINT else StopReason.SWARM_DOWN)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    console.print(f"[bold]swarm[/] run {run_id}: {len(scenario.drones)} drones, scenario {scenario.name}, "
                  f"{scenario.world.clock} clock → {run_dir.path}")
    try:
        sup.start()
        sup.watch()
    except RuntimeError as err:
        sup.failure_reason = str(err)
        sup.finish(StopReason.STARTUP_FAILED)
    finally:
        sup.shutdown()
        for s, handler in old.items():
            signal.signal(s, handler)
        if web is not None:
            web.stop()
    summary = sup.write_summary()
    _print_summary(console, summary, run_dir)
    return sup.verdict.exit_code  # OK: it succeeded, or an open-ended run stopped by Ctrl-C or `swarm down`


def _print_summary(console, s: dict, run_dir: RunDir) -> None:
    def _breach_text(breaches: dict | None) -> str:
        if not breaches or not breaches["pair_ticks"]:
            return ""
        a, b = breaches["worst_pair"]
        return (f" · [yellow]safety radius {breaches['safety_radius_m']:g} m breached: {breaches['pair_ticks']} "
                f"pair-ticks, worst {breaches['worst_m']} m (drones {a}-{b})[/]")

    console.print()
    ok = "[green]success[/]" if s["success"] else f"[red]failed[/]: {s['reason']}"
    solve = s["solve_ms"]
    # how long the agents took to start and join, until time started (none: it never did)
    joined = "" if s.get("startup_s") is None else f" · joined in {s['startup_s']:.1f} s"
    console.print(
        f"{ok} · {s['drones']} drones{joined} · sim {s['sim_time_s']:.2f} s in {s['wall_time_s']:.2f} s "
        f"(RTF {s['real_time_factor']}) · collisions {s['collisions']} · min separation {s['min_separation_m']} m · "
        f"solve p50 {solve['p50']} ms p99 {solve['p99']} ms · QP failures {s['qp_failures']} · "
        f"deadline misses {s['deadline_misses']}{_breach_text(s.get('separation_breaches'))}")
    reached = ", ".join(f"{k}: {s['time_to_goal_s'][k]}" for k in s["reached_goal"])
    console.print(f"time to goal [s]: {reached}", markup=False)  # "[s]" is no rich style
    restarts = ", ".join(f"{r['process']} ({r['exit']})" for r in s.get("restarts", []))
    if restarts:
        console.print(f"restarted: {restarts}")
    speed = s.get("speed")
    if speed:
        changes = "; ".join(f"{c['speed']:g}x from t={c['t_s']:g} s" for c in speed["changes"])
        console.print(f"realtime speed {speed['setting']}: flew {speed['flown']}x real time"
                      + (f" ({changes})" if changes else ""), markup=False)
        if speed["admission"]:
            console.print(f"[yellow]{speed['admission']}[/]")
    late = sorted({f["id"] for f in s.get("faults", []) if f.get("kind") == "agent_late"})
    if late:
        console.print(f"[yellow]realtime: the agents of drone(s) {', '.join(map(str, late))} could not keep up on this "
                      f"machine and the world held their drones for a while; try --clock lockstep or fewer drones[/]")
    console.print(f"summary: {run_dir.summary}  recording: {' + '.join(s['recording'])}  (swarm view {run_dir.path})")


def _run_dir(run: str | None) -> RunDir:
    if run is None:
        found = latest_run()
        if found is None:
            raise UsageError(f"no run found under {RUNS_DIR}/ (start one with swarm up)")
        return found
    for candidate in (Path(run), RUNS_DIR / run):
        if (candidate / "run.json").exists():
            return RunDir(candidate)
    raise UsageError(f"--run: no run {run!r} (neither a run directory nor a run id under {RUNS_DIR}/)")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return True


def _proc_state(pid: int) -> str:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return {"T": "stopped", "t": "stopped", "Z": "dead"}.get(fields[0], "running")
    except (OSError, IndexError):
        return "running" if _pid_alive(pid) else "dead"


def add(args) -> int:
    from swarm.core.choices import EventKind
    from swarm.protocol import access, keys, wire
    from swarm.protocol.bus import Bus
    from swarm.services.supervisor import agent_command, spawn
    from swarm.shell.process import login_config

    rd = _run_dir(args.run)
    info = rd.read_info()
    if not info or not _pid_alive(int(info.get("supervisor_pid", -1))):
        raise UsageError(f"swarm add: run {rd.path} is not running")
    used = {p["id"] for p in rd.processes() if p.get("role") == "agent"}
    drone_id = args.id if args.id is not None else next(i for i in range(1000) if i not in used)
    joined = threading.Event()
    with Bus(login_config(rd, access.SUPERVISOR, info["endpoint"]), name="swarm-add") as bus:
        def on_event(_key, payload):
            try:
                ev = wire.Event.unpack(payload)
            except wire.WireError:
                return
            if ev.drone_id == drone_id and ev.kind in (EventKind.JOIN, EventKind.REJOIN):
                joined.set()

        bus.subscribe(keys.events(info["run_id"]), on_event)
        name = f"agent-{drone_id}"
        proc = spawn(name, agent_command(info["endpoint"], info["run_id"], drone_id, args.start, args.goal, rd.path),
                     rd.log_file(name))
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not joined.is_set():
            if proc.poll() is not None:
                tail = rd.log_file(name).read_text().strip().splitlines()[-1:] if rd.log_file(name).exists() else []
                raise UsageError(f"swarm add: agent {drone_id} did not join: {tail[0] if tail else 'it exited'}")
            joined.wait(0.05)
    if not joined.is_set():
        raise UsageError(f"swarm add: agent {drone_id} did not join within 30 s (see {rd.log_file(name)})")
    print(f"drone {drone_id} joined run {info['run_id']} (pid {proc.pid}, log {rd.log_file(name)})")
    return 0


def agent(args) -> int:
    from agents.node import run as run_agent

    return run_agent(args)


def kill(args) -> int:
    rd = _run_dir(args.run)
    procs = [p for p in rd.processes() if p.get("role") == "agent" and p.get("id") == args.id]
    if not procs or not _pid_alive(procs[-1]["pid"]):
        raise UsageError(f"swarm kill: no live agent {args.id} in run {rd.path}")
    pid = procs[-1]["pid"]
    sent_unix_s = time.time()  # before the signal: detection latency is measured from here
    os.kill(pid, getattr(signal, f"SIG{args.signal}"))
    rd.record_signal(args.id, args.signal, pid, sent_unix_s)
    print(f"sent SIG{args.signal} to agent {args.id} (pid {pid})")
    return 0


def ls(args) -> int:
    rd = _run_dir(args.run)
    from rich.table import Table

    table = Table(title=f"run {rd.run_id} ({rd.path})")
    for col in ("role", "id", "pid", "host", "state"):
        table.add_column(col)
    processes = sorted(rd.processes(), key=_process_order)
    for p in processes:
        table.add_row(p.get("role", "?"), "" if p.get("id") is None else str(p["id"]), str(p.get("pid")),
                      p.get("host", ""), _proc_state(int(p.get("pid", -1))))
    # the drones the world flies for agents this run did not start (another host, a program of one's own)
    registered = {(p.get("id"), p.get("pid")) for p in processes if p.get("role") == "agent"}
    for drone in sorted(_roster(rd), key=lambda d: d.get("id") if isinstance(d.get("id"), int) else -1):
        if (drone.get("id"), drone.get("pid")) not in registered and drone.get("agent_alive"):
            table.add_row("agent (outside)", str(drone.get("id")), str(drone.get("pid")), str(drone.get("host", "")),
                          f"joined at tick {drone.get('joined_tick')}")
    _console().print(table)
    return 0


def _process_order(p: dict) -> tuple:
    """Services first, then agents by drone id as a number (agent-2 before agent-10)."""
    drone_id = p.get("id")
    return (p.get("role") == "agent", drone_id if isinstance(drone_id, int) else -1, str(p.get("role")))


def _roster(rd: RunDir) -> list[dict]:
    try:
        roster = json.loads(rd.roster.read_text())
    except (OSError, ValueError):
        return []
    return [d for d in roster if isinstance(d, dict)] if isinstance(roster, list) else []


def down(args) -> int:
    rd = _run_dir(args.run)
    info = rd.read_info() or {}
    pid = int(info.get("supervisor_pid", -1))
    if pid <= 0 or not _pid_alive(pid):
        raise UsageError(f"swarm down: run {rd.path} is not running")
    os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + 30.0
    while _pid_alive(pid) and _proc_state(pid) != "dead" and time.monotonic() < deadline:
        time.sleep(0.1)
    print(f"run {rd.run_id} stopped" if not _pid_alive(pid) or _proc_state(pid) == "dead" else
          f"run {rd.run_id} is still stopping")
    return 0


def view(args) -> int:
    if (args.listen or args.port) and not args.web:
        raise UsageError("swarm view: --listen and --port are for --web")
    if args.target is None:
        rd = latest_run()
        if rd is None:
            raise UsageError(f"swarm view: no run found under {RUNS_DIR}/")
        target = rd.path
    else:
        target = Path(args.target)
    paths = RunDir(target).recording_parts() if target.is_dir() else [target]
    if not paths or not paths[0].exists():
        raise UsageError(f"swarm view: no recording at {paths[0] if paths else RunDir(target).recording}")
    if args.web:
        return _serve_web(paths, args.listen, args.port)
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UsageError(f"swarm view: no display here (DISPLAY and WAYLAND_DISPLAY are unset); serve it to a "
                         f"browser with `swarm view --web {target}`, or run `swarm report`")
    # the parts of a restarted recorder merge: one recording id
    return subprocess.call([rerun_executable(), *map(str, paths)])


def _serve_web(paths: list[Path], listen: str | None, port: int | None) -> int:
    """`swarm view --web`: rerun's web viewer of these recordings until Ctrl-C or SIGTERM (then nothing is
    left: the server runs in a session of its own, which a signal to this process alone never reached)."""

    def on_term(_signum, _frame):
        raise KeyboardInterrupt

    old_term = signal.signal(signal.SIGTERM, on_term)
    web = WebViewer(paths, bind=listen or "127.0.0.1", web_port=port)
    try:
        web.wait_ready()
        _console().print(f"serving {' + '.join(map(str, paths))}\nopen {web.url}\n(Ctrl-C stops)", markup=False,
                         highlight=False, soft_wrap=True)
        code = web.wait()
        return 0 if code == 0 else 1
    except RuntimeError as err:
        raise UsageError(f"swarm view --web: {err}") from None
    except KeyboardInterrupt:
        return 0  # Ctrl-C (or a TERM) is how a server is stopped
    finally:
        web.stop()
        signal.signal(signal.SIGTERM, old_term)


def scenarios(args) -> int:
    from swarm.core.scenario import builtin_scenarios

    for name, description in builtin_scenarios().items():
        print(f"{name:16s} {description}")
    return 0


def report(args) -> int:
    from swarm.analysis import report as report_module

    return report_module.main(args)


def study(args) -> int:
    """`swarm study KIND`: montecarlo's random transitions, or one of the sweeps."""
    from swarm.analysis import montecarlo

    if args.kind == montecarlo.KIND:
        return montecarlo.main(args)
    for flag in ("heights", "spacing"):  # montecarlo's newer flags (swarm.analysis.study refuses the older ones)
        if getattr(args, flag, None) is not None:
            raise UsageError(f"swarm study {args.kind}: --{flag} is for swarm study montecarlo")
    from swarm.analysis import study as sweep_runner

    return sweep_runner.main(args)


def terminal_set(args) -> int:
    """`swarm terminal-set`: the terminal set of the scenario's first drone's pilot (model, weights,
    limits), its stability report, and with --out PNG slices of it around the goal."""
    from swarm.core.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as err:
        raise UsageError(f"swarm terminal-set: {err}") from None
    out = Path(args.out) if args.out else None
    if out is not None and out.exists() and not out.is_dir():
        raise UsageError(f"swarm terminal-set: --out {out} is a file, not a directory")
    from swarm.analysis.terminal_set import describe, draw_slices

    report = describe(scenario)
    pictures = draw_slices(scenario, out) if out is not None else []
    report["pictures"] = [str(p) for p in pictures]
    if args.json:  # plain JSON on stdout, as the benches print theirs (the console would wrap it)
        print(json.dumps(report, indent=2))
    else:
        _print_terminal_report(report)
    return 0


def _print_terminal_report(report: dict) -> None:
    stability = report["stability"]
    lines = [f"terminal set of scenario {report['scenario']} ({report['interface']}, {report['control_hz']:g} Hz, "
             f"horizon {report['horizon']}): {report['rows']} rows ({report['rows_before_pruning']} before removing "
             f"redundant ones), converged after {report['iterations']} steps",
             "extent around the goal (deviation, ±): " + ", ".join(f"{k} {v:.3g}" for k, v in report["extent"].items()),
             f"closed loop spectral radius {stability['closed_loop_spectral_radius']:.4f}; P eigenvalues "
             f"{stability['p_min_eigenvalue']:.4g}..{stability['p_max_eigenvalue']:.4g}; Q min eigenvalue "
             f"{stability['q_min_eigenvalue']:.4g}",
             f"sampled ({stability['samples']} points): invariant {stability['invariant']}, admissible "
             f"{stability['admissible']}, Lyapunov decrease margin {stability['lyapunov_margin']:.3g} (<= 0 holds)",
             f"stable: {stability['ok']}"]
    lines += [f"picture: {p}" for p in report["pictures"]]
    _console().print("\n".join(lines), markup=False, highlight=False)
