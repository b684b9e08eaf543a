"""The ``heightfuse`` command line: one sub-command per application.

Each application (``run``, ``replay``, ``demo``, ``calibrate``, ``bench``) is a module of
:mod:`companion.apps` exposing ``add_parser(subparsers)``, which sets ``func`` on its
parser; a :class:`~companion.errors.UsageError` from it becomes one line and exit status 2.
Only the application named on the command line is imported (``heightfuse replay`` does not
load the benchmarks and the live companion: startup counts in a short replay); without one,
or with a name that is none of them, all are, for the help and the error.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys

from companion.errors import UsageError

COMMANDS = ("replay", "run", "demo", "calibrate", "bench")
"""The applications, modules of :mod:`companion.apps`, in the order of the help."""


def requested(argv: list[str]) -> tuple[str, ...]:
    """The applications to load for ``argv``: the one it names, else all."""
    for arg in argv:
        if arg.startswith("-"):
            continue  # a global option (-v, -q) before the command
        return (arg,) if arg in COMMANDS else COMMANDS
    return COMMANDS


def build_parser(commands: tuple[str, ...] = COMMANDS) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="heightfuse",
        description="Drift-free height from an autopilot's IMU and barometer.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in commands:
        importlib.import_module(f"companion.apps.{name}").add_parser(sub)
    return parser


def setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    logging.basicConfig(
        level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr
    )
    logging.getLogger().setLevel(level)  # also when logging was configured before


def main(argv: list[str] | None = None) -> int:
    parser = build_parser(requested(sys.argv[1:] if argv is None else argv))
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
