"""Scenario builders: the N-drone crowd swaps (circle, sphere, two facing grids), and overrides applied
to an existing scenario.

`circle_swap` builds the default N-drone swap, `sphere_swap` and `grid_swap` the 3-D crowds of
`swarm up --layout`; `with_overrides` applies changes (clock, duration, drone count, any section field) and
re-validates. Each hands a dict to swarm.core.scenario.schema to check.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from swarm.core.scenario.schema import (
    DEFAULT_BOUNDS,
    FLOOR_CLEARANCE_M,
    MAX_DRONE_ID,
    MpcConfig,
    PlannerConfig,
    Scenario,
    ScenarioError,
    WorldConfig,
    _check_float,
    _check_floats,
    _check_int,
    _field_names,
    _Invalid,
    _plain,
    _Range,
    _unknown_key_reason,
    scenario_from_dict,
    scenario_to_dict,
)

START_SPACING_FACTOR = 2.5  # the crowd swaps: neighbours start (and arrive) >= this many safety radii apart
# sphere and grid swaps: the lowest drone sits this far above the flight floor, so that a drone pushed down
# by a neighbour's wake or dipping to pass has room before its MPC's floor constraint bites
LAYOUT_FLOOR_MARGIN_M = 0.5
ROOM_M = 1.0  # the bounds keep this much room around a layout's drones (as _circle_bounds does)
GRID_PITCH_M = 0.5  # grid_swap: neighbours in a grid, at 2.5 of the default 0.2 m safety radii
# grid_swap: the grids start this far apart, the default circle's diameter: each drone flies the 2 m of the
# head-on circle swap, with room to reach speed and to sidestep the other grid's drones before they meet
GRID_GAP_M = 2.0


def _circle_radius_m(n_drones: int, radius_m: float, safety_radius_m: float) -> float:
    """The smallest radius >= radius_m at which neighbours sit >= START_SPACING_FACTOR safety radii apart."""
    if n_drones < 2:
        return radius_m
    needed_m = START_SPACING_FACTOR * safety_radius_m / (2.0 * math.sin(math.pi / n_drones))
    return max(radius_m, needed_m * (1.0 + 1e-9))


def _circle_drones(
    n_drones: int, radius_m: float, height_m: float, center_xy_m: tuple[float, float]
) -> list[dict[str, Any]]:
    """Drones equally spaced on a horizontal circle, each flying to the antipodal point."""
    cx, cy = center_xy_m
    drones = []
    for i in range(n_drones):
        angle_rad = 2.0 * math.pi * i / n_drones
        dx, dy = radius_m * math.cos(angle_rad), radius_m * math.sin(angle_rad)
        drones.append({"id": i, "start": [cx + dx, cy + dy, height_m], "goal": [cx - dx, cy - dy, height_m]})
    return drones


def _circle_bounds(radius_m: float, height_m: float, center_xy_m: tuple[float, float]) -> list[list[float]]:
    """Default bounds, grown in 0.5 m steps to keep >= 1 m of room around the circle."""
    half_m = max(DEFAULT_BOUNDS[1][0], math.ceil((radius_m + 1.0) * 2.0) / 2.0)
    top_m = max(DEFAULT_BOUNDS[1][2], math.ceil((height_m + 1.0) * 2.0) / 2.0)
    cx, cy = center_xy_m
    return [[cx - half_m, cy - half_m, 0.0], [cx + half_m, cy + half_m, top_m]]


def _fibonacci_sphere(n_drones: int) -> list[tuple[float, float, float]]:
    """n points on the unit sphere, nearly evenly spread (the Fibonacci lattice: equal-area z bands, each
    point a golden angle round from the one before)."""
    golden_angle_rad = math.pi * (3.0 - math.sqrt(5.0))
    points = []
    for i in range(n_drones):
        z = 1.0 - (2.0 * i + 1.0) / n_drones
        ring = math.sqrt(max(0.0, 1.0 - z * z))
        points.append((ring * math.cos(golden_angle_rad * i), ring * math.sin(golden_angle_rad * i), z))
    return points


def _min_pair_distance(points: list[tuple[float, float, float]]) -> float:
    """The closest two of the points' distance (inf for fewer than two)."""
    if len(points) < 2:
        return math.inf
    import numpy as np

    p = np.asarray(points, float)
    gaps = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    return float(gaps[np.triu_indices(len(p), 1)].min())


