"""PX4 ULog (.ulg) logs as replay input, read with pyulog (the ``ulog`` extra).

Topics used (PX4's ``msg/*.msg``; field names differ across PX4 versions, every variant
below is accepted and a missing one is named in the error):

* IMU — ``sensor_combined``: ``accelerometer_m_s2[3]`` (specific force, m/s², body FRD:
  about (0, 0, −g) at rest and level) timed at ``timestamp`` +
  ``accelerometer_timestamp_relative`` (µs; 2147483647 means "no accel time"), and
  ``gyro_rad[3]`` (rad/s). With an IMU instance asked for: ``sensor_accel`` ``x, y, z``
  (m/s²) with ``sensor_gyro`` ``x, y, z`` (rad/s) of that instance, interpolated to the
  accelerometer's times.
* Attitude — ``vehicle_attitude`` ``q[4]`` (w, x, y, z; body FRD → NED).
* Barometer — ``vehicle_air_data``: ``baro_pressure_pa`` (Pa) and ``baro_temp_celcius``,
  ``baro_temp_celsius`` or ``ambient_temperature`` (°C); with a barometer instance asked
  for, or without ``vehicle_air_data``: ``sensor_baro`` ``pressure`` (Pa since PX4 1.13,
  millibar before: told apart by magnitude) and ``temperature`` (°C).
* Arming — ``vehicle_status`` ``arming_state`` (2 = ARMED) or ``actuator_armed`` ``armed``.
* EKF2 — ``vehicle_local_position`` ``z``, ``vz`` (NED, m, m/s; turned up-positive with
  :func:`fusion.frames.down_to_up`), ``z_valid``, ``v_z_valid``, ``ref_alt`` (AMSL of the
  origin, m).
* GNSS — ``vehicle_gps_position`` (or ``sensor_gps``, or ``sensor_gps`` of an asked
  instance): ``altitude_msl_m`` (m) or ``alt`` (mm, older PX4), ``epv`` (vertical accuracy,
  m), ``fix_type`` (rows without a 3-D fix are left out and counted).

Every time is the sample's own (``timestamp_sample`` where the topic has one, else
``timestamp``), in seconds on the vehicle clock (since boot on hardware; SITL logs may use
the Unix epoch). Rows with a non-finite value are left out and counted; so are rows whose
time runs backwards (an isolated outlier, then any row not later than the last kept one).
A log pyulog cannot read, or without what is required, gives :class:`ULogError` with one
line that says why. pyulog's own console notes about corruption are captured into
:attr:`ULogStats.notes`. Runs of zero bytes too long to hold a message (an SD card's
preallocated tail) are cut short before pyulog reads the file: it steps over invalid bytes
one at a time.
"""

from __future__ import annotations

import bisect
import contextlib
import io
import math
import mmap
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, cast

import numpy as np

from companion.io.events import merged
from companion.io.files import open_regular, zero_runs
from fusion.atmosphere import pressure_altitude
from fusion.frames import down_to_up

MAGIC = b"ULog\x01\x12\x35"
US = 1.0e-6
ARMING_STATE_ARMED = 2  # vehicle_status.msg
RELATIVE_TIMESTAMP_INVALID = 2147483647  # sensor_combined.msg
FIX_3D = 3
MAX_FIELDS = 4096  # flattened fields per topic beyond which a format is refused
MAX_NOTES = 20
EXTRA_HINT = "pip install 'heightfuse[ulog]'"

TOPICS = ("sensor_combined", "sensor_accel", "sensor_gyro", "vehicle_attitude",
          "vehicle_air_data", "sensor_baro", "vehicle_status", "actuator_armed",
          "vehicle_local_position", "vehicle_gps_position", "sensor_gps")
KINDS = ("armed", "attitude", "gnss", "local_position", "baro", "imu")  # ties: this order
EVENT_NAMES = {"armed": "armed", "attitude": "attitude_q", "gnss": "gnss",
               "local_position": "ekf_height", "baro": "baro", "imu": "imu"}
