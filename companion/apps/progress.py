"""Progress bars on long work (tqdm on stderr): bytes or samples of a large log, logs of a
fleet — and, when a bar was shown, the figures of the finished work in its last line.

``enabled``: True shows a bar whatever the size and wherever stderr goes (``--progress``),
False never (``--no-progress``), None when stderr is a terminal and the work is large.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, TypeVar

from tqdm import tqdm

T = TypeVar("T")
LARGE_LOG_BYTES = 8 << 20  # smaller logs read too fast for a bar to help (when automatic)


def wanted(enabled: bool | None, large: bool) -> bool:
    """Whether to show a bar (see the module docstring)."""
    if enabled is None:
        return large and sys.stderr.isatty()
    return enabled


class Progress:
    """A bar over ``total`` units of work; :attr:`tick` (``tick(done)``, or None without a
    bar) is the callback a reader calls; :meth:`finish` leaves the figures of the work in
    the bar's last line."""

    def __init__(self, total: float, desc: str, enabled: bool | None = None,
                 unit: str = "B", large: bool = True) -> None:
        self._bar = (tqdm(total=total, unit=unit, unit_scale=True, desc=desc,
                          file=sys.stderr, dynamic_ncols=True, mininterval=0.2)
                     if wanted(enabled, large) else None)
        self._done = 0.0

    @property
    def shown(self) -> bool:
        return self._bar is not None

    @property
    def tick(self) -> Callable[[float], None] | None:
        return self._tick if self._bar is not None else None

    def _tick(self, done: float) -> None:
        if self._bar is not None and done > self._done:
            self._bar.update(done - self._done)
            self._done = done

    def set_total(self, total: float, unit: str | None = None) -> None:
        """Another measure of the work from here on (ULog: samples once it is read)."""
        if self._bar is not None:
            self._bar.reset(total=total)
            if unit is not None:
                self._bar.unit = unit
            self._done = 0.0

    def finish(self, figures: str) -> None:
        """The work is done: the bar full, ``figures`` its last words."""
        if self._bar is not None:
            self._tick(float(self._bar.total or self._done))
            self._bar.set_postfix_str(figures, refresh=False)
            self._bar.close()
            self._bar = None

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class ByteProgress(Progress):
    """A bar over the bytes of ``path`` (automatic: when the file is large)."""

    def __init__(self, path: str | Path, enabled: bool | None = None) -> None:
        p = Path(path)
        size = p.stat().st_size
        super().__init__(size, p.name, enabled, large=size > LARGE_LOG_BYTES)


def items(it: Iterable[T], total: int, desc: str, enabled: bool | None = None,
          postfix: Callable[[T], str] | None = None) -> Iterator[T]:
    """``it`` with a bar over its items (automatic: several items, stderr a terminal);
    ``postfix(item)`` is shown after each item (the figures so far)."""
    bar: Any = tqdm(it, total=total, desc=desc, file=sys.stderr, dynamic_ncols=True,
                    unit=desc.rstrip("s") or "item",
                    disable=not wanted(enabled, total >= 2))
    for x in bar:
        if postfix is not None and not bar.disable:
            bar.set_postfix_str(postfix(x), refresh=False)
        yield x
    bar.close()
