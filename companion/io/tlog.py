"""The tlog reader: MAVLink telemetry logs decoded fast, only the message types asked for.

A tlog (pymavlink / QGroundControl / MAVProxy) is a sequence of records::

    [uint64 big-endian receive time, µs since the Unix epoch][one MAVLink 1 or 2 frame]

Frames (https://mavlink.io/en/guide/serialization.html)::

    v1: FE len seq sys comp msgid(1)         payload[len] crc(2)
    v2: FD len incompat compat seq sys comp msgid(3) payload[len] crc(2) [signature(13)]

The checksum is CRC-16/MCRF4XX over everything after the magic byte, then the message's
CRC_EXTRA byte (a hash of its definition). MAVLink 2 drops trailing zero bytes of the
payload: a short payload is zero-padded back to the message's full size before unpacking.

This reader decodes exactly what pymavlink decodes for the types asked for (the message
definitions — wire format, CRC_EXTRA, field order — are taken from pymavlink's own
generated dialect, so they cannot disagree), checks every frame's CRC, skips signature
bytes, resynchronises after corrupt bytes with ``bytes.find`` on the magic bytes, and
counts a truncated last record. It yields small tuple-based records that look like
pymavlink message objects (``get_type()``, ``get_srcSystem()``, ``get_srcComponent()``,
the fields as attributes, ``_timestamp``), so the replay pipeline consumes both through
the same code.
"""

from __future__ import annotations

import binascii
import logging
import mmap
import operator
import os
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.bounds import plausible_receive_time_us
from companion.io.files import open_regular, read_head
from companion.mavlink import dialect, msg_id

_mcrf4xx_fast: Callable[[bytes, int], int] | None
try:  # pymavlink's own CRC backend (a pymavlink dependency)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx_fast
except ImportError:  # pragma: no cover - exercised only without fastcrc
    _mcrf4xx_fast = None

try:
    from collections import _tuplegetter  # type: ignore[attr-defined]
except ImportError:  # pragma: no cover
    _tuplegetter = None

log = logging.getLogger(__name__)

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
TS_LEN = 8
_TS = struct.Struct(">Q")
_CRC = struct.Struct("<H")

# bit-reversal of a byte: CRC-16/MCRF4XX is the reflected form of binascii.crc_hqx's
# CRC-16/CCITT (poly 0x1021), so crc_mcrf4xx(d) == rev16(crc_hqx(rev8(d), 0xFFFF))
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _rev16(x: int) -> int:
    return (_REV8[x & 0xFF] << 8) | _REV8[x >> 8]


def crc_mcrf4xx(data: bytes, crc: int = 0xFFFF) -> int:
    """MAVLink's X.25 checksum (CRC-16/MCRF4XX: reflected poly 0x8408, init 0xFFFF)."""
    if _mcrf4xx_fast is not None:
        return _mcrf4xx_fast(bytes(data), crc)
    return _rev16(binascii.crc_hqx(bytes(data).translate(_REV8), _rev16(crc)))


def crc_mcrf4xx_slow(data: bytes, crc: int = 0xFFFF) -> int:
    """The reference bitwise algorithm (mavlink's checksum.h), for the tests."""
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def _crc_fn() -> Callable[[bytes, int], int]:
    if _mcrf4xx_fast is not None:
        return _mcrf4xx_fast
    return lambda data, crc: _rev16(binascii.crc_hqx(data.translate(_REV8), _rev16(crc)))


# --------------------------------------------------------------------------- records