def _box_bounds(lowest_m: tuple[float, float, float], highest_m: tuple[float, float, float],
                center_xy_m: tuple[float, float]) -> list[list[float]]:
    """Default-sized bounds about center_xy_m (floor at z = 0), grown in 0.5 m steps to keep ROOM_M of room
    around the box from lowest_m to highest_m."""
    cx, cy = center_xy_m
    half_x = max(DEFAULT_BOUNDS[1][0], *(math.ceil((abs(v - cx) + ROOM_M) * 2.0) / 2.0
                                        for v in (lowest_m[0], highest_m[0])))
    half_y = max(DEFAULT_BOUNDS[1][1], *(math.ceil((abs(v - cy) + ROOM_M) * 2.0) / 2.0
                                        for v in (lowest_m[1], highest_m[1])))
    top_m = max(DEFAULT_BOUNDS[1][2], math.ceil((highest_m[2] + ROOM_M) * 2.0) / 2.0)
    return [[cx - half_x, cy - half_y, 0.0], [cx + half_x, cy + half_y, top_m]]


def _union_bounds(a: list[list[float]], b: list[list[float]]) -> list[list[float]]:
    return [[min(x, y) for x, y in zip(a[0], b[0])], [max(x, y) for x, y in zip(a[1], b[1])]]


def circle_swap(
    n_drones: int,
    radius_m: float = 1.0,
    height_m: float = 1.0,
    *,
    safety_radius_m: float = MpcConfig.safety_radius_m,
    center_xy_m: tuple[float, float] = (0.0, 0.0),
    **overrides: Any,
) -> Scenario:
    """N drones equally spaced on a horizontal circle swapping to the antipodal points.

    The radius grows with N so that neighbours start >= 2.5 safety radii apart; the bounds grow to fit.
    `overrides` are applied as in `with_overrides` (e.g. clock="realtime", duration_s=20, horizon=30).
    """
    src = "circle_swap"
    try:
        n = _check_int(n_drones, "n_drones", _Range(1, MAX_DRONE_ID + 1))
        radius = _check_float(radius_m, "radius_m", _Range(0, 1e3, True))
        height = _check_float(height_m, "height_m", _Range(0, 1e3, True))
        safety = _check_float(safety_radius_m, "safety_radius_m", _Range(0, 5, True))
        center = _check_floats(center_xy_m, "center_xy_m", 2, "an [x, y] point in metres")
    except _Invalid as err:
        raise ScenarioError(src, err.key_path, err.reason) from None
    radius = _circle_radius_m(n, radius, safety)
    d = {
        "name": f"circle{n}",
        "description": f"{n} drones on a {radius:.2f} m circle swap to the antipodal points",
        "world": {"bounds": _circle_bounds(radius, height, center)},  # type: ignore[arg-type]
        "mpc": {"safety_radius_m": safety},
        "drones": _circle_drones(n, radius, height, center),  # type: ignore[arg-type]
    }
    _apply_changes(d, overrides, src)
    return scenario_from_dict(d, src)


def _checked_layout_args(src: str, n_drones: Any, safety_radius_m: Any, center_xy_m: Any,
                         **lengths_m: Any) -> tuple[int, float, tuple[float, float], dict[str, float]]:
    """The crowd builders' common arguments, checked: n, the safety radius, the centre, positive lengths."""
    try:
        n = _check_int(n_drones, "n_drones", _Range(1, MAX_DRONE_ID + 1))
        safety = _check_float(safety_radius_m, "safety_radius_m", _Range(0, 5, True))
        center = _check_floats(center_xy_m, "center_xy_m", 2, "an [x, y] point in metres")
        lengths = {k: _check_float(v, k, _Range(0, 1e3, True)) for k, v in lengths_m.items()}
    except _Invalid as err:
        raise ScenarioError(src, err.key_path, err.reason) from None
    return n, safety, (center[0], center[1]), lengths


def _layout_scenario(name: str, description: str, drones: list[dict[str, Any]], bounds: list[list[float]],
                     safety_radius_m: float, overrides: Mapping[str, Any], src: str) -> Scenario:
    d = {"name": name, "description": description, "world": {"bounds": bounds},
         "mpc": {"safety_radius_m": safety_radius_m}, "drones": drones}
    _apply_changes(d, overrides, src)
    return scenario_from_dict(d, src)


