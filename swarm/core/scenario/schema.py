"""The scenario schema: the frozen dataclasses a scenario file fills, and their validation.

`scenario_from_dict` checks a dict shaped like the TOML file and builds a `Scenario`; every problem is a
`ScenarioError` whose message is one line naming the source and the offending key path, e.g.
``scenario swap4.toml: mpc.horizon: must be an integer in [1, 400], got 0``. `scenario_to_dict` is its
inverse and `validate_scenario` re-checks a hand-built Scenario. Reading and writing files lives in
swarm.core.scenario.files, the built-in layouts and overrides in swarm.core.scenario.builders.

Units: metres, seconds, radians. TOML keys are exactly the dataclass field names.
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.core.choices import (
    SIGNAL_FAULTS,
    Clock,
    ConstraintMode,
    ControlInterface,
    FaultKind,
    FaultLink,
    MpcController,
    ObstacleKind,
    PlannerAlgorithm,
)
from swarm.core.geometry import SIZE_LENGTHS, SIZE_MEANINGS, Obstacle, Vec3
from swarm.core.lqr import PAPER_Q_OTHER, PAPER_Q_POSITION, PAPER_R_INPUT
from swarm.core.vehicle import PHYSICS_HZ

Bounds = tuple[Vec3, Vec3]

DEFAULT_BOUNDS: Bounds = ((-2.0, -2.0, 0.0), (2.0, 2.0, 2.5))
MAX_DRONE_ID = 999
MAX_FAULT_DELAY_MS = 10_000.0
# Every predicted position of a drone's MPC stays this far above the floor of world.bounds (the ground):
# a dive to dodge a neighbour, flown late on a loaded machine, otherwise ends on the ground.
FLOOR_CLEARANCE_M = 0.25
# [world] speed: a realtime clock runs at this fraction of real time, or finds the one the machine holds
SPEED_AUTO = "auto"
MIN_SPEED = 0.05  # slower than this is no longer realtime flight: use a stepped clock


class ScenarioError(ValueError):
    """A scenario that cannot be loaded or is invalid. `str()` is one line: source, key path, reason."""

    def __init__(self, source: str, key_path: str, reason: str) -> None:
        self.source, self.key_path, self.reason = source, key_path, reason
        parts = [f"scenario {source}"] + ([key_path] if key_path else []) + [reason]
        super().__init__(" ".join(": ".join(parts).split()))


# ---------------------------------------------------------------------------------------------------
# Dataclasses
# ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WorldConfig:
    """The simulated world: step rates, clock mode, run length, flight volume, obstacles, aerodynamics."""

    physics_hz: int = PHYSICS_HZ
    """Physics steps per second (PyBullet, and the drones' attitude loops)."""
    control_hz: int = 24
    """Control ticks per second: each agent answers every one."""
    clock: Clock = Clock.LOCKSTEP
    """lockstep, pipelined or realtime (swarm.core.choices.Clock)."""
    # realtime: a tick every control_dt_s / speed of wall time; "auto" measures the swarm's tick cost
    # over the first seconds and flies at what the machine holds (world.pace); stepped clocks ignore it
    speed: float | str = 1.0
    """The realtime clock's fraction of real time (MIN_SPEED..1), or "auto"."""
    duration_s: float | None = None
    """Sim time after which the run stops, None: until stopped (or done)."""
    bounds: Bounds = DEFAULT_BOUNDS
    """The flight volume ((x, y, z) lower, upper) in m; its floor is the ground."""
    obstacles: tuple[Obstacle, ...] = ()
    """Boxes, spheres and cylinders in the volume."""
    # ground effect, rotor drag and the drones' wakes (world.aero); off, the plant the paper flew
    aero: bool = True
    """Ground effect, rotor drag and wakes in the physics."""
    # the world's wakes push this many times what the wake model (swarm.core.wake) says, while the
    # agents still predict them with the model: a real wake is turbulent and matches no mean model
    wake_strength: float = 1.0
    """The world's wakes as a multiple of the wake model's."""

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics_hz

    @property
    def auto_speed(self) -> bool:
        """Whether the realtime clock finds its own speed."""
        return self.speed == SPEED_AUTO

    @property
    def start_speed(self) -> float:
        """The realtime clock's speed at the start (1 for "auto", which measures before it chooses)."""
        return 1.0 if self.auto_speed else float(self.speed)

    @property
    def control_dt_s(self) -> float:
        return 1.0 / self.control_hz

    @property
    def physics_steps_per_control(self) -> int:
        return self.physics_hz // self.control_hz

    @property
    def flight_floor_m(self) -> float:
        """The lowest height (m) a drone's MPC plans for: the bounds' floor plus FLOOR_CLEARANCE_M."""
        return self.bounds[0][2] + FLOOR_CLEARANCE_M

    def contains(self, point_m: Vec3) -> bool:
        """True if the point lies inside the bounds (faces included)."""
        lower, upper = self.bounds
        return all(lo <= p <= hi for p, lo, hi in zip(point_m, lower, upper))


@dataclass(frozen=True)
class MpcConfig:
    """Each agent's MPC: horizon (steps), collision-constraint mode and margins, cost weights."""

    horizon: int = 20
    """Prediction steps N."""
    constraints: ConstraintMode = ConstraintMode.SOFT
    """How the separating planes enter the MPC: soft, hard or none."""
    safety_radius_m: float = 0.2
    """The distance drones keep, centre to centre (m)."""
    # the safety region's vertical over its horizontal semi-axis; None: from the wake model with [world]
    # aero (swarm.core.wake.wake_vertical_scale), else 1 (a ball)
    vertical_scale: float | None = None
    """The safety region's vertical over horizontal semi-axis, None: from the wakes."""
    slack_weight: float = 5e4
    """The cost of leaning into a plane (per m²)."""
    # planes against up to this many neighbours, those whose predicted paths come nearest over the
    # horizon (agents.control.planes; slots cost solver time): 8 kept a 32-drone and a 64-drone swap
    # through one point 0.21 m apart in-process, where 32 slots by distance now kept 32 drones but not 64
    max_neighbours: int = 8
    """Neighbour slots of each drone's QP."""
    q_position: float = PAPER_Q_POSITION
    """The position weight of Q."""
    q_other: float = PAPER_Q_OTHER
    """The weight of every other state in Q."""
    r_input: float = PAPER_R_INPUT
    """The input weight R."""
    # motor speeds (the paper's), or setpoints for the drone's own attitude loop (swarm.core.attitude)
    interface: ControlInterface = ControlInterface.ATTITUDE
    """What the agents command: attitude setpoints or motor speeds."""
    controller: MpcController = MpcController.OUTPUT
    """The output MPC with target selection, or the paper's regular MPC."""
    # the computed terminal set (agents.control.terminal_set) as hard constraints on the last stage
    terminal_set: bool = False
    """The computed terminal set as hard constraints on the last stage."""
    # the pilot's disturbance observer (offset-free tracking of a constant force, e.g. a wrong mass)
    observer: bool = True
    """The disturbance observer (offset-free tracking)."""
    # with [world] aero: predict the neighbours' wakes over the horizon (agents.control.wake)
    predict_wakes: bool = True
    """Predict the neighbours' wakes (with [world] aero)."""
    # a tick whose drone flies its last plan as predicted, tracks its reference and has its planes clear
    # flies that plan on without a solve, at most this many in a row (agents.control.coast); 0: solve
    # every tick
    coast_ticks: int = 2
    """Ticks in a row an agent may fly its last plan on without a solve; 0: solve every tick."""


# The slowest control rate each interface flies: motor commands close the attitude through the bus
# (at 24 Hz the hover model's MPC cannot hold a Crazyflie level), setpoints only the position.
MIN_CONTROL_HZ = {ControlInterface.MOTORS: 48, ControlInterface.ATTITUDE: 10}


@dataclass(frozen=True)
class PlannerConfig:
    """The global path planner that feeds the MPC its reference."""

    algorithm: PlannerAlgorithm = PlannerAlgorithm.STRAIGHT
    """straight, astar, rrtstar or spacetime-astar."""
    resolution_m: float = 0.05
    """The planners' voxel size (m)."""
    max_speed_mps: float = 0.8
    """The speed paths are timed for, and the pilots' cruise speed."""


@dataclass(frozen=True)
class DroneSpec:
    """One drone: id, start and goal positions, and optionally the world's true mass (model mismatch)."""

    id: int
    """The drone's id (0..MAX_DRONE_ID), its agent's too."""
    start: Vec3
    """Where it spawns (m)."""
    goal: Vec3
    """Where it flies to (m)."""
    mass_kg: float | None = None
    """The world's true mass, None: the model's (a mismatch the observer must learn)."""


@dataclass(frozen=True)
class FaultSpec:
    """A fault injected at sim time `at_s` (`[[faults]]`).

    kill / stop / resume: the supervisor sends SIGKILL / SIGSTOP / SIGCONT to drone_id's agent; a stop
    with duration_s resumes by itself after that long. drop / delay: the world makes one link of
    drone_id (every drone if absent) lossy for duration_s (to the end if absent): a drop loses
    `fraction` of its messages and delays the rest by delay_ms (default 0), a delay delays every one by
    delay_ms. key: "states" (what the agent hears), "commands" (its motor commands), "plans" (its
    predicted trajectory, relayed to the others).
    """

    at_s: float
    kind: FaultKind
    drone_id: int | None = None
    key: FaultLink | None = None
    fraction: float | None = None
    delay_ms: float | None = None
    duration_s: float | None = None

    def active(self, sim_time_s: float) -> bool:
        """Whether a drop/delay fault holds at this sim time."""
        end_s = math.inf if self.duration_s is None else self.at_s + self.duration_s
        return self.at_s <= sim_time_s < end_s

    def applies_to(self, drone_id: int) -> bool:
        return self.drone_id is None or self.drone_id == drone_id


@dataclass(frozen=True)
class Scenario:
    """A complete experiment description."""

    name: str
    description: str = ""
    world: WorldConfig = WorldConfig()
    mpc: MpcConfig = MpcConfig()
    planner: PlannerConfig = PlannerConfig()
    drones: tuple[DroneSpec, ...] = ()
    faults: tuple[FaultSpec, ...] = ()

    @property
    def drone_ids(self) -> tuple[int, ...]:
        return tuple(d.id for d in self.drones)

    def drone(self, drone_id: int) -> DroneSpec:
        """The drone with this id (KeyError if absent)."""
        for spec in self.drones:
            if spec.id == drone_id:
                return spec
        raise KeyError(drone_id)


# ---------------------------------------------------------------------------------------------------
# Value checking
# ---------------------------------------------------------------------------------------------------


class _Invalid(Exception):
    """Internal: a bad value at key_path; turned into a ScenarioError once the source is known."""

    def __init__(self, key_path: str, reason: str) -> None:
        super().__init__(key_path, reason)
        self.key_path, self.reason = key_path, reason


@dataclass(frozen=True)
class _Range:
    """A closed (or left-open) numeric interval; hi=None means unbounded above."""

    lo: float
    hi: float | None = None
    lo_open: bool = False

    def contains(self, x: float) -> bool:
        above = x > self.lo if self.lo_open else x >= self.lo
        return above and (self.hi is None or x <= self.hi)

    def __str__(self) -> str:
        if self.hi is None:
            return f"{'>' if self.lo_open else '>='} {_num(self.lo)}"
        return f"in {'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}]"


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e6 else f"{x:g}"


def _show(value: Any, limit: int = 60) -> str:
    """A value as the user wrote it (TOML-ish), shortened to one line."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, str):
        text = json.dumps(value, ensure_ascii=False)
    elif isinstance(value, (int, float)):
        text = repr(value)
    elif isinstance(value, (list, tuple)):
        text = "[" + ", ".join(_show(v, limit) for v in value) + "]"
    elif isinstance(value, Mapping):
        text = "a table"
    else:
        text = f"a {type(value).__name__}"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _finite_float(value: Any) -> float | None:
    """The value as a float if it is a finite int or float (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        number = float(value)
    except OverflowError:
        return None
    return number if math.isfinite(number) else None


def _check_int(value: Any, path: str, bounds: _Range) -> int:
    if not (isinstance(value, int) and not isinstance(value, bool)) or not bounds.contains(value):
        raise _Invalid(path, f"must be an integer {bounds}, got {_show(value)}")
    return value


def _check_float(value: Any, path: str, bounds: _Range) -> float:
    number = _finite_float(value)
    if number is None or not bounds.contains(number):
        raise _Invalid(path, f"must be a finite number {bounds}, got {_show(value)}")
    return number


def _check_floats(value: Any, path: str, length: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != length:
        count = f"{length} number{'s' if length != 1 else ''}"
        raise _Invalid(path, f"must be {what} ({count}), got {_show(value)}")
    numbers = tuple(_finite_float(item) for item in value)
    for i, (item, number) in enumerate(zip(value, numbers)):
        if number is None:
            raise _Invalid(f"{path}[{i}]", f"must be a finite number, got {_show(item)}")
    return numbers  # type: ignore[return-value]


def _check_vec3(value: Any, path: str) -> Vec3:
    return _check_floats(value, path, 3, "a 3-vector [x, y, z] in metres")  # type: ignore[return-value]


def _check_choice(value: Any, path: str, choices: type[enum.StrEnum], what: str) -> Any:
    """The member of the closed set `choices` (swarm.core.choices) that `value` names."""
    if not isinstance(value, str):
        raise _Invalid(path, f"must be a string, one of {', '.join(choices)}; got {_show(value)}")
    if value not in set(choices):
        raise _Invalid(path, f"unknown {what} {_show(value)} (expected {', '.join(choices)})")
    return choices(value)


def _check_bool(value: Any, path: str) -> bool:
    if not isinstance(value, bool):
        raise _Invalid(path, f"must be true or false, got {_show(value)}")
    return value


def _check_str(value: Any, path: str, *, single_line: bool = False) -> str:
    if not isinstance(value, str):
        raise _Invalid(path, f"must be a string, got {_show(value)}")
    if single_line and (not value.strip() or any(c in value for c in "\r\n")):
        raise _Invalid(path, f"must be a non-empty single-line string, got {_show(value)}")
    return value


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


class _Table:
    """A TOML table read into dataclass `cls`: rejects unknown keys up front, then hands out checked
    fields by name; absent fields take the dataclass default (no default: a required key)."""

    def __init__(self, raw: Any, path: str, cls: type) -> None:
        allowed = _field_names(cls)
        if not isinstance(raw, Mapping):
            raise _Invalid(path, f"must be a table, got {_show(raw)}")
        for key in raw:
            if key not in allowed:
                raise _Invalid(path, _unknown_key_reason(str(key), allowed))
        self.raw, self.path = raw, path
        self.defaults = {f.name: f.default for f in dataclasses.fields(cls)}

    def key(self, name: str) -> str:
        return _join(self.path, name)

    def get(self, name: str) -> Any:
        """The raw value, or the default; None for an optional field that is absent (or None)."""
        value = self.raw.get(name)
        if value is not None:
            return value
        if self.defaults[name] is dataclasses.MISSING:
            raise _Invalid(self.key(name), "missing required key")
        return self.defaults[name]

    def int(self, name: str, bounds: _Range) -> int:
        return _check_int(self.get(name), self.key(name), bounds)

    def num(self, name: str, bounds: _Range) -> float:
        return _check_float(self.get(name), self.key(name), bounds)

    def optional_num(self, name: str, bounds: _Range) -> float | None:
        value = self.get(name)
        return None if value is None else _check_float(value, self.key(name), bounds)

    def choice(self, name: str, choices: type[enum.StrEnum], what: str) -> Any:
        return _check_choice(self.get(name), self.key(name), choices, what)

    def vec3(self, name: str) -> Vec3:
        return _check_vec3(self.get(name), self.key(name))


def _unknown_key_reason(key: str, allowed: tuple[str, ...]) -> str:
    close = difflib.get_close_matches(key, allowed, n=1)
    hint = f'did you mean "{close[0]}"?' if close else f"expected one of {', '.join(allowed)}"
    return f"unknown key {json.dumps(key)} ({hint})"


def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


def _array_of_tables(value: Any, path: str) -> list[Any]:
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, Mapping) for v in value):
        raise _Invalid(path, f"must be an array of tables ([[{path}]]), got {_show(value)}")
    return list(value)


# ---------------------------------------------------------------------------------------------------
# Parsing: dict -> dataclasses
# ---------------------------------------------------------------------------------------------------


def _parse_obstacle(raw: Any, path: str) -> Obstacle:
    t = _Table(raw, path, Obstacle)
    kind = t.choice("kind", ObstacleKind, "kind")
    center = t.vec3("center")
    shape, length = SIZE_MEANINGS[kind], SIZE_LENGTHS[kind]
    size = _check_floats(t.get("size"), t.key("size"), length, f"{shape} for a {kind}")
    for i, s in enumerate(size):
        if s <= 0.0:
            raise _Invalid(f"{t.key('size')}[{i}]", f"must be > 0, got {_show(s)}")
    return Obstacle(kind, center, size)


def _parse_bounds(value: Any, path: str) -> Bounds:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise _Invalid(path, f"must be [[xmin, ymin, zmin], [xmax, ymax, zmax]], got {_show(value)}")
    lower, upper = (_check_vec3(v, f"{path}[{i}]") for i, v in enumerate(value))
    for axis, lo, hi in zip("xyz", lower, upper):
        if not lo < hi:
            raise _Invalid(path, f"lower corner must be below upper corner, got {axis}: {lo!r} >= {hi!r}")
    return lower, upper


def _parse_world(raw: Any) -> WorldConfig:
    t = _Table(raw, "world", WorldConfig)
    physics_hz, control_hz = t.int("physics_hz", _Range(48, 2000)), t.int("control_hz", _Range(1, 500))
    if physics_hz % control_hz:
        reason = f"must be a multiple of world.control_hz ({control_hz}), got {physics_hz}"
        raise _Invalid(t.key("physics_hz"), reason)
    obstacles = _array_of_tables(t.get("obstacles"), t.key("obstacles"))
    return WorldConfig(
        physics_hz=physics_hz,
        control_hz=control_hz,
        clock=t.choice("clock", Clock, "clock"),
        speed=_check_speed(t.get("speed"), t.key("speed")),
        duration_s=t.optional_num("duration_s", _Range(0, 86400, lo_open=True)),
        bounds=_parse_bounds(t.get("bounds"), t.key("bounds")),
        obstacles=tuple(_parse_obstacle(o, f"{t.key('obstacles')}[{i}]") for i, o in enumerate(obstacles)),
        aero=_check_bool(t.get("aero"), t.key("aero")),
        wake_strength=t.num("wake_strength", _Range(0, 10)),
    )


def parse_speed(value: Any) -> float | str:
    """A realtime clock's speed (the command line's --speed): "auto", or a number in [MIN_SPEED, 1];
    ValueError with the reason otherwise."""
    try:
        return _check_speed(value, "speed")
    except _Invalid as err:
        raise ValueError(err.reason) from None


def _check_speed(value: Any, path: str) -> float | str:
    if value == SPEED_AUTO:
        return SPEED_AUTO
    number = None if isinstance(value, str) else _finite_float(value)
    if number is None or not MIN_SPEED <= number <= 1.0:
        raise _Invalid(path, f'must be "{SPEED_AUTO}" or a number in [{_num(MIN_SPEED)}, 1] (the fraction of real '
                             f"time), got {_show(value)}")
    return number


def _parse_mpc(raw: Any) -> MpcConfig:
    t = _Table(raw, "mpc", MpcConfig)
    return MpcConfig(
        horizon=t.int("horizon", _Range(1, 400)),
        constraints=t.choice("constraints", ConstraintMode, "constraints mode"),
        safety_radius_m=t.num("safety_radius_m", _Range(0, 5, lo_open=True)),
        vertical_scale=t.optional_num("vertical_scale", _Range(0, 10, lo_open=True)),
        slack_weight=t.num("slack_weight", _Range(0, 1e12, lo_open=True)),
        max_neighbours=t.int("max_neighbours", _Range(0, MAX_DRONE_ID)),
        q_position=t.num("q_position", _Range(0, 1e9)),
        q_other=t.num("q_other", _Range(0, 1e9)),
        r_input=t.num("r_input", _Range(0, 1e9, lo_open=True)),
        interface=t.choice("interface", ControlInterface, "control interface"),
        controller=t.choice("controller", MpcController, "controller"),
        terminal_set=_check_bool(t.get("terminal_set"), t.key("terminal_set")),
        observer=_check_bool(t.get("observer"), t.key("observer")),
        predict_wakes=_check_bool(t.get("predict_wakes"), t.key("predict_wakes")),
        coast_ticks=t.int("coast_ticks", _Range(0, 400)),
    )


def _parse_planner(raw: Any) -> PlannerConfig:
    t = _Table(raw, "planner", PlannerConfig)
    return PlannerConfig(
        algorithm=t.choice("algorithm", PlannerAlgorithm, "algorithm"),
        resolution_m=t.num("resolution_m", _Range(0.005, 1.0)),
        max_speed_mps=t.num("max_speed_mps", _Range(0, 20, lo_open=True)),
    )


def _parse_drone(raw: Any, path: str) -> DroneSpec:
    t = _Table(raw, path, DroneSpec)
    return DroneSpec(
        id=t.int("id", _Range(0, MAX_DRONE_ID)),
        start=t.vec3("start"),
        goal=t.vec3("goal"),
        mass_kg=t.optional_num("mass_kg", _Range(0, 10, lo_open=True)),
    )


def _parse_drones(value: Any, allow_no_drones: bool) -> tuple[DroneSpec, ...]:
    tables = _array_of_tables(value, "drones")
    if not tables and not allow_no_drones:
        raise _Invalid("drones", "at least one [[drones]] entry is required")
    drones = tuple(_parse_drone(raw, f"drones[{i}]") for i, raw in enumerate(tables))
    first_index: dict[int, int] = {}
    for i, spec in enumerate(drones):
        if spec.id in first_index:
            reason = f"duplicate id {spec.id} (also drones[{first_index[spec.id]}].id)"
            raise _Invalid(f"drones[{i}].id", reason)
        first_index[spec.id] = i
    return drones


def _forbid(t: _Table, names: tuple[str, ...], reason: str) -> None:
    """Keys that make no sense for this kind of table entry are errors (naming the key), not ignored."""
    for name in names:
        if t.raw.get(name) is not None:
            raise _Invalid(t.key(name), reason)


def _required(t: _Table, name: str, what: str) -> Any:
    if t.raw.get(name) is None:
        raise _Invalid(t.key(name), f"required for {what}")
    return t.raw[name]


def _parse_fault(raw: Any, path: str, drone_ids: tuple[int, ...]) -> FaultSpec:
    t = _Table(raw, path, FaultSpec)
    kind = t.choice("kind", FaultKind, "fault kind")
    at_s = t.num("at_s", _Range(0, 86400))
    drone_id = None if t.raw.get("drone_id") is None else t.int("drone_id", _Range(0, MAX_DRONE_ID))
    if drone_id is not None and drone_id not in drone_ids:
        raise _Invalid(t.key("drone_id"), f"no drone {drone_id} in [[drones]] (ids: {', '.join(map(str, drone_ids))})")
    duration_s = t.optional_num("duration_s", _Range(0, 86400, lo_open=True))
    if kind in SIGNAL_FAULTS:
        _required(t, "drone_id", f"a {kind} fault (the agent to signal)")
        _forbid(t, ("key", "fraction", "delay_ms"), f"only for drop and delay faults, not for a {kind}")
        if kind != FaultKind.STOP:
            _forbid(t, ("duration_s",), f"only for stop (it resumes after that long), drop and delay, not for a {kind}")
        return FaultSpec(at_s, kind, drone_id, duration_s=duration_s)
    key = _check_choice(_required(t, "key", f"a {kind} fault"), t.key("key"), FaultLink, "link")
    delay_range = _Range(0, MAX_FAULT_DELAY_MS, lo_open=kind == FaultKind.DELAY)
    if kind == FaultKind.DROP:
        fraction = _check_float(_required(t, "fraction", "a drop fault"), t.key("fraction"), _Range(0, 1, lo_open=True))
        delay_ms = t.optional_num("delay_ms", delay_range)
    else:
        _forbid(t, ("fraction",), "only for drop faults (a delay fault delays every message)")
        fraction = None
        delay_ms = _check_float(_required(t, "delay_ms", "a delay fault"), t.key("delay_ms"), delay_range)
    return FaultSpec(at_s, kind, drone_id, key, fraction, delay_ms, duration_s)


def _parse_faults(value: Any, drones: tuple[DroneSpec, ...]) -> tuple[FaultSpec, ...]:
    ids = tuple(d.id for d in drones)
    return tuple(_parse_fault(raw, f"faults[{i}]", ids) for i, raw in enumerate(_array_of_tables(value, "faults")))


def _check_placement(world: WorldConfig, drones: tuple[DroneSpec, ...]) -> None:
    """Every start and goal lies inside the bounds and outside every obstacle; every goal at or above the
    flight floor."""
    for i, spec in enumerate(drones):
        for key, point in (("start", spec.start), ("goal", spec.goal)):
            path = f"drones[{i}].{key}"
            if not world.contains(point):
                raise _Invalid(path, f"{_show(point)} is outside world.bounds {_show(world.bounds)}")
            if key == "goal" and point[2] < world.flight_floor_m:
                raise _Invalid(path, f"{_show(point)} is below the lowest height drones fly to, "
                                     f"{world.flight_floor_m:g} m ({FLOOR_CLEARANCE_M:g} m above the bounds' floor)")
            for j, obstacle in enumerate(world.obstacles):
                if obstacle.contains(point):
                    raise _Invalid(path, f"{_show(point)} is inside world.obstacles[{j}] ({obstacle.kind})")


def _default_name(source: str) -> str:
    return Path(source).stem if source.endswith(".toml") else "unnamed"


def _parse_scenario(d: Any, source: str, allow_no_drones: bool) -> Scenario:
    t = _Table(d, "", Scenario)

    def section(name: str, default: Any) -> Any:
        return default if d.get(name) is None else d[name]

    world = _parse_world(section("world", {}))
    mpc = _parse_mpc(section("mpc", {}))
    slowest = MIN_CONTROL_HZ[mpc.interface]
    if world.control_hz < slowest:
        raise _Invalid("world.control_hz", f"the {mpc.interface} interface needs at least {slowest} Hz, got "
                                           f"{world.control_hz}")
    drones = _parse_drones(section("drones", []), allow_no_drones)
    _check_placement(world, drones)
    return Scenario(
        name=_check_str(section("name", _default_name(source)), "name", single_line=True),
        description=_check_str(t.get("description"), "description"),
        world=world,
        mpc=mpc,
        planner=_parse_planner(section("planner", {})),
        drones=drones,
        faults=_parse_faults(section("faults", []), drones),
    )


def scenario_from_dict(
    d: Mapping[str, Any], source: str = "<dict>", *, allow_no_drones: bool = False
) -> Scenario:
    """Validate a dict shaped like the TOML file and build a Scenario (ScenarioError on any problem)."""
    try:
        return _parse_scenario(d, source, allow_no_drones)
    except _Invalid as err:
        raise ScenarioError(source, err.key_path, err.reason) from None


# ---------------------------------------------------------------------------------------------------
# Writing: dataclasses -> dict (the shape of the TOML file)
# ---------------------------------------------------------------------------------------------------


def _plain(value: Any) -> Any:
    """Dataclasses -> dicts (None fields dropped), tuples -> lists, recursively."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        pairs = ((f.name, getattr(value, f.name)) for f in dataclasses.fields(value))
        return {k: _plain(v) for k, v in pairs if v is not None}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The scenario as plain dicts/lists, shaped like the TOML file (optional None fields omitted)."""
    return _plain(scenario)

def validate_scenario(scenario: Scenario, *, allow_no_drones: bool = False) -> Scenario:
    """Re-check a hand-built Scenario; returns the normalised, validated copy."""
    return scenario_from_dict(scenario_to_dict(scenario), scenario.name, allow_no_drones=allow_no_drones)
