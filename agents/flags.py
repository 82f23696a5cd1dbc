"""The agent's command-line flags, shared by `swarm agent` and `python -m agents` (light: the CLI
imports it to build its parser)."""

from __future__ import annotations

import argparse

from swarm.shell import args as args_types


def add_agent_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The agent's flags, shared by `swarm agent` and `python -m agents`."""
    parser.add_argument("--connect", type=args_types.endpoint, default=None,
                        help="Zenoh endpoint of the run, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--zenoh-config", type=args_types.zenoh_config, default=None,
                        help="zenoh JSON5 configuration (see deploy/); its endpoints unless --connect is given")
    parser.add_argument("--run", required=True, help="run id")
    parser.add_argument("--id", type=args_types.drone_id, required=True)
    parser.add_argument("--start", type=args_types.vec3, required=True)
    parser.add_argument("--goal", type=args_types.vec3, required=True)
    parser.add_argument("--run-dir", default=None, help="register in this run directory (for swarm ls/kill)")
    return parser