def sphere_swap(
    n_drones: int,
    radius_m: float = 1.0,
    *,
    safety_radius_m: float = MpcConfig.safety_radius_m,
    center_xy_m: tuple[float, float] = (0.0, 0.0),
    **overrides: Any,
) -> Scenario:
    """N drones on a sphere (a Fibonacci lattice) each flying through the centre to its antipode.

    The radius is the smallest >= radius_m at which neighbours sit >= 2.5 safety radii apart (the goals are
    the starts mirrored through the centre, so they are as far apart); the centre is as high as puts the
    sphere's lowest point LAYOUT_FLOOR_MARGIN_M above the flight floor, and the bounds grow to keep 1 m of
    room around it. `overrides` are applied as in `with_overrides`.
    """
    src = "sphere_swap"
    n, safety, center, lengths = _checked_layout_args(src, n_drones, safety_radius_m, center_xy_m,
                                                      radius_m=radius_m)
    unit = _fibonacci_sphere(n)
    needed_m = START_SPACING_FACTOR * safety / _min_pair_distance(unit) * (1.0 + 1e-9)
    radius = max(lengths["radius_m"], needed_m)
    cx, cy = center
    cz = FLOOR_CLEARANCE_M + LAYOUT_FLOOR_MARGIN_M + radius  # the bounds' floor is at z = 0
    drones = [{"id": i, "start": [cx + radius * x, cy + radius * y, cz + radius * z],
               "goal": [cx - radius * x, cy - radius * y, cz - radius * z]} for i, (x, y, z) in enumerate(unit)]
    bounds = _box_bounds((cx - radius, cy - radius, cz - radius), (cx + radius, cy + radius, cz + radius), center)
    return _layout_scenario(f"sphere{n}", f"{n} drones on a {radius:.2f} m sphere fly through its centre to their "
                            "antipodes", drones, bounds, safety, overrides, src)


def _grid_cells(count: int) -> list[tuple[int, float]]:
    """(row, column) of count cells filled row by row from the bottom, as square as possible: ceil(sqrt)
    columns, and the last, partial row centred (its columns may be half-integers)."""
    columns = math.ceil(math.sqrt(count))
    cells = []
    for k in range(count):
        row, column = divmod(k, columns)
        in_row = min(columns, count - row * columns)
        cells.append((row, column + (columns - in_row) / 2.0))
    return cells


