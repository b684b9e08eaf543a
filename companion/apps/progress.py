"""Progress bars on long work (tqdm on stderr): bytes of a large log, logs of a fleet."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from types import TracebackType
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")
LARGE_LOG_BYTES = 8 << 20  # smaller logs read too fast for a bar to help


class ByteProgress:
    """A bar over the bytes of ``path`` when ``enabled`` and the file is large; use
    :attr:`tick` (``tick(bytes_done)``, or None without a bar) as a reader's callback."""

    def __init__(self, path: str | Path, enabled: bool = True) -> None:
        p = Path(path)
        size = p.stat().st_size
        self._bar = (tqdm(total=size, unit="B", unit_scale=True, desc=p.name, file=sys.stderr,
                          leave=False) if enabled and size > LARGE_LOG_BYTES else None)
        self._done = 0

    @property
    def tick(self) -> Callable[[int], None] | None:
        return self._tick if self._bar is not None else None

    def _tick(self, pos: int) -> None:
        if self._bar is not None:
            self._bar.update(pos - self._done)
            self._done = pos

    def __enter__(self) -> ByteProgress:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._bar is not None:
            self._bar.close()


def items(it: Iterable[T], total: int, desc: str) -> Iterator[T]:
    """``it`` with a bar when there are several items and stderr is a terminal."""
    return iter(tqdm(it, total=total, desc=desc, file=sys.stderr, leave=False,
                     disable=total < 2 or not sys.stderr.isatty()))
