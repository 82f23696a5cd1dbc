"""Zenoh key expressions used by the swarm.

Every key of one run lives under ``swarm/<run_id>/``. Call sites must build keys
through these functions (never by pasting strings) so that the layout can change
in one place and so that run ids / roles are validated before they reach the bus.

Layout::

    swarm/<run>/world/states            DroneStates, published by the world
    swarm/<run>/world/join              queryable: JoinRequest -> JoinReply
    swarm/<run>/agents/<id>/command     MotorCommand from agent <id>
    swarm/<run>/agents/<id>/plan        Plan from agent <id>
    swarm/<run>/agents/<id>/path        PathReply: the global path agent <id> follows
    swarm/<run>/planner/path            queryable: PathRequest -> PathReply
    swarm/<run>/events                  Event
    swarm/<run>/control                 run control (e.g. shutdown)
    swarm/<run>/alive/<role>[/<id>]     liveliness tokens
"""

from __future__ import annotations

import functools
import re

__all__ = [
    "ROOT",
    "KeyFormatError",
    "alive",
    "alive_all",
    "alive_role",
    "all_commands",
    "all_paths",
    "all_plans",
    "command",
    "control",
    "events",
    "everything",
    "join",
    "parse_agent_key",
    "parse_alive",
    "parse_run_id",
    "path",
    "plan",
    "planner",
    "run_prefix",
    "states",
    "validate_drone_id",
    "validate_role",
    "validate_run_id",
]

ROOT = "swarm"

# Only characters that can never be key-expression syntax ('*', '$', '/', '?', '#').
_NAME_RE = re.compile(r"^[A-Za-z0-9_-]+$")
_ID_RE = re.compile(r"^(0|[1-9][0-9]*)$")
# Bounded so that a run id cannot blow up every key and log line.
_MAX_NAME_LEN = 64


class KeyFormatError(ValueError):
    """Raised for an invalid run id, role, drone id, or a key that does not parse.

    Derives from ``ValueError`` so callers may catch either.
    """


def _validate_name(value: object, what: str) -> str:
    if not isinstance(value, str):
        raise KeyFormatError(f"{what} must be a str, got {type(value).__name__}")
    if not value or len(value) > _MAX_NAME_LEN or not _NAME_RE.match(value):
        raise KeyFormatError(f"invalid {what} {value!r}: need 1..{_MAX_NAME_LEN} chars of [A-Za-z0-9_-]")
    return value


def validate_run_id(run_id: str) -> str:
    """Return ``run_id`` if it is a non-empty ``[A-Za-z0-9_-]`` string, else raise KeyFormatError."""
    return _validate_name(run_id, "run id")


def validate_role(role: str) -> str:
    """Return ``role`` (e.g. "world", "agent", "planner", "recorder") if valid, else raise."""
    return _validate_name(role, "role")


def validate_drone_id(drone_id: int) -> int:
    """Return ``drone_id`` if it is a non-negative int (bools rejected), else raise KeyFormatError."""
    # bool is an int subclass; True as a drone id is always a bug.
    if isinstance(drone_id, bool) or not isinstance(drone_id, int):
        raise KeyFormatError(f"drone id must be an int, got {type(drone_id).__name__}")
    if drone_id < 0:
        raise KeyFormatError(f"drone id must be >= 0, got {drone_id}")
    return drone_id


def run_prefix(run_id: str) -> str:
    """``swarm/<run>``: the prefix shared by all keys of a run (no trailing slash)."""
    return f"{ROOT}/{validate_run_id(run_id)}"


def states(run_id: str) -> str:
    """``swarm/<run>/world/states``: DroneStates published by the world every physics/control tick."""
    return f"{run_prefix(run_id)}/world/states"


def command(run_id: str, drone_id: int) -> str:
    """``swarm/<run>/agents/<id>/command``: MotorCommand from the agent flying drone ``id``."""
    return f"{run_prefix(run_id)}/agents/{validate_drone_id(drone_id)}/command"


def all_commands(run_id: str) -> str:
    """``swarm/<run>/agents/*/command``: wildcard matching every agent's MotorCommand."""
    return f"{run_prefix(run_id)}/agents/*/command"


def agent_control(run_id: str, drone_id: int) -> str:
    """``swarm/<run>/agents/<id>/control``: Control for agent ``id`` alone, from the world (tagged with
    that agent's key), e.g. the run's shutdown relayed."""
    return f"{run_prefix(run_id)}/agents/{validate_drone_id(drone_id)}/control"


