"""Numeric types shared by fusion/: the functions that take a float or an array of them."""

from __future__ import annotations

from typing import TypeVar

import numpy as np

Num = TypeVar("Num", float, np.ndarray)
"""A float, or a numpy array of floats, returned as the same kind."""


def finite_median(xs: list[float]) -> float:
    """The median of the finite values of ``xs``; NaN when there are none (no warning)."""
    a = np.asarray(xs, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else float("nan")