EVENT_COLUMNS = {
    "armed": ("t", "armed"),
    "attitude": ("t", "w", "x", "y", "z"),
    "gnss": ("t", "alt_amsl_m", "vacc_m"),
    "local_position": ("t", "h", "vh"),
    "baro": ("t", "pressure_pa", "temperature_c"),
    "imu": ("t", "ax", "ay", "az", "gx", "gy", "gz"),
}
TEMPERATURE_FIELDS = ("baro_temp_celcius", "baro_temp_celsius", "ambient_temperature")
GNSS_ALT_FIELDS = (("altitude_msl_m", 1.0), ("alt", 1.0e-3))


class ULogError(ValueError):
    """The file cannot be used as a ULog replay input (one line, names the file)."""


@dataclass
class StreamStats:
    """One output stream: where it came from and what was left out."""

    topic: str
    instance: int
    rows: int = 0  # rows in the log
    kept: int = 0
    nonfinite: int = 0
    non_monotonic: int = 0
    other: int = 0  # left out for another reason (no 3-D fix, no pressure)
    note: str = ""


@dataclass
class ULogStats:
    streams: dict[str, StreamStats] = field(default_factory=dict)
    instances: dict[str, list[int]] = field(default_factory=dict)  # topic -> multi_ids
    missing: dict[str, str] = field(default_factory=dict)  # stream -> what was looked for
    dropouts: int = 0
    dropout_s: float = 0.0
    corrupt: bool = False  # pyulog saw corruption (and read around it)
    notes: list[str] = field(default_factory=list)

    def note(self, text: str) -> None:
        if len(self.notes) < MAX_NOTES:
            self.notes.append(text)


class Track(NamedTuple):
    """A height line for comparison: times (s) and heights (m, up)."""

    t: np.ndarray
    h: np.ndarray


@dataclass
class ULogData:
    """What :func:`read_ulog` returns: per stream a dict of column arrays (``t`` first,
    SI units, height up), the counts, and the log's info (``sys_name``, ``ver_sw``...)."""

    path: Path
    streams: dict[str, dict[str, np.ndarray]]
    stats: ULogStats
    info: dict[str, Any]

    @property
    def imu(self) -> dict[str, np.ndarray] | None:
        """t, ax, ay, az (m/s², FRD specific force), gx, gy, gz (rad/s)."""
        return self.streams.get("imu")

    @property
    def attitude(self) -> dict[str, np.ndarray] | None:
        """t, w, x, y, z: the body FRD → NED quaternion."""
        return self.streams.get("attitude")

    @property
    def baro(self) -> dict[str, np.ndarray] | None:
        """t, pressure_pa, temperature_c (absent when the log has no temperature)."""
        return self.streams.get("baro")

    @property
    def armed(self) -> dict[str, np.ndarray] | None:
        """t, armed (bool), every logged row."""
        return self.streams.get("armed")

    @property
    def local_position(self) -> dict[str, np.ndarray] | None:
        """EKF2: t, h (m, up), vh (m/s, up), h_valid, vh_valid, ref_alt (AMSL of the
        origin, m; NaN while EKF2 has none) when logged."""
        return self.streams.get("local_position")

    @property
    def gnss(self) -> dict[str, np.ndarray] | None:
        """t, alt_amsl_m, vacc_m, fix_type (3-D fixes only)."""
        return self.streams.get("gnss")

    def events(self, kinds: Iterable[str] | None = None, block: int = 65536
               ) -> Iterator[tuple[Any, ...]]:
        """The streams' rows merged in time order, as typed tuples::

            ("imu", t, ax, ay, az, gx, gy, gz)    m/s² FRD specific force, rad/s
            ("attitude_q", t, w, x, y, z)         body FRD -> NED
            ("baro", t, pressure_pa, temperature_c or None)
            ("armed", t, bool)                    only when it changes (and the first)
            ("gnss", t, alt_amsl_m, vacc_m)
            ("ekf_height", t, h, vh)              EKF2's, up-positive, where z_valid

        At equal times the order is armed, attitude, gnss, ekf_height, baro, imu."""
        wanted = [k for k in KINDS if k in self.streams and (kinds is None or k in kinds
                                                             or EVENT_NAMES[k] in kinds)]
        cols = {k: _event_columns(k, self.streams[k]) for k in wanted}
        yield from merged([(EVENT_NAMES[k], c["t"], [c[name] for name in EVENT_COLUMNS[k]])
                           for k, c in cols.items()], block)

    def reference_heights(self) -> dict[str, Track]:
        """Heights to compare against: ``"ekf"`` (EKF2's −z where z is valid, relative to
        its origin), ``"gps"`` (GNSS altitude AMSL, 3-D fix), ``"baro"`` (the standard-
        atmosphere pressure altitude of the barometer used). Only those the log has."""
        out: dict[str, Track] = {}
        lp = self.streams.get("local_position")
        if lp is not None:
            ok = lp["h_valid"]
            out["ekf"] = Track(lp["t"][ok], lp["h"][ok])
        g = self.streams.get("gnss")
        if g is not None:
            out["gps"] = Track(g["t"], g["alt_amsl_m"])
        b = self.streams.get("baro")
        if b is not None:
            p = cast(float, b["pressure_pa"])  # the ISA formula is element-wise on arrays
            out["baro"] = Track(b["t"], np.asarray(pressure_altitude(p)))
        return out


