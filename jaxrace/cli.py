"""`jaxrace` command line: one subcommand per job, heavy imports deferred until a command runs.

Every subcommand that takes `--json` prints one JSON object as the last line of stdout. Bad input exits with
code 2 and one line on stderr, before anything compiles.
"""

from __future__ import annotations

import argparse
import json
import sys


class UsageError(Exception):
    """Bad input from the user: reported as one line, exit code 2."""


def emit_json(obj) -> None:
    """Print one JSON object as the last line of stdout."""
    sys.stdout.flush()
    print(json.dumps(obj, sort_keys=True, default=float), flush=True)


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="throughput benchmarks (printed as a table; --json for one object)")
    bench_sub = p.add_subparsers(dest="target", required=True, metavar="TARGET")
    env = bench_sub.add_parser("env", help="environment steps/s at several batch sizes")
    env.add_argument("--batches", default="1,64,1024,4096", help="comma-separated batch sizes")
    env.add_argument("--steps", type=positive_int, default=200, help="steps per timed rollout")
    env.add_argument("--repeats", type=positive_int, default=3, help="timed repeats (median reported)")
    env.add_argument("--cars", type=positive_int, default=1, help="cars per environment")
    env.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    env.set_defaults(run="jaxrace.bench:run_env_bench")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxrace",
        description="Pure-JAX hierarchical RL racing: a CNN-LSTM driver and a pit-stop strategist.",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_bench(sub)
    return parser


def _resolve(target: str):
    module_name, func_name = target.split(":")
    module = __import__(module_name, fromlist=[func_name])
    return getattr(module, func_name)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from jaxrace import __version__

        print(__version__)
        return 0
    if not getattr(args, "run", None):
        parser.print_help()
        return 0
    try:
        result = _resolve(args.run)(args)
    except UsageError as err:
        print(f"jaxrace {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"jaxrace {args.command}: interrupted", file=sys.stderr)
        return 130
    if getattr(args, "json", False) and result is not None:
        emit_json(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