class _RecordBase(tuple[Any, ...]):
    """A decoded message: the fields in pymavlink's order, then sysid, compid, seq and the
    receive time. Attribute access and the ``get_*`` methods mirror pymavlink's objects."""

    __slots__ = ()
    if TYPE_CHECKING:  # the fields' getters are made per message type at run time
        def __getattr__(self, name: str) -> Any: ...
    _NAME = ""
    _MSGID = -1
    _FIELDNAMES: tuple[str, ...] = ()
    _NF = 0

    def get_type(self) -> str:
        return self._NAME

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's names
        return self._MSGID

    # the ids are ints by construction; no int() per call on the hot path
    def get_srcSystem(self) -> int:  # noqa: N802
        return self[self._NF]  # type: ignore[no-any-return]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self[self._NF + 1]  # type: ignore[no-any-return]

    def get_seq(self) -> int:
        return self[self._NF + 2]  # type: ignore[no-any-return]

    def get_fieldnames(self) -> tuple[str, ...]:
        return self._FIELDNAMES

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"mavpackettype": self._NAME}
        for i, name in enumerate(self._FIELDNAMES):
            d[name] = self[i]
        return d

    def __repr__(self) -> str:
        body = ", ".join(f"{n}={self[i]!r}" for i, n in enumerate(self._FIELDNAMES))
        return f"{self._NAME} {{{body}}}"


class _HeaderRecord(_RecordBase):
    """A message whose payload was not decoded (only who sent it, and when): what the
    pipeline needs of the streams it does not use, to count them and to fail over."""

    __slots__ = ()
    _HEADER_ONLY = True


_HEADER_CLASSES: dict[int, type] = {}


def header_record_class(name_or_id: str | int) -> type:
    spec = spec_for(name_or_id)
    cls = _HEADER_CLASSES.get(spec.msgid)
    if cls is None:
        cls = _HEADER_CLASSES[spec.msgid] = type(
            f"{spec.name}Header", (_HeaderRecord,),
            {"__slots__": (), "_NAME": spec.name, "_MSGID": spec.msgid, "_NF": 0,
             "_timestamp": _getter(3, "receive time, s since the epoch")})
    return cls


def _getter(i: int, doc: str) -> Any:
    """A fast read-only attribute for item ``i`` of a record (what namedtuple uses)."""
    if _tuplegetter is not None:
        return _tuplegetter(i, doc)
    return property(operator.itemgetter(i), doc=doc)  # pragma: no cover


@dataclass(slots=True)
class MessageSpec:
    """Everything needed to check and decode one message id (from pymavlink's dialect)."""

    msgid: int
    name: str
    crc_extra: int
    unpacker: struct.Struct
    size: int
    reorder: Reorder | None  # wire order -> fieldnames order (arrays as lists); None: same
    record: type


Reorder = Callable[[tuple[Any, ...]], tuple[Any, ...]]


def _make_reorder(cls: Any) -> Reorder | None:
    orders, lengths = list(cls.orders), list(cls.lengths)
    if all(n == 1 for n in lengths):
        if orders == list(range(len(orders))):
            return None  # already in order
        if len(orders) == 1:
            i0 = orders[0]
            return lambda t: (t[i0],)
        return operator.itemgetter(*orders)
    # arrays: wire element k of the type order[i] starts at sum(lengths[:order])
    spans = []
    for order in orders:
        length = lengths[order]
        tip = sum(lengths[:order])
        spans.append((tip, length))

    def reorder(t: tuple) -> tuple:
        out = []
        for tip, length in spans:
            f = t[tip]
            if length == 1 or isinstance(f, bytes):
                out.append(f)
            else:
                out.append(list(t[tip : tip + length]))
        return tuple(out)

    return reorder


def _make_spec(cls: Any) -> MessageSpec:
    name = cls.msgname if hasattr(cls, "msgname") else cls.name
    fieldnames = tuple(cls.fieldnames)
    nf = len(fieldnames)
    ns: dict[str, Any] = {
        "__slots__": (),
        "_NAME": name,
        "_MSGID": cls.id,
        "_FIELDNAMES": fieldnames,
        "_NF": nf,
    }
    for i, fname in enumerate(fieldnames):
        ns[fname] = _getter(i, fname)
    ns["_timestamp"] = _getter(nf + 3, "receive time, s since the epoch")
    record = type(f"{name}Record", (_RecordBase,), ns)
    has_strings = "s" in cls.unpacker.format.lstrip("<")
    if has_strings:  # pymavlink strips trailing NULs from char[] fields (none of ours)
        base_reorder = _make_reorder(cls)

        def strip(t: tuple[Any, ...], _r: Reorder | None = base_reorder) -> tuple[Any, ...]:
            t = _r(t) if _r is not None else t
            return tuple(x.rstrip(b"\x00") if isinstance(x, bytes) else x for x in t)

        reorder: Reorder | None = strip
    else:
        reorder = _make_reorder(cls)
    return MessageSpec(cls.id, name, cls.crc_extra, cls.unpacker, cls.unpacker.size,
                       reorder, record)


