"""Flag value types shared by every command line of the project (`swarm ...`, `python -m agents`, ...):
each turns a bad value into one short reason that argparse reports with the flag's name."""

from __future__ import annotations

import argparse

from swarm.core.scenario import MAX_DRONE_ID
from swarm.shell.runtime import parse_vec3

ENDPOINT_SCHEMES = ("tcp/", "udp/", "quic/", "tls/", "unixsock-stream/")


def _whole_number(text: str, minimum: int, rule: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"{rule}, got {value}")
    return value


def positive_int(text: str) -> int:
    return _whole_number(text, 1, "must be at least 1")


def non_negative_int(text: str) -> int:
    return _whole_number(text, 0, "must be 0 or more")


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def vec3(text: str) -> tuple[float, float, float]:
    try:
        return parse_vec3(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def drone_id(text: str) -> int:
    value = non_negative_int(text)
    if value > MAX_DRONE_ID:
        raise argparse.ArgumentTypeError(f"drone ids are 0..{MAX_DRONE_ID}, got {value}")
    return value


def speed(text: str) -> float | str:
    """--speed: "auto" or a fraction of real time (swarm.core.scenario.parse_speed)."""
    from swarm.core.scenario import parse_speed

    try:
        return parse_speed(_number(text))
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _number(text: str) -> float | str:
    try:
        return float(text)
    except ValueError:
        return text


def endpoint(text: str) -> str:
    if not text.startswith(ENDPOINT_SCHEMES) or ":" not in text:
        raise argparse.ArgumentTypeError(f"expected a Zenoh endpoint like tcp/127.0.0.1:7447, got {text!r}")
    return text


def zenoh_config(text: str) -> str:
    from swarm.protocol.bus import BusError, load_config_file  # zenoh: only when the flag is used

    try:
        load_config_file(text)
    except BusError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text
