"""ArduPilot DataFlash (.bin) logs, read as hostile input at memory speed.

A DataFlash log is a stream of records without checksums::

    A3 95 <type:uint8> <body: length − 3 bytes>

``FMT`` records (type 128, 89 bytes: ``Type:B Length:B Name:n Format:N Columns:Z``) define
each other type: its total record length, a 4-character name, one format character per
field and the comma-separated column names. ``FMTU`` (unit and multiplier ids per column),
``UNIT`` (id → unit name) and ``MULT`` (id → multiplier) describe the columns; they are
metadata only (:meth:`DataFlashLog.units`), never applied to the values, as in pymavlink.

The format characters and their scalings are pymavlink's ``DFReader.FORMAT_TO_STRUCT``
(ArduPilot's ``AP_Logger/LogStructure.h``)::

    b int8    B uint8    h int16   H uint16   i int32   I uint32   q int64   Q uint64
    f float32 d float64  g float16 (returned as float32)
    n char[4] N char[16] Z char[64] (str: cut at the first NUL, UTF-8 else Latin-1)
    c int16 ×0.01  C uint16 ×0.01  e int32 ×0.01  E uint32 ×0.01  L int32 ×1e-7 (degrees)
    M uint8 flight mode (ArduPilot's type; pymavlink unpacks it signed)
    a int16[32]

A scaled value is ``raw / (1 / multiplier)`` in float64, pymavlink's exact arithmetic.

How damage is handled (every case is counted in :class:`DataFlashStats`):

* bytes that are not part of a record (garbage, an SD card's zero-filled preallocated
  tail) are skipped by searching for the next ``A3 95`` with ``mmap.find`` (memchr speed,
  nothing printed, nothing buffered);
* a header whose type has no valid ``FMT`` is skipped (``unknown``) and the search goes on;
* a record running past the end of the file ends the log (``truncated``);
* a ``FMT`` with an unknown format character, a length that does not match its format,
  or one redefining ``FMT`` itself is refused (``bad_formats``) and any earlier definition
  kept; a ``FMT`` that changes a type's definition starts a new version of it
  (``redefinitions``);
* duplicate column names are kept apart: the first keeps the name, a later one is named
  ``<name>_<field index>`` (``duplicate_columns``); missing or unusable names become
  ``col<field index>`` (``renamed_columns``).

Records carry no checksum: a record cut short in the middle of the file swallows the start
of the next one (its values are then whatever the bytes say), exactly as ArduPilot's own
tools read it. Values are only ever the bytes' own: a float is NaN only where the log holds
a NaN; nothing is filled in.

Speed and memory: one pass finds candidate headers window by window with numpy, follows the
record chain (a short Python loop over candidate indices, vectorised where no ``FMT`` can
change a length) and keeps, per format version, the byte offsets of its records. Columns
are then gathered per type with one numpy fancy index over a strided view of the mapped
file and viewed through a packed structured dtype. Pages of the mapping are released
behind the scan and the gathers, so resident memory stays bounded on logs of any size.

:func:`reference_records` is the plain, byte-by-byte reference of the same rules, which the
tests hold the fast path to.
"""

from __future__ import annotations

import bisect
import contextlib
import logging
import mmap
import operator
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from companion.io.files import open_regular

log = logging.getLogger(__name__)

HEAD1 = 0xA3
HEAD2 = 0x95
HEADER = bytes((HEAD1, HEAD2))
HEADER_LEN = 3
FMT_TYPE = 0x80
FMT_LEN = 89
FMT_FORMAT = "BBnNZ"
FMT_COLUMNS = ("Type", "Length", "Name", "Format", "Columns")
_FMT_BODY = struct.Struct("<BB4s16s64s")
WINDOW = 8 << 20  # bytes searched for headers per numpy pass
MAX_NOTES = 20
FAULT_AROUND = 1 << 20  # bytes released beyond a gather's records, either side
FIND_STRETCH = 8 << 20  # bytes searched per mmap.find before pages are released
SLOW_GAP = 64  # candidates between FMT headers below which they are walked one by one

# format character -> (struct code, numpy dtype, kind, multiplier)
FORMATS: dict[str, tuple[str, Any, str, float | None]] = {
    "a": ("32h", ("<i2", (32,)), "array", None),
    "b": ("b", "i1", "int", None),
    "B": ("B", "u1", "int", None),
    "g": ("e", "<f2", "float", None),
    "h": ("h", "<i2", "int", None),
    "H": ("H", "<u2", "int", None),
    "i": ("i", "<i4", "int", None),
    "I": ("I", "<u4", "int", None),
    "f": ("f", "<f4", "float", None),
    "d": ("d", "<f8", "float", None),
    "n": ("4s", "S4", "str", None),
    "N": ("16s", "S16", "str", None),
    "Z": ("64s", "S64", "str", None),
    "c": ("h", "<i2", "scaled", 0.01),
    "C": ("H", "<u2", "scaled", 0.01),
    "e": ("i", "<i4", "scaled", 0.01),
    "E": ("I", "<u4", "scaled", 0.01),
    "L": ("i", "<i4", "scaled", 1.0e-7),
    "M": ("B", "u1", "int", None),
    "q": ("q", "<i8", "int", None),
    "Q": ("Q", "<u8", "int", None),
}
_RESERVED = frozenset({"get_type", "get_fieldnames", "to_dict", "count", "index", "get_offset"})


