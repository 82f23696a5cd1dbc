"""The `swarm` command line. Every bad flag or value is one line on stderr and exit status 2."""

from __future__ import annotations

import argparse
import json
import sys

EXIT_USAGE = 2


class UsageError(Exception):
    """A bad flag, value or file: reported as one line, exit status 2, nothing started."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message
        raise UsageError(f"{self.prog}: {message}")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="swarm", description="A distributed quadrotor swarm flown by one MPC per drone.")
    commands = parser.add_subparsers(dest="command", parser_class=_Parser, required=True)

    bench = commands.add_parser("bench", help="benchmarks that print JSON")
    bench_kinds = bench.add_subparsers(dest="bench", parser_class=_Parser, required=True)
    mpc = bench_kinds.add_parser("mpc", help="per-step MPC update+solve time of one agent")
    mpc.add_argument("--horizon", type=_positive_int, default=20)
    mpc.add_argument("--neighbours", type=_non_negative_int, default=8)
    mpc.add_argument("--steps", type=_positive_int, default=500)
    mpc.add_argument("--baseline", choices=["cvxpy"], default=None)
    mpc.add_argument("--baseline-samples", type=_positive_int, default=40,
                     help="how many steps of the sequence the (slow) baseline is timed on")
    mpc.add_argument("--json", action="store_true", help="print only the JSON object")
    return parser


def _bench_mpc(args) -> int:
    from swarm import bench_mpc

    if args.baseline == "cvxpy":
        try:
            import cvxpy  # noqa: F401
        except ImportError:
            raise UsageError("swarm bench mpc: --baseline cvxpy needs cvxpy: pip install '.[bench]'") from None
    progress = None if args.json else (lambda text: print(f"... {text}", file=sys.stderr))
    result = bench_mpc.run(args.horizon, args.neighbours, args.steps, args.baseline, args.baseline_samples, progress)
    print(json.dumps(result, indent=None if args.json else 2))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command == "bench" and args.bench == "mpc":
            return _bench_mpc(args)
        raise UsageError(f"swarm: unknown command {args.command!r}")
    except UsageError as err:
        print(str(err), file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