def grid_swap(
    n_drones: int,
    height_m: float = 1.0,
    *,
    gap_m: float = GRID_GAP_M,
    safety_radius_m: float = MpcConfig.safety_radius_m,
    center_xy_m: tuple[float, float] = (0.0, 0.0),
    **overrides: Any,
) -> Scenario:
    """Two facing vertical grids of N/2 drones (y-z grids at x = -gap/2 and x = +gap/2), each drone flying
    to its mirror image in the other grid (x -> -x, the same y and z): two crowds flying through each other.

    N must be even. The grids are as square as possible, GRID_PITCH_M apart (more if 2.5 safety radii need
    more), centred on height_m where that keeps the lowest row LAYOUT_FLOOR_MARGIN_M above the flight floor
    (else raised until it does); the bounds grow to keep 1 m of room around them. `overrides` are applied
    as in `with_overrides`.
    """
    src = "grid_swap"
    n, safety, center, lengths = _checked_layout_args(src, n_drones, safety_radius_m, center_xy_m,
                                                      height_m=height_m, gap_m=gap_m)
    if n % 2:
        raise ScenarioError(src, "n_drones", f"two facing grids need an even number of drones, got {n}")
    spacing_m = START_SPACING_FACTOR * safety
    pitch = GRID_PITCH_M if spacing_m <= GRID_PITCH_M else spacing_m * (1.0 + 1e-9)
    cells = _grid_cells(n // 2)
    columns = math.ceil(math.sqrt(n // 2))
    rows = cells[-1][0] + 1
    lowest = max(lengths["height_m"] - (rows - 1) * pitch / 2.0, FLOOR_CLEARANCE_M + LAYOUT_FLOOR_MARGIN_M)
    cx, cy = center
    half_gap = lengths["gap_m"] / 2.0
    drones = []
    for side, x in enumerate((cx - half_gap, cx + half_gap)):
        for k, (row, column) in enumerate(cells):
            y, z = cy + (column - (columns - 1) / 2.0) * pitch, lowest + row * pitch
            drones.append({"id": side * len(cells) + k, "start": [x, y, z], "goal": [2.0 * cx - x, y, z]})
    half_width = (columns - 1) / 2.0 * pitch
    bounds = _box_bounds((cx - half_gap, cy - half_width, lowest),
                         (cx + half_gap, cy + half_width, lowest + (rows - 1) * pitch), center)
    return _layout_scenario(f"gridswap{n}", f"{n} drones in two facing {rows}x{columns} grids, "
                            f"{lengths['gap_m']:g} m apart, fly through each other", drones, bounds, safety,
                            overrides, src)


_OVERRIDE_ALIASES = {"duration": "duration_s", "drone_count": "n_drones", "drones_count": "n_drones"}
_SECTION_OF_KEY = {
    **{name: "world" for name in _field_names(WorldConfig)},
    **{name: "mpc" for name in _field_names(MpcConfig)},
    **{name: "planner" for name in _field_names(PlannerConfig)},
}
_TOP_LEVEL_KEYS = ("name", "description", "drones", "faults")


def _apply_changes(d: dict[str, Any], changes: Mapping[str, Any], source: str) -> None:
    """Set each change (a top-level key or any section field, by bare name) in the dict, in place."""
    for key, value in changes.items():
        key = _OVERRIDE_ALIASES.get(key, key)
        if value is None or key == "n_drones":
            continue
        if key in _TOP_LEVEL_KEYS:
            d[key] = _plain(value)
        elif key in _SECTION_OF_KEY:
            d.setdefault(_SECTION_OF_KEY[key], {})[key] = _plain(value)
        else:
            allowed = (*_TOP_LEVEL_KEYS, "n_drones", *_SECTION_OF_KEY)
            raise ScenarioError(source, "overrides", _unknown_key_reason(key, allowed))


def _resize_drones(d: dict[str, Any], n_drones: Any, source: str) -> None:
    """Keep the first n drones; to add drones to an obstacle-free world, re-lay them out as a circle swap."""
    try:
        n = _check_int(n_drones, "n_drones", _Range(1, MAX_DRONE_ID + 1))
    except _Invalid as err:
        raise ScenarioError(source, err.key_path, err.reason) from None
    drones, world = d.get("drones", []), d.setdefault("world", {})
    if n <= len(drones):
        d["drones"] = drones[:n]
        return
    if world.get("obstacles"):
        counts = f"{len(drones)} defined, {n} wanted"
        reason = f"cannot add drones to a world with obstacles automatically ({counts})"
        raise ScenarioError(source, "n_drones", reason)
    lower, upper = world.get("bounds", _plain(DEFAULT_BOUNDS))
    center = ((lower[0] + upper[0]) / 2.0, (lower[1] + upper[1]) / 2.0)
    height = sum(s["start"][2] for s in drones) / len(drones) if drones else 1.0
    safety = d.get("mpc", {}).get("safety_radius_m", MpcConfig.safety_radius_m)
    radius = _circle_radius_m(n, 1.0, safety)
    d["drones"] = _circle_drones(n, radius, height, center)
    world["bounds"] = _union_bounds([list(lower), list(upper)], _circle_bounds(radius, height, center))


def with_overrides(scenario: Scenario, **changes: Any) -> Scenario:
    """A new, re-validated Scenario with changes applied. A value of None leaves that field unchanged.

    Keys: name, description, drones (DroneSpecs or dicts), n_drones (alias drone_count: keep the first
    N drones, or re-lay out N drones as a circle swap if the world has no obstacles), duration (alias of
    duration_s), and any field of [world], [mpc] or [planner] by its bare name (clock, horizon, ...).
    """
    source = f"{scenario.name} (overrides)"
    d = scenario_to_dict(scenario)
    _apply_changes(d, changes, source)
    n_drones = next((v for k, v in changes.items() if _OVERRIDE_ALIASES.get(k, k) == "n_drones"), None)
    if n_drones is not None:
        _resize_drones(d, n_drones, source)
    return scenario_from_dict(d, source, allow_no_drones=not scenario.drones and n_drones is None)