_SPECS: dict[int, MessageSpec] = {}


def crc_extras() -> dict[int, int]:
    """CRC_EXTRA of every message id the dialect knows."""
    return {mid: cls.crc_extra for mid, cls in dialect.mavlink_map.items()}


def spec_for(name_or_id: str | int) -> MessageSpec:
    """The decoding spec of one message (by name, e.g. "HIGHRES_IMU", or id)."""
    msgid = name_or_id if isinstance(name_or_id, int) else msg_id(name_or_id)
    if msgid not in dialect.mavlink_map:
        raise KeyError(f"unknown MAVLink message {name_or_id!r}")
    spec = _SPECS.get(msgid)
    if spec is None:
        spec = _SPECS[msgid] = _make_spec(dialect.mavlink_map[msgid])
    return spec


# --------------------------------------------------------------------------- stats

@dataclass(slots=True)
class ReadStats:
    """What the reader saw (frames counted whether decoded or not)."""

    bytes_total: int = 0
    frames: int = 0  # frames with a good CRC (or an unknown id in good alignment)
    decoded: int = 0  # records yielded
    v1_frames: int = 0
    v2_frames: int = 0
    signed_frames: int = 0
    crc_errors: int = 0  # candidate frames whose checksum failed
    bad_bytes: int = 0  # bytes skipped while resynchronising
    resyncs: int = 0
    unknown_ids: int = 0  # ids the dialect does not know (skipped by length)
    truncated_tail: int = 0  # bytes of an incomplete last record

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        return d


