"""Samples of several streams merged into one sequence of typed tuples, a block at a time.

The log readers without a receive clock (DataFlash, ULog) hand replay their streams as
column arrays; replay wants them one sample at a time in log order. :func:`merged` turns
``[(name, keys, columns), ...]`` — per stream the sort key of each row (its time, or its
byte offset in the file) and the columns of the tuple after the name — into
``(name, *values)`` tuples in key order (ties: the order of the streams given), converting
to Python floats one block at a time so that memory stays bounded.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

Stream = tuple[str, np.ndarray, Sequence[Any]]  # (name, sort keys, columns)


def merged(streams: Sequence[Stream], block: int = 65536) -> Iterator[tuple[Any, ...]]:
    """The rows of ``streams`` as ``(name, *columns)`` tuples in the order of their keys."""
    streams = [s for s in streams if len(s[1])]
    if not streams:
        return
    keys = np.concatenate([s[1] for s in streams])
    which = np.concatenate([np.full(len(s[1]), i, np.int16) for i, s in enumerate(streams)])
    order = which[np.argsort(keys, kind="stable")]
    cursor = [0] * len(streams)
    for b in range(0, order.size, block):
        part = order[b:b + block]
        counts = np.bincount(part, minlength=len(streams)).tolist()
        its = []
        for i, (name, _, cols) in enumerate(streams):
            lo, hi = cursor[i], cursor[i] + counts[i]
            cursor[i] = hi
            lists = [c[lo:hi].tolist() if isinstance(c, np.ndarray) else list(c[lo:hi])
                     for c in cols]
            its.append(zip([name] * (hi - lo), *lists, strict=True))
        for i in part.tolist():
            yield next(its[i])