class DataFlashError(ValueError):
    """The file cannot be read as a DataFlash log (one line, names the file)."""


@dataclass(frozen=True)
class FormatInfo:
    """One version of a message type's definition, as its ``FMT`` record gave it."""

    type_id: int
    name: str
    length: int  # whole record, header included
    format: str
    columns: tuple[str, ...]  # names as this reader exposes them (unique)
    raw_columns: tuple[str, ...]  # names as logged


@dataclass
class DataFlashStats:
    """What the scan met. ``bad_bytes`` excludes the truncated tail."""

    bytes: int = 0
    records: int = 0
    bad_bytes: int = 0
    resyncs: int = 0  # runs of skipped bytes before a record
    unknown: int = 0  # headers of a type without a valid FMT, skipped
    truncated: int = 0  # 1 when the last record runs past the end of the file
    truncated_bytes: int = 0
    trailing_bytes: int = 0  # skipped bytes after the last record (part of bad_bytes)
    bad_formats: int = 0
    redefinitions: int = 0
    duplicate_columns: int = 0
    renamed_columns: int = 0
    notes: list[str] = field(default_factory=list)

    def note(self, text: str) -> None:
        if len(self.notes) < MAX_NOTES:
            self.notes.append(text)


@dataclass
class _Format:
    info: FormatInfo
    dtype: np.dtype
    kinds: tuple[str, ...]
    divisors: tuple[float | None, ...]
    struct: struct.Struct
    record_class: type | None = None


# --------------------------------------------------------------------------- formats

def _cstr(raw: bytes) -> str:
    """A FMT string field: cut at the first NUL, undecodable bytes escaped."""
    return raw.split(b"\0", 1)[0].decode("utf-8", "backslashreplace")


def _value_str(raw: bytes) -> str:
    """A string column as pymavlink gives it: UTF-8 else Latin-1, cut at the first NUL."""
    try:
        s = raw.decode("utf-8")
    except UnicodeDecodeError:
        s = raw.decode("latin-1")
    return s.split("\0", 1)[0]


def column_names(raw: list[str], nfields: int) -> tuple[tuple[str, ...], int, int]:
    """Unique, usable names for ``nfields`` fields from the logged ``raw`` names.

    Returns (names, duplicates renamed, other names replaced). A duplicate keeps its name
    with the field index appended (the first keeps the plain name); an empty, unusable
    (not an identifier, leading underscore, a record method's name) or missing name
    becomes ``col<i>``; names beyond the format's fields are dropped (counted as replaced).
    """
    names: list[str] = []
    seen: set[str] = set()
    dups = renamed = max(0, len(raw) - nfields)
    for i in range(nfields):
        name = raw[i] if i < len(raw) else ""
        usable = name.isidentifier() and not name.startswith("_") and name not in _RESERVED
        if not usable:
            renamed += 1
            name = f"col{i}"
        elif name in seen:
            dups += 1
            name = f"{name}_{i}"
        while name in seen:
            name += "_"
        seen.add(name)
        names.append(name)
    return tuple(names), dups - max(0, len(raw) - nfields), renamed


def parse_fmt_body(body: bytes) -> tuple[int, int, str, str, list[str]]:
    """(type, length, name, format, raw column names) of an 86-byte FMT body."""
    t, length, name_b, fmt_b, cols_b = _FMT_BODY.unpack(body)
    cols = _cstr(cols_b)
    return t, length, _cstr(name_b), _cstr(fmt_b), (cols.split(",") if cols else [])


