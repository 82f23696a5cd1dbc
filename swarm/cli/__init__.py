"""The `swarm` command line: a thin layer over the services and the analysis."""

from swarm.cli.parser import main

__all__ = ["main"]
