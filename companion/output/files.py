"""Output paths checked before the work, and written with one-line errors.

A replay that cannot write its CSV or its plot should say so at once, not after minutes of
work (or, worse, after the CSV was written but before the plot). :func:`check_writable`
tries the path the way the writer will use it, without blocking and without leaving a file
behind: a missing or read-only directory, a path that is a directory, ``/proc``, a FIFO
without a reader and a full device (``/dev/full``) are refused with one line naming the
option and the reason. :func:`write_error` turns an error met while writing later (a disk
that filled up meanwhile) into the same kind of line. :func:`check_distinct` refuses an
output that is one of the inputs, or another output (``replay LOG --out LOG`` would have
written the CSV over the log).
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
from collections.abc import Iterable
from pathlib import Path

from companion.errors import UsageError


def _why(exc: OSError) -> str:
    return exc.strerror or errno.errorcode.get(exc.errno or 0, "") or str(exc)


def _same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` name one file: a hard link, a symlink or another spelling of
    an existing file, or the same path once resolved."""
    with contextlib.suppress(OSError):
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def check_distinct(outputs: Iterable[tuple[str, str | Path | None]],
                   inputs: Iterable[str | Path] = ()) -> None:
    """UsageError (one line, before any work) when an output (``(option, path)``; None:
    not written) is one of the ``inputs`` or the same file as an earlier output."""
    ins = [Path(x) for x in inputs]
    seen: list[tuple[str, Path]] = []
    for option, path in outputs:
        if path is None:
            continue
        p = Path(path)
        if p.exists() and not p.is_file():
            continue  # a device or a pipe (/dev/null, /dev/stdout): nothing there to lose
        for q in ins:
            if _same_file(p, q):
                raise UsageError(f"{option} {p}: is the input {q} (it would be overwritten)")
        for other, q in seen:
            if _same_file(p, q):
                raise UsageError(f"{option} {p}: is {other} too (give each its own file)")
        seen.append((option, p))


def write_error(option: str, path: str | Path, exc: OSError) -> UsageError:
    """The one-line error for ``exc`` met writing ``path`` (given as ``option``)."""
    return UsageError(f"{option} {path}: cannot write ({_why(exc)})")


def check_writable(path: str | Path, option: str = "--out", *, make_parent: bool = False
                   ) -> None:
    """UsageError unless ``path`` can be written as a file (see the module docstring).

    ``make_parent``: create a missing parent directory (as the writers do). A path that
    does not exist yet is created for the test and removed again; an existing regular file
    is opened for appending and left as it is; a device or a pipe gets one byte (a full
    device refuses it, ``/dev/null`` takes it)."""
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{option} {p}: is a directory (give a file name)")
    parent = p.parent
    if make_parent and not parent.exists():
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"{option} {p}: cannot create its directory ({_why(exc)})"
                             ) from None
    existed = p.exists()
    flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND | getattr(os, "O_NONBLOCK", 0) \
        | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(p, flags, 0o666)
    except OSError as exc:
        if exc.errno == errno.ENXIO:  # a FIFO that nobody reads
            raise UsageError(f"{option} {p}: a pipe without a reader") from None
        raise write_error(option, p, exc) from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode) and not stat.S_ISFIFO(mode):
            os.write(fd, b"\n")  # a device: does it take a byte?
    except BlockingIOError:
        pass  # a pipe or a terminal that is busy now takes the output later
    except OSError as exc:
        raise write_error(option, p, exc) from None
    finally:
        os.close(fd)
        if not existed:
            with contextlib.suppress(OSError):
                p.unlink()


def check_directory(path: str | Path, option: str = "--out") -> Path:
    """The output directory of a fleet: created when missing, and a file can be made in
    it (UsageError otherwise)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{option} {p}: must be a directory when LOG is a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{option} {p}: cannot create the directory ({_why(exc)})") from None
    probe = p / f".heightfuse-write-test-{os.getpid()}"
    check_writable(probe, option)
    return p