def build_format(t: int, length: int, name: str, fmt: str, raw_cols: list[str]
                 ) -> tuple[_Format | None, str, int, int]:
    """A format version, or (None, why) when the definition cannot be used."""
    if t == FMT_TYPE:
        if (length, fmt) == (FMT_LEN, FMT_FORMAT):
            return _fmt_format(), "", 0, 0
        return None, "FMT redefined", 0, 0
    bad = sorted({c for c in fmt if c not in FORMATS})
    if bad:
        return None, f"unknown format characters {''.join(bad)!r}", 0, 0
    codes = "".join(FORMATS[c][0] for c in fmt)
    st = struct.Struct("<" + codes)
    if length != HEADER_LEN + st.size:
        return None, f"length {length} but format {fmt!r} needs {HEADER_LEN + st.size}", 0, 0
    cols, dups, renamed = column_names(raw_cols, len(fmt))
    dtype = np.dtype([(f"f{i}", FORMATS[c][1]) for i, c in enumerate(fmt)])
    kinds = tuple("bytes" if (c == "Z" and name == "FILE") else FORMATS[c][2] for c in fmt)
    divisors = tuple(_divisor(FORMATS[c][3]) for c in fmt)
    info = FormatInfo(t, name, length, fmt, cols, tuple(raw_cols))
    return _Format(info, dtype, kinds, divisors, st), "", dups, renamed


def _divisor(multiplier: float | None) -> float | None:
    """1 / multiplier of a scaled format character (None: not scaled)."""
    return None if multiplier is None else 1.0 / multiplier


def _fmt_format() -> _Format:
    f, _, _, _ = build_format(0, FMT_LEN, "FMT", FMT_FORMAT, list(FMT_COLUMNS))
    assert f is not None
    info = FormatInfo(FMT_TYPE, "FMT", FMT_LEN, FMT_FORMAT, FMT_COLUMNS, FMT_COLUMNS)
    return _Format(info, f.dtype, f.kinds, f.divisors, f.struct)


class _Definitions:
    """The formats as the scan has met them: the current version per type id."""

    def __init__(self, stats: DataFlashStats) -> None:
        self.stats = stats
        self.versions: list[_Format] = [_fmt_format()]
        self.current = [-1] * 256
        self.current[FMT_TYPE] = 0
        self.lens = [0] * 256
        self.lens[FMT_TYPE] = FMT_LEN

    def define(self, body: bytes) -> None:
        t, length, name, fmt, raw_cols = parse_fmt_body(body)
        name = name or f"TYPE{t}"
        st = self.stats
        cur = self.current[t]
        old = self.versions[cur].info if cur >= 0 else None
        if old is not None and (old.name, old.length, old.format, old.raw_columns) == (
                name, length, fmt, tuple(raw_cols)):
            return  # the same definition again (a log restarted in the same file)
        f, why, dups, renamed = build_format(t, length, name, fmt, raw_cols)
        if f is None:
            st.bad_formats += 1
            st.note(f"FMT for type {t} ({name!r}) refused: {why}")
            return
        if old is not None:
            if f.info == old:  # FMT's own definition, written in another spelling
                return
            st.redefinitions += 1
            st.note(f"type {t} redefined: {old.name} {old.format} -> {name} {fmt}")
        if dups or renamed:
            st.duplicate_columns += dups
            st.renamed_columns += renamed
            st.note(f"{f.info.name}: columns {','.join(raw_cols)!r} read as "
                    f"{','.join(f.info.columns)!r}")
        self.versions.append(f)
        self.current[t] = len(self.versions) - 1
        self.lens[t] = length


# --------------------------------------------------------------------------- records

class DFRecord(tuple):
    """One decoded record: the column values in order, read like pymavlink's DFMessage
    (``get_type()``, the columns as attributes, ``to_dict()``); ``get_offset()`` is its
    byte offset in the file."""

    __slots__ = ()
    _NAME = ""
    _FIELDS: tuple[str, ...] = ()

    def get_type(self) -> str:
        return self._NAME

    def get_fieldnames(self) -> tuple[str, ...]:
        return self._FIELDS

    def get_offset(self) -> int:
        """Byte offset of the record in the file."""
        return int(self[-1])

    def to_dict(self) -> dict[str, Any]:
        return {"mavpackettype": self._NAME, **dict(zip(self._FIELDS, self, strict=False))}

    def __repr__(self) -> str:
        body = ", ".join(f"{k}={v!r}" for k, v in zip(self._FIELDS, self, strict=False))
        return f"{self._NAME}({body})"


def _record_class(f: _Format) -> type:
    if f.record_class is None:
        attrs: dict[str, Any] = {"__slots__": (), "_NAME": f.info.name,
                                 "_FIELDS": f.info.columns}
        for i, c in enumerate(f.info.columns):
            attrs[c] = property(operator.itemgetter(i))
        f.record_class = type(f"DF_{f.info.type_id}", (DFRecord,), attrs)
    return f.record_class


# --------------------------------------------------------------------------- the log

class _Chunk:
    """The records of one format version found in one scan window: the first offset and
    the gaps to the next ones, in the narrowest unsigned type that holds them (usually
    2 bytes a record)."""

    __slots__ = ("first", "gaps", "size", "window")

    def __init__(self, window: int, offsets: np.ndarray) -> None:
        self.window = window
        self.size = int(offsets.size)
        self.first = int(offsets[0])
        gaps = np.diff(offsets)
        top = int(gaps.max()) if gaps.size else 0
        kind = np.uint16 if top < (1 << 16) else np.uint32 if top < (1 << 32) else np.uint64
        self.gaps = gaps.astype(kind)

    def offsets(self) -> np.ndarray:
        out = np.empty(self.size, np.int64)
        out[0] = self.first
        np.cumsum(self.gaps, dtype=np.int64, out=out[1:])
        out[1:] += self.first
        return out


