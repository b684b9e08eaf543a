"""The tlog reader: MAVLink telemetry logs decoded fast, only the message types asked for.

A tlog (pymavlink / QGroundControl / MAVProxy) is a sequence of records::

    [uint64 big-endian receive time, µs since the Unix epoch][one MAVLink 1 or 2 frame]

The frames are parsed by :func:`companion.io.frames.iter_frames`, the parser the live
datagram transport runs too: every frame's CRC checked, signature bytes skipped,
resynchronisation after corrupt bytes, a truncated last record counted. It yields small
tuple-based records that look like pymavlink message objects (``get_type()``,
``get_srcSystem()``, ``get_srcComponent()``, the fields as attributes, ``_timestamp``), so
the replay pipeline consumes both through the same code.
"""

from __future__ import annotations

import logging
import mmap
import os
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from companion.bounds import plausible_receive_time_us
from companion.io.files import open_regular, read_head
from companion.io.frames import (
    _TS,
    TS_LEN,
    MessageSpec,
    ReadStats,
    _RecordBase,
    crc_extra_bytes,
    crc_mcrf4xx,
    crc_mcrf4xx_slow,
    header_record_class,
    iter_frames,
    iter_windows,
    spec_for,
)
from companion.mavlink import dialect

__all__ = ["ReadStats", "TlogReader", "crc_mcrf4xx", "crc_mcrf4xx_slow", "looks_like_tlog",
           "read_tlog", "spec_for"]

log = logging.getLogger(__name__)

Buffer = bytes | mmap.mmap


def _open_buffer(source: str | Path | bytes | bytearray | memoryview | mmap.mmap
                 ) -> tuple[Buffer, Callable[[], None] | None]:
    """(buffer, closer) for a path (memory-mapped), a caller's map, or an in-memory bytes
    object."""
    if isinstance(source, mmap.mmap):
        return source, None  # the caller's: it closes it (and may release its pages)
    if isinstance(source, bytes | bytearray | memoryview):
        return bytes(source), None
    p = Path(source)
    fh = os.fdopen(open_regular(p, OSError), "rb")  # never blocks on a FIFO
    try:
        size = os.fstat(fh.fileno()).st_size
        if size == 0:
            fh.close()
            return b"", None
        mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError):
        data = fh.read()
        fh.close()
        return data, None

    def closer() -> None:
        mm.close()
        fh.close()

    return mm, closer


class TlogReader:
    """Iterate the records of a tlog, decoding only ``types`` (names; None: all known).

    >>> reader = TlogReader("flight.tlog", types={"HIGHRES_IMU", "SCALED_PRESSURE"})
    >>> for msg in reader:            # pymavlink-like records in file order
    ...     msg.get_type(), msg.get_srcSystem(), msg._timestamp, msg.time_usec
    >>> reader.stats                  # ReadStats: frames, CRC errors, bad bytes, ...

    Every frame's CRC is checked (frames of types not asked for too, so that a corrupt
    length byte cannot make the reader skip good frames). A frame is accepted only with a
    good CRC; then the record after it is expected right behind it. Anything else is
    skipped by searching for the next magic byte and counted.
    """

    def __init__(
        self,
        source: str | Path | bytes | bytearray | mmap.mmap,
        types: Iterable[str] | None = None,
        progress: Callable[[int], None] | None = None,
    ) -> None:
        self.source = source
        self.wanted: dict[int, MessageSpec] = {}
        if types is None:
            for msgid in dialect.mavlink_map:
                self.wanted[msgid] = spec_for(msgid)
        else:
            for name in types:
                spec = spec_for(name)
                self.wanted[spec.msgid] = spec
        self.extras = crc_extra_bytes()
        self.headers_only: dict[int, type] = {}  # ids yielded without their payload
        self.stats = ReadStats()
        self.progress = progress  # callable(bytes_done) or None

    def set_plan(self, full: Iterable[str], header_only: Iterable[str] = ()) -> None:
        """Change what is decoded from now on (also while iterating): ``full`` types with
        their fields, ``header_only`` types as header records (type, sysid, compid, seq,
        receive time), everything else only checked and counted."""
        specs = {spec_for(n).msgid: spec_for(n) for n in full}
        headers = {spec_for(n).msgid: header_record_class(n) for n in header_only}
        for k in [k for k in headers if k in specs]:
            del headers[k]
        self.wanted.clear()
        self.wanted.update(specs)
        self.headers_only.clear()
        self.headers_only.update(headers)

    def __iter__(self) -> Iterator[_RecordBase]:
        buf, closer = _open_buffer(self.source)
        try:
            yield from self._scan(buf)
        finally:
            if closer is not None:
                closer()

    def _scan(self, buf: Buffer) -> Iterator[_RecordBase]:
        self.stats.bytes_total = len(buf)
        if isinstance(buf, mmap.mmap):  # a window at a time, as bytes: faster to parse
            yield from iter_windows(buf, self.stats, self.wanted, self.headers_only,
                                    self.extras, ts_len=TS_LEN, progress=self.progress)
        else:
            yield from iter_frames(buf, self.stats, self.wanted, self.headers_only,
                                   self.extras, ts_len=TS_LEN, progress=self.progress)


def read_tlog(source: str | Path | bytes, types: Iterable[str] | None = None
              ) -> tuple[list[_RecordBase], ReadStats]:
    """All records of ``types`` as a list, and the reader's counters."""
    reader = TlogReader(source, types)
    records = list(reader)
    return records, reader.stats


def looks_like_tlog(source: str | Path | bytes, probe_bytes: int = 65536) -> bool:
    """True when the first ``probe_bytes`` of a file (or of ``source`` bytes already
    read) hold at least one CRC-valid record whose timestamp is a plausible epoch time
    (1990..2100)."""
    if isinstance(source, bytes):
        head = source[:probe_bytes]
    else:
        head, _ = read_head(source, probe_bytes, OSError)
    if len(head) < TS_LEN + 8:
        return False
    reader = TlogReader(head, types=())
    for _ in reader:
        pass
    if reader.stats.frames == 0:
        return False
    # the first good frame's timestamp must be plausible
    pos = 0
    for _ in range(64):
        j = min(x for x in (head.find(b"\xfd", pos + TS_LEN), head.find(b"\xfe", pos + TS_LEN),
                            len(head)) if x >= 0)
        if j >= len(head):
            break
        tus = _TS.unpack_from(head, j - TS_LEN)[0]
        if plausible_receive_time_us(tus):
            return True
        pos = j - TS_LEN + 1
    return False
