"""`swarm bench swarm`: headless swarms of several sizes; real-time factor, solve times, CPU and memory,
for each interface and control rate asked for (motor commands at 48 Hz and attitude setpoints at 24 Hz
by default).

`cpu_s` and `rss_mb` are each process's totals (start-up included) from /proc/<pid>/stat and status.
`cpu_ms_per_tick` is the CPU time (user + system, all threads) each process spent while the world
ticked, divided by the ticks stepped meanwhile: from the first tick the supervisor saw to the end of
the run, so imports and joins do not count. Children are read from /proc/<pid>/task/*/schedstat
(nanoseconds), the supervisor (this process) from `time.process_time()`. `plot` draws the rows.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm.analysis.floor import measure_in_own_process
from swarm.core.choices import ControlInterface
from swarm.core.scenario import circle_swap, to_toml, with_overrides
from swarm.recording.reader import entity_paths
from swarm.services.supervisor import Supervisor, new_run_id
from swarm.shell.runtime import RunDir

CPU_PROCESSES = ("world", "agent_p50", "agent_p99", "supervisor", "recorder", "planner")  # cpu_ms_per_tick keys


def thread_cpu_ns(pid: int) -> dict[int, int]:
    """CPU time (ns, user + system) of each live thread of a process; empty if it is gone."""
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return {}
    out = {}
    for tid in tids:
        try:
            out[int(tid)] = int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue  # a thread that just ended
    return out


@dataclass
class CpuSample:
    """The CPU of every process of a run at one world tick: the supervisor's own, and each child's per thread."""

    tick: int
    supervisor_s: float
    children: dict[str, dict[int, int]]  # name -> thread id -> ns


def sample(sup: Supervisor, children_first: bool) -> CpuSample:
    """The CPU of every process of the run now (reading /proc is left out of the supervisor's share)."""
    with sup.view.lock:
        tick = sup.view.tick
    if not children_first:
        own = time.process_time()
    children = {child.name: thread_cpu_ns(child.popen.pid) for child in sup.children}
    if children_first:
        own = time.process_time()
    return CpuSample(tick, own, children)


class TickingProbe:
    """Plugged into Supervisor.watch() as its status table: takes the CPU sample at the first tick seen."""

    def __init__(self, sup: Supervisor):
        self.sup = sup
        self.start: CpuSample | None = None

    def refresh(self) -> None:
        if self.start is None and self.sup.view.tick >= 0:
            self.start = sample(self.sup, children_first=True)

    def close(self) -> None:
        pass


def cpu_ms_per_tick(start: CpuSample | None, end: CpuSample) -> tuple[dict, int]:
    """({world, agent_p50, agent_p99, supervisor, recorder, planner}, ticks) between two samples."""
    ticks = 0 if start is None else end.tick - start.tick
    if start is None or ticks <= 0:
        return dict.fromkeys(CPU_PROCESSES), max(ticks, 0)

    def per_tick_ms(name: str) -> float | None:
        before, after = start.children.get(name), end.children.get(name)
        if not before or not after:
            return None  # not running at one of the samples
        ns = sum(t - before.get(tid, 0) for tid, t in after.items())  # a new thread counts from 0
        return ns / 1e6 / ticks

    agents = [v for name in end.children if name.startswith("agent") and (v := per_tick_ms(name)) is not None]
    values = {
        "world": per_tick_ms("world"),
        "agent_p50": float(np.percentile(agents, 50)) if agents else None,
        "agent_p99": float(np.percentile(agents, 99)) if agents else None,
        "supervisor": (end.supervisor_s - start.supervisor_s) * 1e3 / ticks,
        "recorder": per_tick_ms("recorder"),
        "planner": per_tick_ms("planner"),
    }
    return {k: None if v is None else round(v, 4) for k, v in values.items()}, ticks


@dataclass(frozen=True)
class Flight:
    """What the agents send (`[mpc] interface`) and how often (`[world] control_hz`)."""

    interface: ControlInterface
    control_hz: int

    @property
    def label(self) -> str:
        return f"{self.interface}@{self.control_hz}"


DEFAULT_FLIGHTS = (Flight(ControlInterface.MOTORS, 48), Flight(ControlInterface.ATTITUDE, 24))


def parse_flights(text: str) -> list[Flight]:
    """"motors@48,attitude@24" -> Flights (ValueError naming the bad item; each rate is checked
    against its interface by the scenario when it is built)."""
    flights = []
    for item in (part.strip() for part in text.split(",")):
        name, _, hz = item.partition("@")
        if name not in set(ControlInterface) or not hz.isdigit() or int(hz) < 1:
            raise ValueError(f"expected INTERFACE@HZ with INTERFACE one of {', '.join(ControlInterface)}, got {item!r}")
        flights.append(Flight(ControlInterface(name), int(hz)))
    if not flights:
        raise ValueError("no interface given")
    return flights


def parse_aero(text: str) -> list[bool | None]:
    """"on,off" -> [True, False]; "" -> [None] (the scenario's default). ValueError naming a bad item."""
    choices = {"on": True, "off": False}
    items = [part.strip() for part in text.split(",") if part.strip()]
    bad = [item for item in items if item not in choices]
    if bad:
        raise ValueError(f"expected on and/or off, comma-separated, got {bad[0]!r}")
    return [choices[item] for item in items] or [None]


def run_one(n_drones: int, duration_s: float, clock: str, root: Path, flight: Flight = DEFAULT_FLIGHTS[0],
            aero: bool | None = None, floor: bool = False, speed: float | str | None = None) -> dict:
    """aero: the world's aerodynamics on or off (None: the scenario's default); floor: also fly the same
    drones in one process on one core (swarm.analysis.floor) and add floor_* and distribution_overhead;
    speed: a realtime clock's (None: the scenario's, 1)."""
    scenario = with_overrides(circle_swap(n_drones), clock=clock, duration_s=duration_s,
                              interface=flight.interface, control_hz=flight.control_hz, aero=aero, speed=speed)
    run_id = new_run_id()
    probe: TickingProbe | None = None

    def make_probe(sup: Supervisor) -> TickingProbe:
        nonlocal probe
        probe = TickingProbe(sup)
        return probe

    run_dir = RunDir(root / run_id)
    sup = Supervisor(scenario, run_dir, run_id, duration_s=duration_s, status_table=make_probe)
    try:
        sup.start()
        sup.watch()
        end = sample(sup, children_first=False)
        usage = sup.process_usage()
    finally:
        sup.shutdown()
    s = sup.write_summary()
    per_tick, cpu_ticks = cpu_ms_per_tick(probe.start if probe else None, end)
    agents = [u for name, u in usage.items() if name.startswith("agent")]
    ticks = max(1, round(s["sim_time_s"] * scenario.world.control_hz))
    parts = run_dir.recording_parts()
    recording_bytes = sum(p.stat().st_size for p in parts if p.exists())
    row = {
        "drones": n_drones,
        "interface": str(flight.interface),
        "control_hz": flight.control_hz,
        "aero": scenario.world.aero,
        "clock": clock,
        "sim_time_s": s["sim_time_s"],
        "wall_time_s": s["wall_time_s"],
        "real_time_factor": s["real_time_factor"],
        "solve_ms": {"p50": s["solve_ms"]["p50"], "p99": s["solve_ms"]["p99"]},
        # the share of answered ticks flown on the last plan without a solve (agents.control.coast)
        "coasted_share": round(s["coasted_ticks"] / s["plans"], 3) if s.get("plans") else None,
        "deadline_misses": s["deadline_misses"],
        "speed": s.get("speed"),  # realtime: the speed flown and its changes (world.pace)
        "deadline_miss_rate": round(s["deadline_misses"] / (ticks * n_drones), 5) if s["deadline_misses"] is not None else None,
        "collisions": s["collisions"],
        "min_separation_m": s["min_separation_m"],
        "cpu_s": {
            "world": round(usage.get("world", {}).get("cpu_s", float("nan")), 3),
            "recorder": round(usage.get("recorder", {}).get("cpu_s", float("nan")), 3),
            "agents_mean": round(float(np.mean([a["cpu_s"] for a in agents])), 3) if agents else None,
        },
        "cpu_ms_per_tick": per_tick,
        # the recording: its size per drone and simulated second, and how many entities the viewer gets
        "recording_kb_per_drone_s": round(recording_bytes / 1024 / (n_drones * max(s["sim_time_s"], 1e-9)), 2),
        "recording_entities": len(entity_paths(parts[0])) if parts and parts[0].exists() else None,
        "cpu_ticks": cpu_ticks,  # the ticks cpu_ms_per_tick is measured over
        "rss_mb": {
            "world": round(usage.get("world", {}).get("rss_mb", float("nan")), 1),
            "agents_max": round(max(a["rss_mb"] for a in agents), 1) if agents else None,
        },
    }
    if floor:
        row.update(measure_in_own_process(to_toml(scenario), duration_s))
        rtf = row["real_time_factor"]
        # what one process per drone, the bus and the services cost: under 1, the swarm beats the floor
        row["distribution_overhead"] = round(row["floor_rtf"] / rtf, 3) if rtf else None
    return row


def run(counts: list[int], duration_s: float, clock: str = "lockstep", progress=None,
        flights: tuple[Flight, ...] | list[Flight] = DEFAULT_FLIGHTS, aero: list[bool | None] | None = None,
        floor: bool = False, speed: float | str | None = None) -> dict:
    results = []
    with tempfile.TemporaryDirectory(prefix="swarm-bench-") as tmp:
        for flight in flights:
            for with_aero in aero or [None]:
                for n in counts:
                    if progress:
                        said = "" if with_aero is None else f", aero {'on' if with_aero else 'off'}"
                        progress(f"{n} drones, {flight.label}{said}, {duration_s:g} s simulated, {clock}")
                    results.append(run_one(n, duration_s, clock, Path(tmp), flight, with_aero, floor, speed))
    return {"results": results}


def _series(row: dict, with_aero: bool) -> str:
    """A result row's line in the plot: its interface and rate (and its aerodynamics, with_aero)."""
    label = f"{row.get('interface', 'motors')}@{row.get('control_hz', 48)}"
    return label + (f", aero {'on' if row.get('aero') else 'off'}" if with_aero else "")


def plot(results: list[dict], path: Path) -> Path:
    """Two log-log panels over the drone count: the real-time factor; CPU ms per tick of each process."""
    from matplotlib.figure import Figure  # the object API: Agg canvas, no pyplot, no display
    from matplotlib.ticker import FuncFormatter

    drones = np.array(sorted({r["drones"] for r in results}), float)
    fig = Figure(figsize=(11.0, 4.5), dpi=110, layout="constrained")
    rtf_ax, cpu_ax = fig.subplots(1, 2)
    with_aero = len({r.get("aero") for r in results}) > 1  # both flown
    labels = list(dict.fromkeys(_series(r, with_aero) for r in results))
    styles = ("-", "--", ":", "-.")
    for label, style in zip(labels, styles * len(labels)):
        rows = [r for r in results if _series(r, with_aero) == label]
        x = np.array([r["drones"] for r in rows], float)
        rtf = np.array([np.nan if r["real_time_factor"] is None else r["real_time_factor"] for r in rows], float)
        rtf_ax.plot(x, rtf, "o" + style, color="black", label=label)
        cpu_ax.set_prop_cycle(None)
        for name in CPU_PROCESSES:
            values = np.array([np.nan if (v := r["cpu_ms_per_tick"].get(name)) is None or v <= 0 else v for r in rows],
                              float)
            if np.isfinite(values).any():
                cpu_ax.plot(x, values, "o" + style, label=f"{name.replace('_', ' ')} ({label})")
    rtf_ax.axhline(1.0, color="grey", lw=0.8, ls="--")
    rtf_ax.set(xscale="log", yscale="log", xlabel="drones", ylabel="real-time factor (sim s / wall s)",
               title=f"real-time factor ({results[0]['clock'] if results else ''})")
    rtf_ax.legend(fontsize=8)
    cpu_ax.set(xscale="log", yscale="log", xlabel="drones", ylabel="CPU per tick [ms]",
               title="CPU per control tick per process")
    cpu_ax.legend(fontsize=8)
    plain = FuncFormatter(lambda v, _pos: f"{v:g}")
    two_five = FuncFormatter(lambda v, _pos: f"{v:g}" if v > 0 and round(v / 10 ** np.floor(np.log10(v))) in (2, 5) else "")
    for ax in (rtf_ax, cpu_ax):
        ax.set_xticks(drones, [str(int(n)) for n in drones])
        ax.set_xticks([], minor=True)
        ax.yaxis.set_major_formatter(plain)
        ax.yaxis.set_minor_formatter(two_five)
        ax.grid(True, which="both", alpha=0.3)
    path = Path(path)
    fig.savefig(path, format="png")
    return path
