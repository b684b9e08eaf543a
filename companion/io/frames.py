"""MAVLink frames: the one parser of MAVLink 1 and 2 frames in a buffer, and its records.

Both the tlog reader (:mod:`companion.io.tlog`: every frame preceded by an 8-byte receive
time) and the live datagram transport (:mod:`companion.io.udp_transport`: frames back to
back in a datagram, all with the datagram's arrival time) run :func:`iter_frames`, so the
two can never disagree on what a frame is. Frames
(https://mavlink.io/en/guide/serialization.html)::

    v1: FE len seq sys comp msgid(1)         payload[len] crc(2)
    v2: FD len incompat compat seq sys comp msgid(3) payload[len] crc(2) [signature(13)]

The checksum is CRC-16/MCRF4XX over everything after the magic byte, then the message's
CRC_EXTRA byte (a hash of its definition). MAVLink 2 drops trailing zero bytes of the
payload: a short payload is zero-padded back to the message's full size before unpacking.

The parser decodes exactly what pymavlink decodes for the types asked for (the message
definitions — wire format, CRC_EXTRA, field order — are taken from pymavlink's own
generated dialect, so they cannot disagree), checks every frame's CRC, resynchronises after
corrupt bytes with ``bytes.find`` on the magic bytes, and counts everything it skips. A
frame is accepted only with a good CRC (or, for an id the dialect does not know, in good
alignment: the next frame starts right behind it). With a :class:`SignaturePolicy` a frame
must also carry a valid MAVLink 2 signature; without one the signature bytes are skipped.

Records are small tuples that look like pymavlink message objects (``get_type()``,
``get_srcSystem()``, ``get_srcComponent()``, ``get_seq()``, the fields as attributes) and
carry their receive time as ``_timestamp`` (and as ``t``, with ``msg`` the record itself,
so a live record is its own :class:`~companion.io.transport.Arrival`).
"""

from __future__ import annotations

import binascii
import operator
import struct
from collections.abc import Callable, Generator, Iterator, Mapping
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Protocol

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

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
TS_LEN = 8  # a tlog record's receive time before each frame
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


def crc_fn() -> Callable[[bytes, int], int]:
    """The fastest CRC-16/MCRF4XX available (``crc_fn()(data, 0xFFFF)``)."""
    if _mcrf4xx_fast is not None:
        return _mcrf4xx_fast
    return lambda data, crc: _rev16(binascii.crc_hqx(data.translate(_REV8), _rev16(crc)))


_CRCF = crc_fn()  # chosen once: the one-frame path runs per datagram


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


def _itself(rec: Any) -> Any:
    return rec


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
             "_timestamp": _getter(3, "receive time, s"), "t": _getter(3, "receive time, s"),
             "msg": property(_itself)})
    return cls


def _getter(i: int, doc: str) -> Any:
    """A fast read-only attribute for item ``i`` of a record (what namedtuple uses)."""
    if _tuplegetter is not None:
        return _tuplegetter(i, doc)
    return property(operator.itemgetter(i), doc=doc)  # pragma: no cover


Reorder = Callable[[tuple[Any, ...]], tuple[Any, ...]]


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
    arrival: bool  # records have ``t`` and ``msg`` (no field of those names)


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
    ns["_timestamp"] = _getter(nf + 3, "receive time, s")
    arrival = "t" not in fieldnames and "msg" not in fieldnames  # MANUAL_CONTROL has a t
    if arrival:
        ns["t"] = _getter(nf + 3, "receive time, s")
        ns["msg"] = property(_itself)
    record = type(f"{name}Record", (_RecordBase,), ns)
    has_strings = "s" in cls.unpacker.format.lstrip("<")
    if has_strings:  # pymavlink strips trailing NULs from char[] fields
        base_reorder = _make_reorder(cls)

        def strip(t: tuple[Any, ...], _r: Reorder | None = base_reorder) -> tuple[Any, ...]:
            t = _r(t) if _r is not None else t
            return tuple(x.rstrip(b"\x00") if isinstance(x, bytes) else x for x in t)

        reorder: Reorder | None = strip
    else:
        reorder = _make_reorder(cls)
    return MessageSpec(cls.id, name, cls.crc_extra, cls.unpacker, cls.unpacker.size,
                       reorder, record, arrival)


_SPECS: dict[int, MessageSpec] = {}


def crc_extras() -> dict[int, int]:
    """CRC_EXTRA of every message id the dialect knows."""
    return {mid: cls.crc_extra for mid, cls in dialect.mavlink_map.items()}


def crc_extra_bytes() -> dict[int, bytes]:
    """CRC_EXTRA of every message id as the one byte the checksum continues with."""
    return {k: bytes([v]) for k, v in crc_extras().items()}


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
    """What the parser saw (frames counted whether decoded or not)."""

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
    refused: int = 0  # frames the signature policy refused (unsigned, bad signature)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class SignaturePolicy(Protocol):
    """Decides on every frame with a good CRC when a signing key is in use
    (:class:`companion.io.signing.Verifier`): True to accept it."""

    def accept(self, buf: Any, start: int, end: int, signed: bool, sysid: int,
               compid: int) -> bool: ...


