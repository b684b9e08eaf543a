"""Opening the files a log reader reads: regular files only, checked before any read.

A FIFO, a terminal or a device named as a log would block a reader (or feed it for ever);
a directory cannot be read. :func:`open_regular` opens without blocking and refuses
anything but a regular file at once, with one line that names the file.
:class:`MappedLog` maps one read-only and lets its reader release the pages it has passed,
so that reading a log of any size keeps the resident memory bounded.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import stat
from collections.abc import Callable
from types import TracebackType

import numpy as np


def open_regular(path: str | os.PathLike[str], error: type[Exception]) -> int:
    """A read-only descriptor on ``path`` if it is a regular file (a FIFO, a device or a
    directory gives ``error`` at once: opened non-blocking, checked before any read)."""
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except (OSError, ValueError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise error(f"{path}: cannot open ({why})") from None
    try:
        mode = os.fstat(fd).st_mode
    except OSError as exc:
        os.close(fd)
        raise error(f"{path}: cannot stat ({exc.strerror})") from None
    if not stat.S_ISREG(mode):
        os.close(fd)
        raise error(f"{path}: not a regular file")
    with contextlib.suppress(OSError):  # reads may block as usual (a regular file's never)
        os.set_blocking(fd, True)
    return fd


def read_head(path: str | os.PathLike[str], n: int, error: type[Exception]
              ) -> tuple[bytes, int]:
    """The first ``n`` bytes of a regular file and its size (``error`` otherwise)."""
    fd = open_regular(path, error)
    try:
        size = os.fstat(fd).st_size
        head = os.read(fd, n)
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from None
    finally:
        os.close(fd)
    return head, size


ZERO_SCAN = 8 << 20  # bytes searched (or checked) at a time before pages are released


def zero_runs(mm: mmap.mmap, min_len: int, release: Callable[[int], None] | None = None
              ) -> list[tuple[int, int]]:
    """(start, end) of every run of at least ``min_len`` zero bytes (an SD card's
    preallocated tail, a block never written), found at memory speed; ``release(pos)`` is
    called as the search passes (a :class:`MappedLog`'s, to keep memory bounded)."""
    n = len(mm)
    needle = bytes(min_len)
    runs: list[tuple[int, int]] = []
    pos = 0
    while pos < n:
        stop = min(n, pos + ZERO_SCAN + min_len)
        i = mm.find(needle, pos, stop)
        if i < 0:
            pos = stop - min_len + 1 if stop < n else n
            if release is not None:
                release(pos)
            continue
        j = i + min_len
        while j < n:
            chunk = np.frombuffer(mm, np.uint8, count=min(ZERO_SCAN, n - j), offset=j)
            nz = np.flatnonzero(chunk)
            del chunk
            if nz.size:
                j += int(nz[0])
                break
            j = min(n, j + ZERO_SCAN)
            if release is not None:
                release(j)
        runs.append((i, j))
        pos = j
    return runs


class MappedLog:
    """A regular file mapped read-only (``error`` for anything else). :meth:`release_below`
    drops the pages before an offset from this process's resident set (the data stays in
    the page cache); :meth:`segment` maps a part of it; use as a context manager."""

    def __init__(self, path: str | os.PathLike[str], error: type[Exception]) -> None:
        self.path = path
        self.fd = open_regular(path, error)
        try:
            self.size = os.fstat(self.fd).st_size
            self.mm: mmap.mmap | None = (mmap.mmap(self.fd, 0, access=mmap.ACCESS_READ)
                                         if self.size else None)
        except (OSError, ValueError) as exc:
            os.close(self.fd)
            raise error(f"{path}: cannot map ({exc})") from None
        self._released = 0
        self._can_release = hasattr(mmap, "MADV_DONTNEED")

    def release_below(self, pos: int) -> None:
        mm = self.mm
        if mm is None or not self._can_release:
            return
        end = (min(pos, self.size) // mmap.PAGESIZE) * mmap.PAGESIZE
        if end > self._released:
            try:
                mm.madvise(mmap.MADV_DONTNEED, self._released, end - self._released)
            except (OSError, ValueError):
                self._can_release = False
            self._released = end

    def segment(self, start: int, end: int) -> tuple[mmap.mmap, int]:
        """A map of [start, end) beginning up to a page earlier (maps start on a page
        boundary), and where ``start`` lies in it."""
        grain = mmap.ALLOCATIONGRANULARITY
        base = (start // grain) * grain
        return mmap.mmap(self.fd, end - base, access=mmap.ACCESS_READ, offset=base), \
            start - base

    def close(self) -> None:
        if self.mm is not None:
            with contextlib.suppress(BufferError):  # a view still alive: the GC closes it
                self.mm.close()
            self.mm = None
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> MappedLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
