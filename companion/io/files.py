"""Opening the files a log reader reads: regular files only, checked before any read.

A FIFO, a terminal or a device named as a log would block a reader (or feed it for ever);
a directory cannot be read. :func:`open_regular` opens without blocking and refuses
anything but a regular file at once, with one line that names the file.
"""

from __future__ import annotations

import contextlib
import os
import stat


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