# --------------------------------------------------------------------------- the parser

def iter_frames(
    buf: Any,
    stats: ReadStats,
    wanted: Mapping[int, MessageSpec],
    headers: Mapping[int, type],
    extras: Mapping[int, bytes],
    *,
    ts_len: int = TS_LEN,
    arrival: float = 0.0,
    progress: Callable[[int], None] | None = None,
    policy: SignaturePolicy | None = None,
    stop: int | None = None,
) -> Generator[_RecordBase, None, tuple[int, bool]]:
    """The records of the frames in ``buf`` (bytes or a memory map), in order.

    ``ts_len`` 8: tlog records (an 8-byte big-endian µs receive time before each frame,
    which becomes the record's time in seconds); 0: bare frames (a datagram, a stream
    chunk) whose records all carry ``arrival``. ``wanted``: the specs of the ids decoded
    with their fields; ``headers``: ids yielded as header records; everything else is only
    checked and counted. ``wanted`` and ``headers`` are read as the iteration goes (a
    reader may change them between records). ``policy``: the signing policy (None: no key,
    signatures are skipped unverified). Counters go to ``stats``.

    ``stop``: ``buf`` is a window of a longer buffer that goes on behind it (see
    :func:`iter_windows`; it must reach :data:`WINDOW_OVERLAP` bytes beyond ``stop``): no
    record starting at or after ``stop`` is read, and the generator returns (where the
    next record starts, whether the search for a magic byte must go on from the window's
    end first). Without it the buffer is all there is: ``(len(buf), False)``.
    """
    st = stats
    n = len(buf)
    crcf = crc_fn()
    ts_unpack = _TS.unpack_from
    crc_unpack = _CRC.unpack_from
    find = buf.find
    next_progress = 1 << 20
    pos = 0  # start of the current record (its timestamp, when there is one)
    floor = 0  # no record may start before this (end of the last good frame)
    frames = decoded = v1 = v2 = signed = 0
    tail_start = -1  # start of a record that ran past the end (if nothing good follows)
    bad_at_tail = 0
    searching = False  # (windows) the magic byte search goes on behind the window
    while True:
        if stop is not None and pos >= stop:
            break
        m = pos + ts_len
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
                            if end == n or (end + ts_len < n and buf[end + ts_len] in (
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
                            if policy is not None and not policy.accept(
                                    buf, m, end, bool(iflags & IFLAG_SIGNED), buf[m + 5],
                                    buf[m + 6]):
                                st.refused += 1
                            else:
                                spec = wanted.get(msgid)
                                if spec is not None:
                                    if plen < spec.size:
                                        values = spec.unpacker.unpack(
                                            buf[m + 10 : body_end] + bytes(spec.size - plen))
                                    else:
                                        values = spec.unpacker.unpack_from(buf, m + 10)
                                    ro = spec.reorder
                                    if ro is not None:
                                        values = ro(values)
                                    decoded += 1
                                    yield tuple.__new__(spec.record, (
                                        *values, buf[m + 5], buf[m + 6], buf[m + 4],
                                        ts_unpack(buf, pos)[0] * 1.0e-6 if ts_len
                                        else arrival))
                                elif headers:
                                    hcls = headers.get(msgid)
                                    if hcls is not None:
                                        yield tuple.__new__(hcls, (
                                            buf[m + 5], buf[m + 6], buf[m + 4],
                                            ts_unpack(buf, pos)[0] * 1.0e-6 if ts_len
                                            else arrival))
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
                        if end == n or (end + ts_len < n and buf[end + ts_len] in (
                                MAGIC_V1, MAGIC_V2)):
                            st.unknown_ids += 1
                            pos = floor = end
                            continue
                    elif crcf(extra, crcf(buf[m + 1 : body_end], 0xFFFF)) \
                            == crc_unpack(buf, body_end)[0]:
                        ok = True
                        v1 += 1
                        if policy is not None and not policy.accept(
                                buf, m, end, False, buf[m + 3], buf[m + 4]):
                            st.refused += 1
                        else:
                            spec = wanted.get(msgid)
                            if spec is not None:
                                if plen < spec.size:
                                    values = spec.unpacker.unpack(
                                        buf[m + 6 : body_end] + bytes(spec.size - plen))
                                else:
                                    values = spec.unpacker.unpack_from(buf, m + 6)
                                ro = spec.reorder
                                if ro is not None:
                                    values = ro(values)
                                decoded += 1
                                yield tuple.__new__(spec.record, (
                                    *values, buf[m + 3], buf[m + 4], buf[m + 2],
                                    ts_unpack(buf, pos)[0] * 1.0e-6 if ts_len else arrival))
                            elif headers:
                                hcls = headers.get(msgid)
                                if hcls is not None:
                                    yield tuple.__new__(hcls, (
                                        buf[m + 3], buf[m + 4], buf[m + 2],
                                        ts_unpack(buf, pos)[0] * 1.0e-6 if ts_len
                                        else arrival))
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
        start = max(m + 1, floor + ts_len)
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
            if stop is not None:  # no magic byte up to the window's end: search on behind it
                nxt = max(pos, n - ts_len)
                st.bad_bytes += nxt - pos
                pos = nxt
                searching = True
                break
            st.bad_bytes += n - pos
            pos = n
            break
        st.bad_bytes += j - ts_len - pos
        pos = j - ts_len
    st.frames += frames
    st.decoded += decoded
    st.v1_frames += v1
    st.v2_frames += v2
    st.signed_frames += signed
    if stop is not None:
        return pos, searching
    if tail_start >= 0:  # nothing good after an incomplete record: a truncated tail
        st.bad_bytes = bad_at_tail
        st.truncated_tail = n - tail_start
    if progress is not None:
        progress(n)
    return n, False


NOT_ONE_FRAME: Any = object()  # one_frame(): not the common case, ask iter_frames


def one_frame(
    buf: bytes,
    stats: ReadStats,
    wanted: Mapping[int, MessageSpec],
    extras: Mapping[int, bytes],
    arrival: float,
    policy: SignaturePolicy | None = None,
) -> Any:
    """The fast path of ``iter_frames(buf, stats, wanted, {}, extras, ts_len=0,
    arrival=arrival, policy=policy)`` for the common datagram: exactly one MAVLink 2 frame
    of a known id with a good checksum. Returns its record, or None when it yields none
    (a type not wanted, a frame the policy refused), the counters moved as the generator
    moves them; :data:`NOT_ONE_FRAME` (nothing counted) for anything else — MAVLink 1,
    several frames, an unknown id, a bad checksum, garbage — which the caller gives to
    :func:`iter_frames`, the reference this is tested equal to."""
    n = len(buf)
    if n < 12 or buf[0] != MAGIC_V2:
        return NOT_ONE_FRAME
    plen = buf[1]
    iflags = buf[2]
    if iflags & ~IFLAG_SIGNED:
        return NOT_ONE_FRAME
    body_end = 10 + plen
    signed = iflags == IFLAG_SIGNED
    if body_end + (2 + SIGNATURE_LEN if signed else 2) != n:
        return NOT_ONE_FRAME
    msgid = buf[7] | (buf[8] << 8) | (buf[9] << 16)
    extra = extras.get(msgid)
    if extra is None:
        return NOT_ONE_FRAME
    crcf = _CRCF
    if crcf(extra, crcf(buf[1:body_end], 0xFFFF)) != _CRC.unpack_from(buf, body_end)[0]:
        return NOT_ONE_FRAME
    stats.frames += 1
    stats.v2_frames += 1
    if signed:
        stats.signed_frames += 1
    if policy is not None and not policy.accept(buf, 0, n, signed, buf[5], buf[6]):
        stats.refused += 1
        return None
    spec = wanted.get(msgid)
    if spec is None:
        return None
    if plen < spec.size:
        values = spec.unpacker.unpack(buf[10:body_end] + bytes(spec.size - plen))
    else:
        values = spec.unpacker.unpack_from(buf, 10)
    ro = spec.reorder
    if ro is not None:
        values = ro(values)
    stats.decoded += 1
    return tuple.__new__(spec.record, (*values, buf[5], buf[6], buf[4], arrival))


WINDOW = 1 << 20  # bytes of a memory-mapped log copied and parsed at a time ...
WINDOW_OVERLAP = 4096  # ... and read beyond it (more than the longest record: 301 bytes)


def iter_windows(
    buf: Any,
    stats: ReadStats,
    wanted: Mapping[int, MessageSpec],
    headers: Mapping[int, type],
    extras: Mapping[int, bytes],
    *,
    ts_len: int = TS_LEN,
    progress: Callable[[int], None] | None = None,
    window: int = WINDOW,
) -> Iterator[_RecordBase]:
    """:func:`iter_frames` over a memory map a ``window`` of bytes at a time, each copied
    out as ``bytes`` (parsing bytes is about twice as fast as parsing the map): the same
    records and counters as one pass over the whole buffer (the reference, tested
    against it), with only a window of the log in memory. ``progress(bytes done)`` after
    each window."""
    n = len(buf)
    base = 0
    while base + window + WINDOW_OVERLAP < n:
        nxt, searching = yield from iter_frames(
            buf[base:base + window + WINDOW_OVERLAP], stats, wanted, headers, extras,
            ts_len=ts_len, stop=window)
        base += nxt
        if searching:  # the window's end was searched for a magic byte: go on from there
            j1 = buf.find(b"\xfd", base + ts_len)
            j2 = buf.find(b"\xfe", base + ts_len)
            j = j2 if j1 < 0 else j1 if j2 < 0 else min(j1, j2)
            if j < 0:
                stats.bad_bytes += n - base
                if progress is not None:
                    progress(n)
                return
            stats.bad_bytes += j - ts_len - base
            base = j - ts_len
        if progress is not None:
            progress(base)
    last = base
    yield from iter_frames(buf[last:n], stats, wanted, headers, extras, ts_len=ts_len,
                           progress=None if progress is None
                           else (lambda pos: progress(last + pos)))
