"""The DataFlash reader: ArduPilot ``.bin`` logs through pymavlink's DFReader, damage counted.

DFReader prints a line for every byte it skips in a damaged log ("bad header 0x.. at N"),
from Python and from its compiled indexer alike; :class:`DataflashReader` swallows that
chatter and counts it, so that a report can say how damaged the log was. It yields
DFReader's message objects (fields as attributes, ``get_type()``); :mod:`companion.decode`
turns the IMU, BARO, ATT and EV messages into samples. A DataFlash log has only the
vehicle's boot clock.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Protocol, TextIO

from pymavlink import DFReader

from companion.errors import UsageError

log = logging.getLogger(__name__)


class DataflashMessage(Protocol):
    """A DataFlash message as DFReader gives it: its type and its fields as attributes."""

    def get_type(self) -> str: ...
    def __getattr__(self, name: str) -> Any: ...  # the fields


class _Chatter(io.TextIOBase):
    """Swallows what DFReader prints about a damaged log ("bad header 0x.. at N", one
    line per byte it skips) and counts the lines, so that the report can say it."""

    def __init__(self) -> None:
        self.lines = 0
        self.first = ""

    def writable(self) -> bool:
        return True

    def write(self, s: str) -> int:
        n = s.count("\n")
        if n and not self.first and s.strip():
            self.first = s.strip().splitlines()[0]
        self.lines += n
        return len(s)


@contextlib.contextmanager
def _logging_to(stream: TextIO) -> Iterator[None]:
    """The companion's own log lines keep reaching the terminal (``stream``) while file
    descriptor 2 is captured: they are no complaint of the reader."""
    swapped = []
    for h in logging.getLogger().handlers:
        if isinstance(h, logging.StreamHandler) and h.stream in (sys.stderr, sys.__stderr__):
            swapped.append((h, h.setStream(stream)))
    try:
        yield
    finally:
        for h, old in swapped:
            h.setStream(old)


@contextlib.contextmanager
def _quiet(chatter: _Chatter) -> Iterator[None]:
    """DFReader's complaints — Python prints and its compiled indexer's writes to file
    descriptor 2 alike — go to ``chatter`` instead of the terminal (process-wide while
    the log is read: replay reads one log per process)."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real stderr (embedded): Python-level only
        with contextlib.redirect_stderr(chatter), contextlib.redirect_stdout(chatter):
            yield
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp, \
            os.fdopen(os.dup(saved), "w", buffering=1) as terminal, _logging_to(terminal):
        os.dup2(tmp.fileno(), 2)
        try:
            with contextlib.redirect_stderr(chatter), contextlib.redirect_stdout(chatter):
                yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            data = tmp.read().decode("utf-8", "replace")
            if data:
                chatter.write(data)


def open_dataflash(path: str | Path) -> DFReader.DFReader_binary:
    """pymavlink's DFReader on ``path``; UsageError when it cannot read it."""
    try:
        return DFReader.DFReader_binary(str(path), zero_time_base=False)
    except Exception as exc:
        raise UsageError(f"{path}: not a readable DataFlash log ({type(exc).__name__})") from exc


def iter_messages(reader: DFReader.DFReader_binary, types: Iterable[str]
                  ) -> Iterator[DataflashMessage]:
    """The log's messages of ``types`` in file order; stops quietly at a corrupt tail."""
    wanted = set(types)
    while True:
        try:  # recv_match with a type set skips the other types by DFReader's index
            m = reader.recv_match(type=wanted, strict=True)
        except Exception as exc:
            log.warning("DataFlash read stopped: %s", exc)
            return
        if m is None:
            return
        if m.get_type() in wanted:
            yield m




class DataflashReader:
    """The messages of ``types`` in a DataFlash log, in file order, with DFReader's
    complaints about damage counted (:attr:`complaints`, :attr:`first_complaint`) instead
    of printed. Iterate :meth:`messages` once."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._chatter = _Chatter()

    @property
    def complaints(self) -> int:
        return self._chatter.lines

    @property
    def first_complaint(self) -> str:
        return self._chatter.first

    def messages(self, types: Iterable[str]) -> Iterator[DataflashMessage]:
        """Open the log and yield its messages of ``types`` (UsageError: unreadable)."""
        with _quiet(self._chatter):
            reader = open_dataflash(self.path)
            yield from iter_messages(reader, types)
        if self._chatter.lines:
            log.warning("DataFlash log damaged: %d reader complaints (first: %s)",
                        self._chatter.lines, self._chatter.first)