# --------------------------------------------------------------------------- reading

def read_ulog(path: str | os.PathLike[str], *, imu_instance: int | None = None,
              baro_instance: int | None = None, gnss_instance: int | None = None,
              require: Iterable[str] = ("imu", "baro")) -> ULogData:
    """Read the replay streams of a ULog file.

    ``*_instance``: None reads the vehicle's own selection (``sensor_combined``,
    ``vehicle_air_data``, ``vehicle_gps_position``); a number reads that instance of the
    raw sensor topic (``sensor_accel``/``sensor_gyro``, ``sensor_baro``, ``sensor_gps``).
    The instances each topic has are in ``stats.instances``. ``require``: streams whose
    absence is an error (the others are reported in ``stats.missing``)."""
    try:
        from pyulog import ULog  # the ulog extra
    except ImportError:
        raise ULogError(f"reading ULog needs pyulog: {EXTRA_HINT}") from None
    ulog, notes = _load(ULog, path)
    stats = ULogStats()
    for line in notes:
        stats.note(line)
    stats.corrupt = bool(getattr(ulog, "file_corruption", False))
    drops = list(getattr(ulog, "dropouts", []) or [])
    stats.dropouts = len(drops)
    stats.dropout_s = sum(float(getattr(d, "duration", 0)) for d in drops) * 1.0e-3
    topics: dict[tuple[str, int], dict[str, np.ndarray]] = {}
    for d in ulog.data_list:
        topics[(d.name, int(d.multi_id))] = d.data
        stats.instances.setdefault(d.name, []).append(int(d.multi_id))
    for v in stats.instances.values():
        v.sort()
    reader = _Streams(Path(path), topics, stats)
    try:
        with np.errstate(invalid="ignore", over="ignore"):  # signalling NaNs, huge values
            streams = _read_streams(path, reader, stats, require, imu_instance,
                                    baro_instance, gnss_instance)
    except ULogError:
        raise
    except (ValueError, TypeError, IndexError, KeyError, OverflowError) as exc:
        # a topic whose fields are not what PX4 defines (a hostile or foreign log)
        raise ULogError(f"{path}: unusable topic contents ({_one_line(exc)})") from None
    info = {k: v for k, v in ulog.msg_info_dict.items() if isinstance(v, str | int | float)}
    return ULogData(Path(path), streams, stats, info)


