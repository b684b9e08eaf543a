"""The ``heightfuse`` command line: one sub-command per application.

Each application (``run``, ``replay``, ``demo``, ``calibrate``, ``bench``) is a module of
:mod:`companion.apps` exposing ``add_parser(subparsers)``, which sets ``func`` on its
parser; a :class:`~companion.errors.UsageError` from it becomes one line and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys

from companion.apps import bench, calibrate, demo, replay, run
from companion.errors import UsageError

COMMANDS = (replay, run, demo, calibrate, bench)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="heightfuse",
        description="Drift-free height from an autopilot's IMU and barometer.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for app in COMMANDS:
        app.add_parser(sub)
    return parser


def setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    logging.basicConfig(
        level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )
    logging.getLogger().setLevel(level)  # also when logging was configured before


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        if not getattr(args, "pass_through", False):
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.rest = [*extra, *getattr(args, "rest", [])]
    setup_logging(args.verbose, args.quiet)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"heightfuse {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `heightfuse ... | head`
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - silence the final flush
        return 0
