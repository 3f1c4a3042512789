"""The `dexsim` command line: argument parsing, printing and exit codes only; every command
calls one pipeline function and prints its typed result.

Exit codes, the same for every command: 0 all good; 1 some inputs failed (each named with its
reason on stderr, the others processed); 2 a usage, config or folder problem (nothing done,
one line on stderr); 130 interrupted (the same command resumes).
"""

from __future__ import annotations

import argparse

from experiments.cli import calibrate, database, runs
from experiments.cli.common import EXIT_CODES_HELP, EXIT_FAILURES, EXIT_INTERRUPTED, EXIT_USAGE, error, setup_logging
from experiments.run.errors import UsageError
from planning.errors import InputError
from sim.gripper import GripperError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dexsim",
        description="Plan robust parallel-jaw grasps the Dex-Net 1.0 way (P_F by Monte Carlo) "
                    "and check them in PyBullet and MuJoCo.", epilog=EXIT_CODES_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    runs.register(sub)
    database.register(sub)
    calibrate.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    setup_logging(getattr(args, "verbose", 0))
    try:
        return args.func(args)
    except (UsageError, GripperError) as exc:
        error(str(exc))
        return EXIT_USAGE
    except InputError as exc:
        error(str(exc))
        return EXIT_FAILURES
    except KeyboardInterrupt:
        error("interrupted; run the same command again to resume")
        return EXIT_INTERRUPTED
