"""What every command shares: exit codes, error lines, logging, progress, common options."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import get_args

from experiments.run.executors import ExecutorConfig, ExecutorKind
from experiments.run.stages import ConsoleReporter

# Exit codes of every dexsim command.
EXIT_OK = 0           # everything asked for was done
EXIT_FAILURES = 1     # some inputs failed (each named with its reason); the rest was done
EXIT_USAGE = 2        # a usage, config or folder problem: nothing was done
EXIT_INTERRUPTED = 130

EXIT_CODES_HELP = ("exit codes: 0 all good; 1 some inputs failed (each named with its reason, the others "
                   "processed); 2 usage or config error (nothing done); 130 interrupted (run again to resume)")


def error(message: str) -> None:
    """One line on stderr, the way every command reports a problem."""
    print(f"dexsim: error: {message}", file=sys.stderr)


def warn(message: str) -> None:
    print(f"dexsim: {message}", file=sys.stderr)


def setup_logging(verbosity: int) -> None:
    """Library loggers are quiet by default; -v shows fallbacks, retries and skipped inputs, -vv more."""
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="dexsim: %(name)s: %(message)s", stream=sys.stderr, force=True)
    # Third-party libraries stay at warnings unless -vv.
    for name in ("trimesh", "matplotlib", "PIL", "h5py", "numba"):
        logging.getLogger(name).setLevel(logging.WARNING if verbosity < 2 else logging.DEBUG)


def reporter(args) -> ConsoleReporter:
    return ConsoleReporter(quiet=getattr(args, "quiet", False))


def add_output_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="say more: fallbacks, retries, skipped inputs (-vv: debugging detail)")


def add_executor_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--executor", choices=get_args(ExecutorKind),
                   help="where tasks run: this process, local worker processes (default), or Ray")
    p.add_argument("--workers", type=int, help="worker processes or Ray CPUs (default: all cores)")


def executor_config(args, default: ExecutorConfig = ExecutorConfig()) -> ExecutorConfig:
    kind = args.executor or default.kind
    workers = default.workers if args.workers is None else args.workers
    return ExecutorConfig(kind=kind, workers=workers, address=default.address, retries=default.retries)


def add_set_option(p: argparse.ArgumentParser, example: str) -> None:
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help=f"override a config key, e.g. --set {example} (repeatable)")


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def _int_at_least(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be at least {low}, got {text}")
    return value


def positive_int(text: str) -> int:
    return _int_at_least(text, 1)


def non_negative_int(text: str) -> int:
    return _int_at_least(text, 0)


def relative(path: Path) -> str:
    """A path as the user would type it: relative to the working folder when inside it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)
