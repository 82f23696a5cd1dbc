"""Scenario builders: the N-drone circle swap, and overrides applied to an existing scenario.

`circle_swap` builds the default N-drone swap; `with_overrides` applies changes (clock, duration, drone
count, any section field) and re-validates. Both hand a dict to swarm.core.scenario.schema to check.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from swarm.core.scenario.schema import (
    DEFAULT_BOUNDS,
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

START_SPACING_FACTOR = 2.5  # circle_swap: neighbours start >= this many safety radii apart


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