@dataclass
class _Plan:
    """How to decode the records of one name: its versions and the columns they share."""

    vids: list[int]
    formats: dict[int, _Format]
    columns: list[str]
    shapes: dict[str, tuple[int, ...]]
    dtypes: dict[str, np.dtype]

    def fill(self, log: DataFlashLog, parts: list[tuple[int, _Chunk]]
             ) -> dict[str, np.ndarray]:
        total = sum(ch.size for _, ch in parts)
        out = {"_offset": np.empty(total, np.int64)}
        for c in self.columns:
            out[c] = np.empty((total, *self.shapes[c]), self.dtypes[c])
        i = 0
        for v, ch in parts:
            offs = ch.offsets()
            j = i + offs.size
            out["_offset"][i:j] = offs
            with np.errstate(invalid="ignore"):  # a signalling NaN widened stays a NaN
                for c, a in log._decode(self.formats[v], offs, self.columns).items():
                    out[c][i:j] = a
            i = j
        if len(self.vids) > 1:
            order = np.argsort(out["_offset"], kind="stable")
            out = {c: a[order] for c, a in out.items()}
        return out


ALWAYS_INDEXED = frozenset({"FMT", "FMTU", "UNIT", "MULT"})


class DataFlashLog:
    """A DataFlash log, scanned once on opening.

    ``DataFlashLog(path)`` raises :class:`DataFlashError` when the file cannot be opened,
    is not a regular file, is empty, or holds no record besides ``FMT`` definitions;
    every other kind of damage is skipped and counted in :attr:`stats`.
    ``types``: keep the record index only for these message names (and the FMT/FMTU/
    UNIT/MULT metadata); the others are still counted. The index costs about 2 bytes a
    record. Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike[str], *, types: Iterable[str] | None = None,
                 window: int = WINDOW, release_pages: bool = True) -> None:
        self.path = Path(path)
        self._closed = False
        self._keep = None if types is None else frozenset(types) | ALWAYS_INDEXED
        self._window = max(16, int(window))
        self._release = release_pages and hasattr(mmap, "MADV_DONTNEED")
        fd = open_regular(path, DataFlashError)
        try:
            size = os.fstat(fd).st_size
            if size == 0:
                raise DataFlashError(f"{path}: empty file")
            try:
                self._mm = mmap.mmap(fd, 0, access=mmap.ACCESS_READ)
            except (OSError, ValueError) as exc:
                raise DataFlashError(f"{path}: cannot map ({exc})") from None
        finally:
            os.close(fd)
        self._n = size
        self._buf = np.frombuffer(self._mm, np.uint8)
        self.stats = DataFlashStats(bytes=size)
        self._defs = _Definitions(self.stats)
        self._chunks: list[list[_Chunk]] = [[]]  # per format version
        self._counts: list[int] = [0]  # records per format version
        self._accepted_bytes = 0
        self._released = 0
        try:
            self._scan()
        except BaseException:
            self.close()
            raise
        self._by_name: dict[str, list[int]] = {}
        for vid, f in enumerate(self._defs.versions):
            self._by_name.setdefault(f.info.name, []).append(vid)
        if self.stats.records == self._counts[0]:
            self.close()
            raise DataFlashError(f"{path}: no DataFlash records")

    # ------------------------------------------------------------------ scan

    def _scan(self) -> None:
        buf, n = self._buf, self._n
        pos = 0  # everything before pos is consumed (records or skipped bytes)
        scan = 0  # headers are searched from here
        w = 0
        self._stop = False
        while not self._stop:
            j = self._find(max(pos, scan))
            if j < 0 or j > n - HEADER_LEN:
                break
            w1 = min(n, j + self._window)
            seg = buf[j:min(n, w1 + 1)]
            c = np.flatnonzero(seg[:-1] == HEAD1)
            c = c[seg[c + 1] == HEAD2]
            del seg
            c += j
            c = c[c <= n - HEADER_LEN]
            t = buf[c + 2]
            pos = self._walk_window(c, t, pos, w)
            scan = w1
            w += 1
            self._release_below(min(pos, scan))
        self._release_below(n)
        st = self.stats
        st.bad_bytes = n - self._accepted_bytes - st.truncated_bytes
        st.trailing_bytes = 0 if st.truncated else n - pos

    def _find(self, start: int) -> int:
        """The next header at or after ``start`` (−1: none), searched a stretch at a time
        so that a long run without one (a zero-filled tail) is released as it is passed."""
        n = self._n
        while start < n - 1:
            end = min(n, start + FIND_STRETCH + 1)
            j = self._mm.find(HEADER, start, end)
            if j >= 0:
                return j
            start = end - 1
            self._release_below(start)
        return -1

    def _walk_window(self, c: np.ndarray, t: np.ndarray, pos: int, w: int) -> int:
        """Vectorised stretches between FMT headers; record by record around them (runs
        of FMT headers less than ``SLOW_GAP`` candidates apart are walked as one)."""
        fmt_at = np.flatnonzero(t == FMT_TYPE).tolist()
        start = 0
        i = 0
        while i < len(fmt_at) and not self._stop:
            a = fmt_at[i]
            while i + 1 < len(fmt_at) and fmt_at[i + 1] - fmt_at[i] < SLOW_GAP:
                i += 1
            b = fmt_at[i] + 1
            i += 1
            pos = self._walk_fast(c[start:a], t[start:a], pos, w)
            if not self._stop:
                pos = self._walk_slow(c[a:b], t[a:b], pos, w)
            start = b
        if not self._stop:
            pos = self._walk_fast(c[start:], t[start:], pos, w)
        return pos

    def _accept(self, starts: np.ndarray, vids: np.ndarray, w: int) -> None:
        if starts.size == 0:
            return
        if len(self._defs.versions) < (1 << 16):  # a 16-bit stable sort is a radix sort
            vids = vids.astype(np.uint16)
        order = np.argsort(vids, kind="stable")
        sv = vids[order]
        ss = starts[order]
        cut = np.flatnonzero(np.diff(sv)) + 1
        versions = self._defs.versions
        for part_v, part_s in zip(np.split(sv, cut), np.split(ss, cut), strict=True):
            v = int(part_v[0])
            self._counts[v] += int(part_s.size)
            if self._keep is None or versions[v].info.name in self._keep:
                self._chunks[v].append(_Chunk(w, part_s))
        self.stats.records += int(starts.size)

    def _truncate(self, p: int) -> None:
        self.stats.truncated = 1
        self.stats.truncated_bytes = self._n - p
        self._stop = True

    def _walk_slow(self, c: np.ndarray, t: np.ndarray, pos: int, w: int) -> int:
        """Record by record, for a stretch where an FMT may change the lengths."""
        defs, st, n, mm = self._defs, self.stats, self._n, self._mm
        lens, current = defs.lens, defs.current
        starts: list[int] = []
        vids: list[int] = []
        for p, ty in zip(c.tolist(), t.tolist(), strict=True):
            if p < pos:
                continue
            length = lens[ty]
            if not length:
                st.unknown += 1
                continue
            if p + length > n:
                self._truncate(p)
                break
            if p != pos:
                st.resyncs += 1
            starts.append(p)
            vids.append(current[ty])
            self._accepted_bytes += length
            pos = p + length
            if ty == FMT_TYPE:
                n_before = len(defs.versions)
                defs.define(mm[p + HEADER_LEN:p + FMT_LEN])
                if len(defs.versions) > n_before:
                    self._chunks.append([])
                    self._counts.append(0)
        self._accept(np.array(starts, np.int64), np.array(vids, np.int64), w)
        return pos

    def _walk_fast(self, c: np.ndarray, t: np.ndarray, pos: int, w: int) -> int:
        """The same rules, vectorised, for a stretch without FMT headers (fixed lengths):
        each known header's successor is the first known header at or after its end;
        the record chain is then the walk over those indices (:func:`_chain`)."""
        if c.size == 0:
            return pos
        st, n = self.stats, self._n
        lens = np.array(self._defs.lens, np.int64)
        current = np.array(self._defs.current, np.int64)
        length = lens[t]
        known = length > 0
        unknown = c[~known]
        ck = c[known]
        ends = ck + length[known]
        idx = _chain(_successors(ck, ends), int(np.searchsorted(ck, pos)))
        s = ck[idx]
        e = ends[idx]
        if s.size and e[-1] > n:
            self._truncate(int(s[-1]))
            cut_at = int(s[-1])
            s, e, idx = s[:-1], e[:-1], idx[:-1]
            unknown = unknown[unknown < cut_at]
        unknown = unknown[unknown >= pos]
        if unknown.size:
            k = np.searchsorted(s, unknown, side="right") - 1
            inside = (k >= 0) & (unknown < e[np.maximum(k, 0)]) if s.size else np.zeros(
                unknown.size, bool)
            st.unknown += int(unknown.size - np.count_nonzero(inside))
        if s.size == 0:
            return pos
        st.resyncs += int(s[0] != pos) + int(np.count_nonzero(s[1:] != e[:-1]))
        self._accepted_bytes += int((e - s).sum())
        self._accept(s, current[t[known][idx]], w)
        return int(e[-1])

    def _release_below(self, upto: int) -> None:
        """Drop the mapping's pages below ``upto`` from this process's resident set (the
        data stays in the page cache; a later read maps it back)."""
        if not self._release:
            return
        page = mmap.PAGESIZE
        end = (upto // page) * page
        if end > self._released:
            self._madvise(self._released, end - self._released)
            self._released = end

    def _madvise(self, start: int, length: int, margin: int = 0) -> None:
        """Release [start, start + length) and ``margin`` bytes either side (a page fault
        maps its neighbours too: the kernel's fault-around)."""
        page = mmap.PAGESIZE
        start0 = (max(0, start - margin) // page) * page
        length += start - start0 + margin
        length = min(length, self._n - start0)
        if self._release and length > 0:
            try:
                self._mm.madvise(mmap.MADV_DONTNEED, start0, length)
            except (OSError, ValueError):
                self._release = False

    # ------------------------------------------------------------------ queries

    def close(self) -> None:
        self._closed = True
        self._buf = np.empty(0, np.uint8)
        mm = getattr(self, "_mm", None)
        if mm is not None:
            with contextlib.suppress(BufferError):  # a view still alive: the GC closes it
                mm.close()

    def __enter__(self) -> DataFlashLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def types(self) -> dict[str, int]:
        """Every defined message name with its number of records (in the order of first
        definition)."""
        c = self._counts
        return {name: sum(c[v] for v in vids) for name, vids in self._by_name.items()}

    def formats(self, name: str | None = None) -> list[FormatInfo]:
        """The definitions met (all, or the versions of ``name``), in order."""
        vids = range(len(self._defs.versions)) if name is None else self._vids(name)
        return [self._defs.versions[v].info for v in vids]

    def _vids(self, name: str) -> list[int]:
        if self._closed:
            raise DataFlashError(f"{self.path}: the log is closed")
        vids = self._by_name.get(name)
        if not vids:
            known = ", ".join(sorted(self._by_name)[:40])
            raise DataFlashError(f"{self.path}: no message type {name!r} (has: {known})")
        if self._keep is not None and name not in self._keep:
            raise DataFlashError(f"{self.path}: {name} was not indexed (opened with types=)")
        return vids

    def columns(self, name: str, fields: Iterable[str] | None = None
                ) -> dict[str, np.ndarray]:
        """All records of ``name`` as column arrays in file order (only ``fields`` when
        given), plus ``"_offset"`` (int64 byte offsets: increasing in file order, so
        streams of several types merge in record order by it). Integers keep their logged
        width, float32/float16 come as float32, scaled columns as float64 in their unit,
        strings as object arrays of str, ``a`` as (N, 32) int16. When a name has several
        versions, the columns all of them share are returned (the others are logged and
        left out)."""
        plan = self._plan(name, fields)
        return plan.fill(self, [(v, ch) for v in plan.vids for ch in self._chunks[v]])

    def blocks(self, wanted: dict[str, Iterable[str] | None]
               ) -> Iterator[dict[str, dict[str, np.ndarray]]]:
        """The same columns as :meth:`columns`, a scan window at a time (a few MB of
        records) in file order: for each window, ``{name: columns}`` of the ``wanted``
        names (``{name: fields or None}``) that have records in it. Memory stays bounded
        on logs of any length; merge the types of a block by their ``"_offset"``."""
        plans = {name: self._plan(name, fields) for name, fields in wanted.items()}
        by_window: dict[int, dict[str, list[tuple[int, _Chunk]]]] = {}
        for name, plan in plans.items():
            for v in plan.vids:
                for ch in self._chunks[v]:
                    by_window.setdefault(ch.window, {}).setdefault(name, []).append((v, ch))
        for w in sorted(by_window):
            yield {name: plans[name].fill(self, parts)
                   for name, parts in by_window.pop(w).items()}

    def _plan(self, name: str, fields: Iterable[str] | None) -> _Plan:
        vids = self._vids(name)
        used = [v for v in vids if self._counts[v]] or vids[-1:]
        fmts = [self._defs.versions[v] for v in used]
        common = [c for c in fmts[0].info.columns
                  if all(c in f.info.columns for f in fmts[1:])]
        kinds = {c: {_kind_class(f.kinds[f.info.columns.index(c)]) for f in fmts}
                 for c in common}
        common = [c for c in common if len(kinds[c]) == 1]
        if fields is not None:
            wanted = list(dict.fromkeys(fields))
            missing = [c for c in wanted if c not in common]
            if missing:
                raise DataFlashError(f"{self.path}: {name} has no column "
                                     f"{', '.join(missing)} (has: {', '.join(common)})")
            common = wanted
        elif len(fmts) > 1:
            left = {c for f in fmts for c in f.info.columns} - set(common)
            if left:
                log.warning("%s: %s versions differ; columns left out: %s", self.path, name,
                            ", ".join(sorted(left)))
        empty = np.empty(0, np.int64)
        shapes = {c: a.shape[1:] for c, a in self._decode(fmts[-1], empty, common).items()}
        dtypes = {c: np.result_type(*(self._decode(f, empty, [c])[c] for f in fmts))
                  for c in common}
        return _Plan(used, {v: f for v, f in zip(used, fmts, strict=True)}, common, shapes,
                     dtypes)

    def _decode(self, f: _Format, offs: np.ndarray, wanted: Iterable[str] | None = None
                ) -> dict[str, np.ndarray]:
        """Columns of the records of format ``f`` starting at ``offs`` (one gather)."""
        body = f.info.length - HEADER_LEN
        k = int(offs.size)
        if body == 0:
            return {}
        if k == 0:
            rows = np.zeros((k, body), np.uint8)
        else:
            starts = offs.astype(np.int64) + HEADER_LEN
            rows = sliding_window_view(self._buf, body)[starts]
            self._madvise(int(starts[0]), int(starts[-1]) + body - int(starts[0]),
                          FAULT_AROUND)
        rec = rows.view(f.dtype).reshape(k)
        names = f.info.columns
        want = set(names if wanted is None else wanted)
        out: dict[str, np.ndarray] = {}
        with np.errstate(invalid="ignore"):  # a signalling NaN widened stays a NaN
            for i, c in enumerate(names):
                if c in want:
                    out[c] = _convert(rec[f"f{i}"], f.kinds[i], f.divisors[i])
        return out

    def messages(self, types: Iterable[str] | None = None) -> Iterator[DFRecord]:
        """The records of ``types`` (all when None) in file order, one
        :class:`DFRecord` each (its byte offset as the last item). Decoded a window at a time."""
        names = list(self._by_name) if types is None else [t for t in types
                                                           if t in self._by_name]
        vids = [v for nm in names for v in self._vids(nm)]
        chunks: dict[int, list[tuple[int, _Chunk]]] = {}
        for v in vids:
            for ch in self._chunks[v]:
                chunks.setdefault(ch.window, []).append((v, ch))
        for w in sorted(chunks):
            offsets: list[np.ndarray] = []
            records: list[DFRecord] = []
            for v, ch in chunks[w]:
                f = self._defs.versions[v]
                o = ch.offsets()
                cols = self._decode(f, o)
                lists = [cols[c].tolist() for c in f.info.columns]
                lists.append(o.tolist())
                records.extend(map(_record_class(f), zip(*lists, strict=True)))
                offsets.append(o)
            order = np.argsort(np.concatenate(offsets), kind="stable")
            for i in order.tolist():
                yield records[i]

    def units(self, name: str) -> dict[str, tuple[str, float | None]]:
        """Per column of ``name`` (latest version): (unit, multiplier) from the log's
        FMTU/UNIT/MULT records; ("", None) where the log says nothing. Informational:
        the values from :meth:`columns` are never multiplied by these."""
        info = self._defs.versions[self._vids(name)[-1]].info
        out: dict[str, tuple[str, float | None]] = {c: ("", None) for c in info.columns}
        types = self.types()
        if not types.get("FMTU"):
            return out
        unit_of = self._lookup("UNIT", "Label", str)
        mult_of = self._lookup("MULT", "Mult", float)
        fmtu = self.columns("FMTU")
        if not {"FmtType", "UnitIds", "MultIds"} <= set(fmtu):
            return out
        hits = np.flatnonzero(fmtu["FmtType"] == info.type_id)
        if not hits.size:
            return out
        i = int(hits[-1])
        uids, mids = str(fmtu["UnitIds"][i]), str(fmtu["MultIds"][i])
        for j, c in enumerate(info.columns):
            u = unit_of.get(uids[j], "") if j < len(uids) else ""
            mval = mult_of.get(mids[j]) if j < len(mids) else None
            out[c] = (u, mval)
        return out

    def _lookup(self, name: str, col: str, conv: type) -> dict[str, Any]:
        if not self.types().get(name):
            return {}
        cols = self.columns(name)
        if "Id" not in cols or col not in cols:
            return {}
        out = {}
        for k, v in zip(cols["Id"].tolist(), cols[col].tolist(), strict=True):
            try:
                out[chr(int(k) & 0xFF)] = conv(v)
            except (TypeError, ValueError):
                continue
        return out


def _successors(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """For each header, the index of the first header at or after the end of its record
    (searched only where it is not simply the next one)."""
    m = int(starts.size)
    nxt = np.arange(1, m + 1)
    odd = np.flatnonzero(ends[:-1] != starts[1:])
    if odd.size:
        nxt[odd] = np.searchsorted(starts, ends[odd])
    return nxt


def _chain(nxt: np.ndarray, first: int) -> np.ndarray:
    """Indices of the records met walking from ``first`` when from record i the walk goes
    to ``nxt[i]``. Where that is simply i + 1 (a clean log, nearly everywhere) whole runs
    are taken at once; Python steps only at the irregular ones (a header-like pair inside
    a record, a gap before the next header)."""
    m = int(nxt.size)
    if first >= m:
        return np.empty(0, np.int64)
    irr = np.flatnonzero(nxt != np.arange(1, m + 1))
    irregular = irr.tolist()
    after = nxt[irr].tolist()  # where the walk goes from each irregular record
    runs: list[np.ndarray] = []
    i = first
    k = 0
    while i < m:
        k = bisect.bisect_left(irregular, i, k)
        if k == len(irregular):
            runs.append(np.arange(i, m))
            break
        runs.append(np.arange(i, irregular[k] + 1))
        i = after[k]
    return np.concatenate(runs)


def _kind_class(kind: str) -> str:
    return "num" if kind in ("int", "float", "scaled") else kind


def _convert(raw: np.ndarray, kind: str, divisor: float | None) -> np.ndarray:
    if kind == "int":
        return raw.astype(raw.dtype.newbyteorder("="))
    if kind == "scaled":
        assert divisor is not None
        return raw.astype(np.float64) / divisor
    if kind == "float":
        return raw.astype(np.float64 if raw.dtype.itemsize == 8 else np.float32)
    if kind == "array":
        return raw.astype(np.int16)
    out = np.empty(raw.size, object)
    if kind == "bytes":  # FILE contents: the raw 64 bytes (pymavlink's special case)
        flat = np.ascontiguousarray(raw).view(np.uint8).reshape(raw.size, raw.dtype.itemsize)
        out[:] = [r.tobytes() for r in flat]
        return out
    out[:] = [_value_str(b) for b in raw.tolist()]
    return out


def boot_time_s(cols: dict[str, np.ndarray]) -> np.ndarray:
    """Boot time in seconds of a type's records: ``TimeUS`` (µs) or else ``TimeMS`` (ms).
    (Old GPS records log the GPS time of week as ``TimeMS`` and boot time as ``T``.)"""
    if "TimeUS" in cols:
        return cols["TimeUS"].astype(np.float64) * 1.0e-6
    if "TimeMS" in cols:
        return cols["TimeMS"].astype(np.float64) * 1.0e-3
    raise DataFlashError("no TimeUS or TimeMS column")


# --------------------------------------------------------------------------- reference

def reference_records(data: bytes) -> tuple[list[tuple[int, str, tuple[Any, ...]]],
                                            DataFlashStats]:
    """The plain reading of the same rules, byte by byte with ``struct`` (slow; for the
    tests): ``[(offset, name, values), ...]`` in file order and the scan's counts.
    Values as :meth:`DataFlashLog.columns` gives them (scaled, strings decoded, ``a`` a
    tuple of 32 ints)."""
    st = DataFlashStats(bytes=len(data))
    defs = _Definitions(st)
    out: list[tuple[int, str, tuple[Any, ...]]] = []
    n = len(data)
    pos = 0
    last_end = 0
    accepted = 0
    while pos + HEADER_LEN <= n:
        if data[pos] != HEAD1 or data[pos + 1] != HEAD2:
            pos += 1
            continue
        ty = data[pos + 2]
        length = defs.lens[ty]
        if not length:
            st.unknown += 1
            pos += 1
            continue
        if pos + length > n:
            st.truncated = 1
            st.truncated_bytes = n - pos
            break
        if pos != last_end:
            st.resyncs += 1
        f = defs.versions[defs.current[ty]]
        body = data[pos + HEADER_LEN:pos + length]
        out.append((pos, f.info.name, _reference_values(f, body)))
        if ty == FMT_TYPE:
            defs.define(body)
        accepted += length
        st.records += 1
        pos += length
        last_end = pos
    st.bad_bytes = n - accepted - st.truncated_bytes
    st.trailing_bytes = 0 if st.truncated else n - last_end
    return out, st


def _reference_values(f: _Format, body: bytes) -> tuple[Any, ...]:
    raw = list(f.struct.unpack(body))
    vals: list[Any] = []
    k = 0
    for i, c in enumerate(f.info.format):
        if c == "a":
            vals.append(tuple(raw[k:k + 32]))
            k += 32
            continue
        v = raw[k]
        k += 1
        kind = f.kinds[i]
        if kind == "scaled":
            v = float(v) / cast(float, f.divisors[i])
        elif kind == "str":
            v = _value_str(v)
        vals.append(v)
    return tuple(vals)