def plan(run_id: str, drone_id: int) -> str:
    """``swarm/<run>/agents/<id>/plan``: Plan (predicted trajectory, constraints) of agent ``id``."""
    return f"{run_prefix(run_id)}/agents/{validate_drone_id(drone_id)}/plan"


def all_plans(run_id: str) -> str:
    """``swarm/<run>/agents/*/plan``: wildcard matching every agent's Plan."""
    return f"{run_prefix(run_id)}/agents/*/plan"


def path(run_id: str, drone_id: int) -> str:
    """``swarm/<run>/agents/<id>/path``: PathReply of the global path agent ``id`` follows (each new one)."""
    return f"{run_prefix(run_id)}/agents/{validate_drone_id(drone_id)}/path"


def all_paths(run_id: str) -> str:
    """``swarm/<run>/agents/*/path``: wildcard matching every agent's followed path."""
    return f"{run_prefix(run_id)}/agents/*/path"


def join(run_id: str) -> str:
    """``swarm/<run>/world/join``: world queryable; an agent asks it to spawn its drone."""
    return f"{run_prefix(run_id)}/world/join"


def planner(run_id: str) -> str:
    """``swarm/<run>/planner/path``: planner queryable answering PathRequest with PathReply."""
    return f"{run_prefix(run_id)}/planner/path"


def events(run_id: str) -> str:
    """``swarm/<run>/events``: human-readable Event stream (collisions, joins, ...)."""
    return f"{run_prefix(run_id)}/events"


def control(run_id: str) -> str:
    """``swarm/<run>/control``: run control messages (e.g. shutdown)."""
    return f"{run_prefix(run_id)}/control"


def alive(run_id: str, role: str, drone_id: int | None = None) -> str:
    """``swarm/<run>/alive/<role>[/<id>]``: liveliness token key of one process."""
    key = f"{run_prefix(run_id)}/alive/{validate_role(role)}"
    if drone_id is not None:
        key += f"/{validate_drone_id(drone_id)}"
    return key


def alive_role(run_id: str, role: str) -> str:
    """``swarm/<run>/alive/<role>/*``: matches the tokens of every id of ``role``."""
    return f"{run_prefix(run_id)}/alive/{validate_role(role)}/*"


def alive_all(run_id: str) -> str:
    """``swarm/<run>/alive/**``: matches every liveliness token of the run."""
    return f"{run_prefix(run_id)}/alive/**"


def health(run_id: str, role: str) -> str:
    """Queryable: a service answers here while it runs (the supervisor's watchdog asks)."""
    return f"{run_prefix(run_id)}/health/{validate_role(role)}"


def everything(run_id: str) -> str:
    """``swarm/<run>/**``: matches every key of the run (used by the recorder)."""
    return f"{run_prefix(run_id)}/**"


def _split_run(key: str) -> tuple[str, list[str]]:
    if not isinstance(key, str):
        raise KeyFormatError(f"key must be a str, got {type(key).__name__}")
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeyFormatError(f"not a swarm key: {key!r}")
    validate_run_id(parts[1])
    return parts[1], parts[2:]


def _parse_id(text: str, key: str) -> int:
    if not _ID_RE.match(text):
        raise KeyFormatError(f"bad drone id {text!r} in key {key!r}")
    return int(text)


def parse_run_id(key: str) -> str:
    """Run id of any ``swarm/<run>/...`` key."""
    return _split_run(key)[0]


def parse_alive(key: str) -> tuple[str, int | None]:
    """``swarm/<run>/alive/<role>[/<id>]`` -> ``(role, id or None)``; raises KeyFormatError otherwise."""
    _, rest = _split_run(key)
    if len(rest) not in (2, 3) or rest[0] != "alive":
        raise KeyFormatError(f"not a liveliness key: {key!r}")
    role = validate_role(rest[1])
    drone_id = _parse_id(rest[2], key) if len(rest) == 3 else None
    return role, drone_id


@functools.lru_cache(maxsize=4096)  # the world parses every command's key: the same few keys, 64 a tick
def parse_agent_key(key: str) -> int:
    """``swarm/<run>/agents/<id>/<anything>`` -> drone id; raises KeyFormatError otherwise."""
    _, rest = _split_run(key)
    if len(rest) != 3 or rest[0] != "agents" or not rest[2]:
        raise KeyFormatError(f"not an agent key: {key!r}")
    return _parse_id(rest[1], key)
