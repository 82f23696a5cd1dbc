"""Scenario files: loading a built-in by name or a TOML file by path, and writing a scenario back out.

`load_scenario` reads a built-in name ("swap4", from swarm/core/scenarios/) or a path; `to_toml` writes a
scenario as TOML that `load_scenario` reads back to an equal Scenario.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from swarm.core.scenario.schema import Scenario, ScenarioError, scenario_from_dict, scenario_to_dict

# ---------------------------------------------------------------------------------------------------
# Loading files and built-ins
# ---------------------------------------------------------------------------------------------------


def _builtin_files() -> dict[str, Any]:
    """Built-in scenario name -> package resource."""
    folder = resources.files("swarm.core") / "scenarios"  # beside this package, not inside it
    if not folder.is_dir():
        return {}
    entries = (e for e in folder.iterdir() if e.name.endswith(".toml") and e.is_file())
    return {e.name[: -len(".toml")]: e for e in sorted(entries, key=lambda e: e.name)}


def _scenario_from_bytes(data: bytes, source: str, allow_no_drones: bool) -> Scenario:
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ScenarioError(source, "", f"not UTF-8 text (bad byte at offset {err.start})") from None
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(source, "", f"invalid TOML: {err}") from None
    return scenario_from_dict(raw, source, allow_no_drones=allow_no_drones)


def scenario_from_toml_text(text: str, source: str = "<text>", *, allow_no_drones: bool = True) -> Scenario:
    """Parse scenario TOML handed over as text (e.g. by the world to a joining agent)."""
    return _scenario_from_bytes(text.encode("utf-8"), source, allow_no_drones)


def _looks_like_name(text: str) -> bool:
    return not text.endswith(".toml") and "/" not in text and os.sep not in text


def load_scenario(name_or_path: str | os.PathLike[str], *, allow_no_drones: bool = False) -> Scenario:
    """Load a built-in by name (no ".toml", e.g. "swap4") or a scenario file by path."""
    text = os.fspath(name_or_path)
    builtins = _builtin_files()
    if _looks_like_name(text) and text in builtins:
        return _scenario_from_bytes(builtins[text].read_bytes(), f"{text}.toml", allow_no_drones)
    try:
        data = Path(text).read_bytes()
    except FileNotFoundError:
        extra = ""
        if _looks_like_name(text):
            extra = f" and no built-in of that name (built-ins: {', '.join(builtins)})"
        raise ScenarioError(text, "", f"file not found{extra}") from None
    except OSError as err:
        raise ScenarioError(text, "", f"cannot read file: {err.strerror or err}") from None
    return _scenario_from_bytes(data, text, allow_no_drones)


def builtin_scenarios() -> dict[str, str]:
    """Built-in scenario name -> its one-line description, sorted by name."""
    return {name: load_scenario(name).description for name in _builtin_files()}

# ---------------------------------------------------------------------------------------------------
# Writing: dataclasses -> dict -> TOML
# ---------------------------------------------------------------------------------------------------


def _toml_string(text: str) -> str:
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot write non-finite number {value!r}")
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def _toml_table(header: str, table: Mapping[str, Any]) -> list[str]:
    return ["", header] + [f"{key} = {_toml_value(value)}" for key, value in table.items()]


def to_toml(scenario: Scenario) -> str:
    """The scenario as TOML text for this schema; `load_scenario` reads it back to an equal Scenario."""
    d = scenario_to_dict(scenario)
    world = dict(d["world"])
    obstacles = world.pop("obstacles")
    lines = [f"name = {_toml_string(d['name'])}", f"description = {_toml_string(d['description'])}"]
    lines += _toml_table("[world]", world)
    for obstacle in obstacles:
        lines += _toml_table("[[world.obstacles]]", obstacle)
    lines += _toml_table("[mpc]", d["mpc"]) + _toml_table("[planner]", d["planner"])
    for drone in d["drones"]:
        lines += _toml_table("[[drones]]", drone)
    for fault in d.get("faults", []):
        lines += _toml_table("[[faults]]", fault)
    return "\n".join(lines) + "\n"