# --------------------------------------------------------------------------- reader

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
        self.extras = {k: bytes([v]) for k, v in crc_extras().items()}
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
        st = self.stats
        n = len(buf)
        st.bytes_total = n
        wanted = self.wanted
        headers = self.headers_only
        extras = self.extras
        crcf = _crc_fn()
        ts_unpack = _TS.unpack_from
        crc_unpack = _CRC.unpack_from
        find = buf.find
        progress = self.progress
        next_progress = 1 << 20
        pos = 0  # start of the current record (its timestamp)
        floor = 0  # no record may start before this (end of the last good frame)
        frames = decoded = v1 = v2 = signed = 0
        tail_start = -1  # start of a record that ran past the end (if nothing good follows)
        bad_at_tail = 0
        while True:
            m = pos + TS_LEN
            if m >= n:
                if pos < n:
                    st.truncated_tail += n - pos
                break
            magic = buf[m]
            ok = False
            end = 0
            if magic == MAGIC_V2:
                if m + 10 <= n:
                    plen = buf[m + 1]
                    iflags = buf[m + 2]
                    if not iflags & ~IFLAG_SIGNED:
                        msgid = buf[m + 7] | (buf[m + 8] << 8) | (buf[m + 9] << 16)
                        body_end = m + 10 + plen
                        end = body_end + 2 + (SIGNATURE_LEN if iflags & IFLAG_SIGNED else 0)
                        if end <= n:
                            extra = extras.get(msgid)
                            if extra is None:
                                # unknown id: accept only in good alignment (cannot check)
                                if end == n or (end + TS_LEN < n and buf[end + TS_LEN] in (
                                        MAGIC_V1, MAGIC_V2)):
                                    st.unknown_ids += 1
                                    pos = floor = end
                                    continue
                            elif crcf(extra, crcf(buf[m + 1 : body_end], 0xFFFF)) \
                                    == crc_unpack(buf, body_end)[0]:
                                ok = True
                                v2 += 1
                                if iflags & IFLAG_SIGNED:
                                    signed += 1
                                spec = wanted.get(msgid)
                                if spec is not None:
                                    payload = buf[m + 10 : body_end]
                                    if plen < spec.size:
                                        payload = payload + bytes(spec.size - plen)
                                    values = spec.unpacker.unpack_from(payload)
                                    ro = spec.reorder
                                    if ro is not None:
                                        values = ro(values)
                                    tus = ts_unpack(buf, pos)[0]
                                    decoded += 1
                                    yield tuple.__new__(spec.record, (
                                        *values, buf[m + 5], buf[m + 6], buf[m + 4],
                                        tus * 1.0e-6))
                                elif headers:
                                    hcls = headers.get(msgid)
                                    if hcls is not None:
                                        tus = ts_unpack(buf, pos)[0]
                                        yield tuple.__new__(hcls, (
                                            buf[m + 5], buf[m + 6], buf[m + 4], tus * 1.0e-6))
                            else:
                                st.crc_errors += 1
                        elif tail_start < 0:
                            tail_start, bad_at_tail = pos, st.bad_bytes
                elif tail_start < 0:
                    tail_start, bad_at_tail = pos, st.bad_bytes
            elif magic == MAGIC_V1:
                if m + 6 <= n:
                    plen = buf[m + 1]
                    msgid = buf[m + 5]
                    body_end = m + 6 + plen
                    end = body_end + 2
                    if end <= n:
                        extra = extras.get(msgid)
                        if extra is None:
                            if end == n or (end + TS_LEN < n and buf[end + TS_LEN] in (
                                    MAGIC_V1, MAGIC_V2)):
                                st.unknown_ids += 1
                                pos = floor = end
                                continue
                        elif crcf(extra, crcf(buf[m + 1 : body_end], 0xFFFF)) \
                                == crc_unpack(buf, body_end)[0]:
                            ok = True
                            v1 += 1
                            spec = wanted.get(msgid)
                            if spec is not None:
                                payload = buf[m + 6 : body_end]
                                if plen < spec.size:
                                    payload = payload + bytes(spec.size - plen)
                                values = spec.unpacker.unpack_from(payload)
                                ro = spec.reorder
                                if ro is not None:
                                    values = ro(values)
                                tus = ts_unpack(buf, pos)[0]
                                decoded += 1
                                yield tuple.__new__(spec.record, (
                                    *values, buf[m + 3], buf[m + 4], buf[m + 2],
                                    tus * 1.0e-6))
                            elif headers:
                                hcls = headers.get(msgid)
                                if hcls is not None:
                                    tus = ts_unpack(buf, pos)[0]
                                    yield tuple.__new__(hcls, (
                                        buf[m + 3], buf[m + 4], buf[m + 2], tus * 1.0e-6))
                        else:
                            st.crc_errors += 1
                    elif tail_start < 0:
                        tail_start, bad_at_tail = pos, st.bad_bytes
                elif tail_start < 0:
                    tail_start, bad_at_tail = pos, st.bad_bytes
            if ok:
                tail_start = -1
                frames += 1
                pos = floor = end
                if progress is not None and pos >= next_progress:
                    progress(pos)
                    next_progress = pos + (1 << 20)
                continue
            # resynchronise: the next magic byte with room for a timestamp before it
            start = max(m + 1, floor + TS_LEN)
            j1 = find(b"\xfd", start)
            j2 = find(b"\xfe", start)
            if j1 < 0:
                j = j2
            elif j2 < 0:
                j = j1
            else:
                j = min(j1, j2)
            st.resyncs += 1
            if j < 0:
                st.bad_bytes += n - pos
                break
            st.bad_bytes += j - TS_LEN - pos
            pos = j - TS_LEN
        if tail_start >= 0:  # nothing good after an incomplete record: a truncated tail
            st.bad_bytes = bad_at_tail
            st.truncated_tail = n - tail_start
        st.frames += frames
        st.decoded += decoded
        st.v1_frames += v1
        st.v2_frames += v2
        st.signed_frames += signed
        if progress is not None:
            progress(n)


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
