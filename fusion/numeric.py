"""Numeric types shared by fusion/: the functions that take a float or an array of them."""

from __future__ import annotations

from typing import TypeVar

import numpy as np

Num = TypeVar("Num", float, np.ndarray)
"""A float, or a numpy array of floats, returned as the same kind."""
