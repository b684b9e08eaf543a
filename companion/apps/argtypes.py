"""Argument types for the command line: numbers that must be positive (or at least zero)
are checked where argparse reads them, so a bad one is the usual one-line usage error
(``error: argument --duration: expected a positive number, got '-1'``, exit 2) instead of
a run of no length, a division by zero or a traceback later.

Each is a plain function ``str -> value`` for ``add_argument(type=...)``; NaN and ±inf are
never a duration, a rate or a count.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _number(text: str, kind: Callable[[str], float], what: str, ok: Callable[[float], bool]
            ) -> float:
    try:
        x = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not (math.isfinite(x) and ok(x)):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return x


def positive_float(text: str) -> float:
    """A finite number > 0 (a duration, a rate, a factor)."""
    return _number(text, float, "a positive number", lambda x: x > 0.0)


def non_negative_float(text: str) -> float:
    """A finite number ≥ 0 (a start time)."""
    return _number(text, float, "a number ≥ 0", lambda x: x >= 0.0)


def positive_int(text: str) -> int:
    """An integer ≥ 1 (a count of seeds, members, runs, processes)."""
    return int(_number(text, int, "an integer ≥ 1", lambda x: x >= 1))


def non_negative_int(text: str) -> int:
    """An integer ≥ 0 (a random seed)."""
    return int(_number(text, int, "an integer ≥ 0", lambda x: x >= 0))


def positive_int_list(text: str) -> list[int]:
    """Comma-separated integers ≥ 1 (``--jobs 1,2``); empty: none."""
    return [positive_int(part.strip()) for part in text.split(",") if part.strip()]