def _read_streams(path: str | os.PathLike[str], reader: _Streams, stats: ULogStats,
                  require: Iterable[str], imu_instance: int | None,
                  baro_instance: int | None, gnss_instance: int | None
                  ) -> dict[str, dict[str, np.ndarray]]:
    streams: dict[str, dict[str, np.ndarray]] = {}
    readers = {
        "imu": lambda: reader.imu(imu_instance),
        "attitude": reader.attitude,
        "baro": lambda: reader.baro(baro_instance),
        "armed": reader.armed,
        "local_position": reader.local_position,
        "gnss": lambda: reader.gnss(gnss_instance),
    }
    required = set(require)
    for kind, fn in readers.items():
        try:
            cols = fn()
        except _MissingError as exc:
            if kind in required:
                raise ULogError(f"{path}: no {kind}: {exc}") from None
            stats.missing[kind] = str(exc)
            continue
        streams[kind] = cols
    return streams


class _Sink(io.TextIOBase):
    """Keeps the first lines pyulog prints (its corruption notes), drops the rest."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self._part = ""

    def writable(self) -> bool:
        return True

    def write(self, s: str) -> int:
        if len(self.lines) < MAX_NOTES:
            text = self._part + s
            *done, self._part = text.split("\n")
            self.lines.extend(x.strip() for x in done if x.strip())
            del self.lines[MAX_NOTES:]
            self._part = self._part[-200:]
        return len(s)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:160]}" if text else type(exc).__name__


def _load(ulog_cls: Any, path: str | os.PathLike[str]) -> tuple[Any, list[str]]:
    """pyulog on a regular file: the header checked here, long zero runs cut short
    (:class:`TrimmedView`), the formats of the topics used checked for size (nested types
    can multiply a format into millions of fields) before pyulog flattens them, and any
    exception pyulog raises turned into ULogError."""
    sink = _Sink()
    fd = open_regular(path, ULogError)
    with os.fdopen(fd, "rb") as fh:
        head = fh.read(16)
        if len(head) < 16 or head[:7] != MAGIC:
            raise ULogError(f"{path}: not a ULog file (no ULog header)")
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            view = TrimmedView(mm, zero_runs(mm, ZERO_RUN_KEEP + 1, _releaser(mm)))
            why = definitions_problem(view)
            if why is not None:
                raise ULogError(f"{path}: corrupt definitions section ({why})")
            try:
                with contextlib.redirect_stdout(sink):
                    header = ulog_cls(view.reader(), message_name_filter_list=list(TOPICS),
                                      parse_header_only=True)
                    _check_formats(header.message_formats)
                    ulog = ulog_cls(view.reader(), message_name_filter_list=list(TOPICS))
            except ULogError as exc:
                raise ULogError(f"{path}: {exc}") from None
            except Exception as exc:  # pyulog raises many kinds on damaged input
                raise ULogError(f"{path}: unreadable ULog ({_one_line(exc)})") from None
    notes = [f"pyulog: {line}" for line in sink.lines]
    if view.trimmed:
        notes.insert(0, f"{len(view.runs)} runs of zero bytes ({view.trimmed} B in all) cut "
                        "short before reading: no message can lie in them")
    return ulog, notes


def _releaser(mm: mmap.mmap) -> Callable[[int], None]:
    """Releases the pages of ``mm`` below a position (the zero-run search's callback)."""
    done = [0]

    def release(pos: int) -> None:
        end = (min(pos, len(mm)) // mmap.PAGESIZE) * mmap.PAGESIZE
        if end > done[0] and hasattr(mmap, "MADV_DONTNEED"):
            with contextlib.suppress(OSError, ValueError):
                mm.madvise(mmap.MADV_DONTNEED, done[0], end - done[0])
            done[0] = end

    return release


# a message is at most 3 + 65535 bytes: a longer run of zeros holds no whole message, and
# one that ends in it ends within its first ZERO_RUN_KEEP bytes
ZERO_RUN_KEEP = 3 + 0xFFFF


class TrimmedView:
    """A mapped ULog file with each of ``runs`` (long zero runs) cut to its first
    :data:`ZERO_RUN_KEEP` bytes: what pyulog reads (``reader()``) and what
    :func:`definitions_problem` walks (indexing, ``len``). pyulog steps over invalid bytes
    one at a time (about 1.7 µs each): a zero-filled tail of 1 GB would take half an hour;
    cut, it takes a tenth of a second. Nothing a message could hold is cut."""

    def __init__(self, mm: Any, runs: list[tuple[int, int]]) -> None:
        self.mm = mm
        self.runs = runs
        # (virtual start, file start, length) of the kept segments
        segs: list[tuple[int, int, int]] = []
        v = f = 0
        for start, end in runs:
            keep_to = start + ZERO_RUN_KEEP
            segs.append((v, f, keep_to - f))
            v += keep_to - f
            f = end
        segs.append((v, f, len(mm) - f))
        self.segments = segs
        self._starts = [x[0] for x in segs]
        self.size = v + len(mm) - f
        self.trimmed = len(mm) - self.size

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, i: int) -> int:
        if not 0 <= i < self.size:
            raise IndexError(i)
        if not self.trimmed:
            return int(self.mm[i])
        v, f, _ = self.segments[bisect.bisect_right(self._starts, i) - 1]
        return int(self.mm[f + i - v])

    def read_at(self, pos: int, n: int) -> bytes:
        """Up to ``n`` bytes from virtual position ``pos``."""
        if not self.trimmed:
            return bytes(self.mm[pos:pos + n])
        out = bytearray()
        k = bisect.bisect_right(self._starts, pos) - 1
        while n > 0 and k < len(self.segments):
            v, f, length = self.segments[k]
            off = pos - v
            take = min(n, length - off)
            if take > 0:
                out += self.mm[f + off:f + off + take]
                pos += take
                n -= take
            k += 1
        return bytes(out)

    def reader(self) -> io.BufferedReader:
        return io.BufferedReader(_ViewIO(self), buffer_size=1 << 16)


class _ViewIO(io.RawIOBase):
    """A :class:`TrimmedView` as a seekable binary file."""

    def __init__(self, view: TrimmedView) -> None:
        self.view = view
        self.pos = 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def readinto(self, b: Any) -> int:
        data = self.view.read_at(self.pos, len(b))
        b[:len(data)] = data
        self.pos += len(data)
        return len(data)

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self.pos, io.SEEK_END: self.view.size}[whence]
        pos = base + offset
        if pos < 0:
            raise OSError(22, "negative seek position")
        self.pos = pos
        return pos

    def tell(self) -> int:
        return self.pos


_DEFINITION_TYPES = frozenset(b"IMFPQB")
_SECTION_END_TYPES = frozenset(b"ALC")


def definitions_problem(data: Any, budget: int | None = None) -> str | None:
    """Why pyulog's reading of the definitions section would not end well, or None.

    After a corrupt header (an unknown type with size 0, type 0 or size > 10000) its loop
    steps back to one byte after the header, counting from where the message would have
    ended. When the file ends inside that message the step goes back before the header:
    before the start of the file (pyulog fails on the seek), or to a place from which the
    walk comes round to the same header for ever. The file position is all the state that
    loop has, so this walks the same positions (at most ``budget`` steps, default 4 per
    byte) and reports the first position met twice after a step back."""
    n = len(data)
    steps = 4 * n + 1000 if budget is None else budget
    pos = 16
    landed: set[int] = set()
    while pos + 3 <= n:
        steps -= 1
        if steps < 0:
            return "too damaged to walk"
        size = data[pos] | (data[pos + 1] << 8)
        typ = data[pos + 2]
        end = min(n, pos + 3 + size)
        if typ in _SECTION_END_TYPES:
            return None
        if typ not in _DEFINITION_TYPES and (typ == 0 or size == 0 or size > 10000):
            end = end - 2 - size
            if end < 0:
                return f"a damaged header at byte {pos} points before the start of the file"
            if end <= pos:
                if end in landed:
                    return f"a damaged header at byte {pos}: pyulog would read it for ever"
                landed.add(end)
        pos = end
    return None


def _check_formats(formats: dict[str, Any]) -> None:
    """Refuse a topic whose flattened size is absurd or whose nesting is circular."""
    sizes: dict[str, int] = {}

    def size(name: str, stack: tuple[str, ...]) -> int:
        if name in sizes:
            return sizes[name]
        if name in stack:
            raise ULogError(f"format {name!r} contains itself")
        fmt = formats.get(name)
        if fmt is None:
            return 1  # a basic type, or missing (pyulog reports that as corruption)
        total = 0
        for type_name, array_size, _ in fmt.fields:
            n = max(1, int(array_size))
            total += n * size(type_name, (*stack, name))
            if total > MAX_FIELDS:
                raise ULogError(f"format {name!r} has more than {MAX_FIELDS} fields")
        sizes[name] = total
        return total

    for topic in TOPICS:
        if topic in formats:
            size(topic, ())


class _MissingError(Exception):
    """A stream is not in the log (the text says what was looked for)."""


class _Streams:
    """Turns the topics into the output streams (SI units, height up), counting."""

    def __init__(self, path: Path, topics: dict[tuple[str, int], dict[str, np.ndarray]],
                 stats: ULogStats) -> None:
        self.path = path
        self.topics = topics
        self.stats = stats

    def _topic(self, name: str, instance: int = 0) -> dict[str, np.ndarray]:
        d = self.topics.get((name, instance))
        if d is None:
            have = self.stats.instances.get(name)
            raise _MissingError(f"{name} instance {instance} absent"
                           + (f" (has {have})" if have else ""))
        return d

    @staticmethod
    def _field(d: dict[str, np.ndarray], name: str, *names: str) -> np.ndarray:
        for n in names:
            if n in d:
                return d[n]
        raise _MissingError(f"{name} has no {' / '.join(names)}")

    @staticmethod
    def _time(d: dict[str, np.ndarray], name: str) -> np.ndarray:
        if "timestamp" not in d:
            raise _MissingError(f"{name} has no timestamp")
        ts = d["timestamp"].astype(np.float64)
        if "timestamp_sample" in d:
            s = d["timestamp_sample"].astype(np.float64)
            ts = np.where(s > 0, s, ts)
        return ts * US

    def _finish(self, kind: str, topic: str, instance: int, cols: dict[str, np.ndarray],
                valid: np.ndarray | None = None, note: str = "",
                nan_ok: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
        """The rows kept: finite (but for ``nan_ok`` columns), ``valid``, in time order."""
        st = StreamStats(topic, instance, rows=int(cols["t"].size), note=note)
        self.stats.streams[kind] = st
        finite = np.ones(st.rows, bool)
        for c, a in cols.items():
            if a.dtype.kind == "f" and c not in nan_ok:
                finite &= np.isfinite(a)
        st.nonfinite = int(st.rows - np.count_nonzero(finite))
        keep = finite
        if valid is not None:
            st.other = int(np.count_nonzero(finite & ~valid))
            keep = finite & valid
        idx = np.flatnonzero(keep)
        order = idx[monotonic_rows(cols["t"][idx])]
        st.non_monotonic = int(idx.size - order.size)
        st.kept = int(order.size)
        return {k: a[order] for k, a in cols.items()}

    # ---------------------------------------------------------------- streams

    def imu(self, instance: int | None) -> dict[str, np.ndarray]:
        if instance is not None:
            return self._imu_raw(int(instance))
        return _first(self._imu_combined, lambda: self._imu_raw(0))

    def _imu_combined(self) -> dict[str, np.ndarray]:
        d = self._topic("sensor_combined")
        t = self._time(d, "sensor_combined")
        cols = {"t": t}
        for i, axis in enumerate("xyz"):
            cols["a" + axis] = self._field(d, "sensor_combined",
                                           f"accelerometer_m_s2[{i}]").astype(np.float64)
        for i, axis in enumerate("xyz"):
            cols["g" + axis] = self._field(d, "sensor_combined",
                                           f"gyro_rad[{i}]").astype(np.float64)
        if "accelerometer_timestamp_relative" in d:
            rel = d["accelerometer_timestamp_relative"].astype(np.int64)
            ok = rel != RELATIVE_TIMESTAMP_INVALID
            cols["t"] = t + np.where(ok, rel, 0) * US
        return self._finish("imu", "sensor_combined", 0, cols)

    def _imu_raw(self, k: int) -> dict[str, np.ndarray]:
        acc = self._topic("sensor_accel", k)
        gyr = self._topic("sensor_gyro", k)
        cols = {"t": self._time(acc, "sensor_accel")}
        for axis in "xyz":
            cols["a" + axis] = self._field(acc, "sensor_accel", axis).astype(np.float64)
        tg = self._time(gyr, "sensor_gyro")
        g = {axis: self._field(gyr, "sensor_gyro", axis).astype(np.float64) for axis in "xyz"}
        ok = np.flatnonzero(np.isfinite(g["x"]) & np.isfinite(g["y"]) & np.isfinite(g["z"]))
        ok = ok[monotonic_rows(tg[ok])]
        if ok.size == 0:
            raise _MissingError(f"sensor_gyro instance {k} has no usable rows")
        for axis in "xyz":
            cols["g" + axis] = np.interp(cols["t"], tg[ok], g[axis][ok])
        return self._finish("imu", "sensor_accel", k, cols,
                            note=f"gyro from sensor_gyro {k}, interpolated")

    def attitude(self) -> dict[str, np.ndarray]:
        d = self._topic("vehicle_attitude")
        cols = {"t": self._time(d, "vehicle_attitude")}
        for i, c in enumerate("wxyz"):
            cols[c] = self._field(d, "vehicle_attitude", f"q[{i}]").astype(np.float64)
        norm2 = cols["w"] ** 2 + cols["x"] ** 2 + cols["y"] ** 2 + cols["z"] ** 2
        return self._finish("attitude", "vehicle_attitude", 0, cols,
                            valid=(norm2 > 0.5) & (norm2 < 2.0))

    def baro(self, instance: int | None) -> dict[str, np.ndarray]:
        if instance is not None:
            return self._baro_raw(int(instance))
        return _first(self._baro_air_data, lambda: self._baro_raw(0))

    def _baro_air_data(self) -> dict[str, np.ndarray]:
        d = self._topic("vehicle_air_data")
        p = self._field(d, "vehicle_air_data", "baro_pressure_pa").astype(np.float64)
        cols = {"t": self._time(d, "vehicle_air_data"), "pressure_pa": p}
        temp = next((d[n] for n in TEMPERATURE_FIELDS if n in d), None)
        note = ""
        if temp is not None:
            cols["temperature_c"] = temp.astype(np.float64)
        else:
            note = f"no temperature ({' / '.join(TEMPERATURE_FIELDS)})"
        return self._finish("baro", "vehicle_air_data", 0, cols, valid=p > 0, note=note)

    def _baro_raw(self, k: int) -> dict[str, np.ndarray]:
        d = self._topic("sensor_baro", k)
        p = self._field(d, "sensor_baro", "pressure").astype(np.float64)
        fin = p[np.isfinite(p) & (p > 0)]
        notes = []
        if fin.size and 100.0 < float(np.median(fin)) < 2000.0:  # millibar (PX4 < 1.13)
            p = p * 100.0
            notes.append("pressure logged in millibar, converted to Pa")
        cols = {"t": self._time(d, "sensor_baro"), "pressure_pa": p}
        if "temperature" in d:
            cols["temperature_c"] = d["temperature"].astype(np.float64)
        else:
            notes.append("no temperature")
        return self._finish("baro", "sensor_baro", k, cols, valid=p > 0,
                            note="; ".join(notes))

    def armed(self) -> dict[str, np.ndarray]:
        if ("vehicle_status", 0) in self.topics:
            d = self._topic("vehicle_status")
            if "arming_state" in d:
                cols = {"t": self._time(d, "vehicle_status"),
                        "armed": d["arming_state"] == ARMING_STATE_ARMED}
                return self._finish("armed", "vehicle_status", 0, cols)
        try:
            d = self._topic("actuator_armed")
        except _MissingError:
            raise _MissingError("vehicle_status.arming_state and actuator_armed absent") from None
        cols = {"t": self._time(d, "actuator_armed"),
                "armed": self._field(d, "actuator_armed", "armed") != 0}
        return self._finish("armed", "actuator_armed", 0, cols)

    def local_position(self) -> dict[str, np.ndarray]:
        d = self._topic("vehicle_local_position")
        z = self._field(d, "vehicle_local_position", "z").astype(np.float64)
        vz = self._field(d, "vehicle_local_position", "vz").astype(np.float64)
        n = z.size
        cols = {
            "t": self._time(d, "vehicle_local_position"),
            "h": down_to_up(z),
            "vh": down_to_up(vz),
            "h_valid": d["z_valid"] != 0 if "z_valid" in d else np.ones(n, bool),
            "vh_valid": d["v_z_valid"] != 0 if "v_z_valid" in d else np.ones(n, bool),
        }
        if "ref_alt" in d:  # NaN while EKF2 has no origin: not a reason to drop the row
            cols["ref_alt"] = d["ref_alt"].astype(np.float64)
        return self._finish("local_position", "vehicle_local_position", 0, cols,
                            nan_ok=("ref_alt",))

    def gnss(self, instance: int | None) -> dict[str, np.ndarray]:
        if instance is not None:
            return self._gnss("sensor_gps", int(instance))
        return _first(lambda: self._gnss("vehicle_gps_position", 0),
                      lambda: self._gnss("sensor_gps", 0))

    def _gnss(self, name: str, k: int) -> dict[str, np.ndarray]:
        d = self._topic(name, k)
        alt = None
        for fname, scale in GNSS_ALT_FIELDS:
            if fname in d:
                alt = d[fname].astype(np.float64) * scale
                break
        if alt is None:
            raise _MissingError(
                f"{name} has no {' / '.join(f for f, _ in GNSS_ALT_FIELDS)}")
        vacc = self._field(d, name, "epv").astype(np.float64)
        fix = d["fix_type"].astype(np.int64) if "fix_type" in d else np.full(alt.size, FIX_3D)
        cols = {"t": self._time(d, name), "alt_amsl_m": alt, "vacc_m": vacc, "fix_type": fix}
        return self._finish("gnss", name, k, cols, valid=fix >= FIX_3D)


def _first(*attempts: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The first attempt that finds its stream; else _MissingError naming what each
    lacked."""
    why = []
    for attempt in attempts:
        try:
            return attempt()
        except _MissingError as exc:
            why.append(str(exc))
    raise _MissingError("; ".join(why))


def monotonic_rows(t: np.ndarray) -> np.ndarray:
    """Indices of the rows kept so that time strictly increases: first an isolated
    outlier (a row out of order with neighbours that agree with each other: a flipped
    bit) goes, then every row not later than the last row kept (a lasting step back)."""
    n = int(t.size)
    if n == 0:
        return np.empty(0, np.int64)
    prev = np.concatenate(([-math.inf], t[:-1]))
    nxt = np.concatenate((t[1:], [math.inf]))
    outlier = (prev < nxt) & ~((prev < t) & (t < nxt))
    idx = np.flatnonzero(~outlier)
    tk = t[idx]
    if tk.size == 0:
        return idx
    before = np.concatenate(([-math.inf], np.maximum.accumulate(tk)[:-1]))
    return idx[tk > before]


def _event_columns(kind: str, cols: dict[str, np.ndarray]) -> dict[str, Any]:
    if kind == "armed":
        a = cols["armed"]
        change = np.concatenate(([True], a[1:] != a[:-1])) if a.size else a
        return {"t": cols["t"][change], "armed": a[change]}
    if kind == "local_position":
        ok = cols["h_valid"]
        return {"t": cols["t"][ok], "h": cols["h"][ok], "vh": cols["vh"][ok]}
    if kind == "baro" and "temperature_c" not in cols:
        return {**cols, "temperature_c": np.full(cols["t"].size, None, object)}
    return cols
