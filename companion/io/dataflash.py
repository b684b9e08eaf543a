"""DataFlash replay input: an ArduPilot ``.bin`` log's replay streams, in file order.

Read by the project's own :class:`~companion.io.dataflash_parser.DataFlashLog` (bounded
memory, hostile-input proof, nothing printed) a scan window at a time; the columns are
turned into SI samples by :mod:`companion.decode`'s ``df_*`` functions. Which records feed
which stream (see :mod:`companion.decode` for the fields and units):

* IMU — ``IMU`` (instance ``I`` 0 in new logs; old logs' IMU2/IMU3 are other sensors);
* barometer — ``BARO`` (instance 0; BAR2 ignored), else, in logs without one (ArduCopter
  3.1 and older), ``CTUN``'s barometer altitude;
* attitude — ``ATT``; arming — ``EV``;
* for comparison (``ekf=True``, ``gnss=True``): the autopilot's EKF height — ``XKF1``
  (EKF3), ``NKF1`` (EKF2) or ``EKF1``, the one ``AHRS_EKF_TYPE`` names when it is logged,
  else the first present in that order — and GPS altitude.

A record type that logs no time of its own (EV, and CTUN in ArduCopter 3.1) is timed by
the last IMU record before it in the file. :meth:`DataflashInput.events` yields

    ("imu", t, ax, ay, az, gx, gy, gz)     m/s² FRD specific force, rad/s
    ("baro", t, pressure_pa, temperature_c or None)
    ("attitude", t, roll, pitch, yaw)      rad
    ("armed", t, bool)
    ("ekf_height", t, h, vh)               up-positive
    ("gnss", t, alt_amsl_m, vacc_m or None)

in file order (the order the autopilot wrote them), with times in seconds on the boot
clock, values as logged (a non-finite or absurd value is the pipeline's to refuse).
:class:`DataFlashError` (one line, naming the file and what is missing) when the log
cannot be replayed.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion import decode
from companion.io.dataflash_parser import DataFlashError, DataFlashLog
from companion.io.events import merged

log = logging.getLogger(__name__)

EKF_TYPES = ("XKF1", "NKF1", "EKF1")  # EKF3, EKF2, the first EKF
EKF_BY_PARAM = {2: "NKF1", 3: "XKF1"}  # AHRS_EKF_TYPE -> the EKF's log message
TIME_COLUMNS = ("TimeUS", "TimeMS")


@dataclass
class StreamPlan:
    """Which message (and columns) feeds one stream."""

    kind: str  # "imu", "baro", ...
    message: str
    fields: list[str]
    timed: bool  # has a time column of its own


@dataclass
class DataflashCounts:
    """What the replay input kept and left out, per stream."""

    used: dict[str, int] = field(default_factory=dict)
    other_instance: int = 0  # records of another sensor instance / EKF core
    bad_time: int = 0  # records without a finite time
    no_fix: int = 0  # GPS records without a 3-D fix
    untimed: int = 0  # records timed by the IMU record before them (no time of their own)


class DataflashInput:
    """The replay streams of one DataFlash log (see the module docstring). Use as a
    context manager, or call :meth:`close`."""

    def __init__(self, path: str | os.PathLike[str], *, ekf: bool = False,
                 gnss: bool = False) -> None:
        self.path = path
        self.counts = DataflashCounts()
        names = {"IMU", "BARO", "CTUN", "ATT", "EV", "PARM", "GPS", *EKF_TYPES}
        self._log = DataFlashLog(path, types=names)
        try:
            self.plans = self._plans(ekf, gnss)
        except BaseException:
            self._log.close()
            raise

    def __enter__(self) -> DataflashInput:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._log.close()

    @property
    def stats(self) -> Any:
        """The reader's damage counts (:class:`~companion.io.dataflash_parser.DataFlashStats`)."""
        return self._log.stats

    def stream(self, kind: str) -> str | None:
        """The message that feeds ``kind`` (None: the log has none)."""
        plan = self.plans.get(kind)
        return plan.message if plan is not None else None

    # ------------------------------------------------------------------ planning

    def _columns(self, name: str) -> set[str]:
        """The columns every version of ``name`` has (empty: no records of it)."""
        if not self._log.types().get(name):
            return set()
        versions = [set(f.columns) for f in self._log.formats(name)]
        return set.intersection(*versions) if versions else set()

    def _plan(self, kind: str, name: str, needed: tuple[str, ...],
              optional: tuple[str, ...] = ()) -> StreamPlan | None:
        have = self._columns(name)
        if not have or not set(needed) <= have:
            return None
        fields = [c for c in (*needed, *optional, *TIME_COLUMNS, "I", "C") if c in have]
        if name == "GPS" and "T" in have:
            fields.append("T")
        timed = any(c in have for c in TIME_COLUMNS) or (name == "GPS" and "T" in have)
        return StreamPlan(kind, name, list(dict.fromkeys(fields)), timed)

    def _plans(self, ekf: bool, gnss: bool) -> dict[str, StreamPlan]:
        path = self.path
        plans: dict[str, StreamPlan] = {}
        imu = self._plan("imu", "IMU", ("AccX", "AccY", "AccZ"), ("GyrX", "GyrY", "GyrZ"))
        if imu is None or not imu.timed:
            raise DataFlashError(
                f"{path}: no IMU data to replay: needs IMU records with AccX, AccY, AccZ "
                f"and TimeUS or TimeMS ({self._has()})")
        plans["imu"] = imu
        baro = self._plan("baro", "BARO", ("Press",), ("Temp",))
        if baro is None:
            baro = next((p for c in decode.CTUN_BARO_COLUMNS
                         if (p := self._plan("baro", "CTUN", (c,))) is not None), None)
        if baro is None:
            raise DataFlashError(
                f"{path}: no barometer to replay: needs BARO records with Press, or CTUN "
                f"with {' or '.join(decode.CTUN_BARO_COLUMNS)} ({self._has()})")
        plans["baro"] = baro
        att = self._plan("attitude", "ATT", ("Roll", "Pitch"), ("Yaw",))
        if att is not None:
            plans["attitude"] = att
        ev = self._plan("armed", "EV", ("Id",))
        if ev is not None:
            plans["armed"] = ev
        if ekf:
            name = self._ekf_message()
            p = self._plan("ekf_height", name, ("PD",), ("VD",)) if name else None
            if p is not None:
                plans["ekf_height"] = p
        if gnss:
            p = self._plan("gnss", "GPS", ("Alt", "Status"), ("VAcc",))
            if p is not None:
                plans["gnss"] = p
        for kind, p in plans.items():
            if not p.timed:
                log.info("%s: %s records have no time: timed by the IMU record before them",
                         path, p.message)
            self.counts.used[kind] = 0
        return plans

    def _has(self) -> str:
        types = [n for n, c in self._log.types().items() if c and n != "FMT"]
        shown = ", ".join(types[:30]) + (" ..." if len(types) > 30 else "")
        return f"the log has {shown}" if types else "the log has no records"

    def _ekf_message(self) -> str | None:
        present = [n for n in EKF_TYPES if self._columns(n) >= {"PD"}]
        if not present:
            return None
        wanted = EKF_BY_PARAM.get(self._param("AHRS_EKF_TYPE", -1))
        return wanted if wanted in present else present[0]

    def _param(self, name: str, default: int) -> int:
        if not {"Name", "Value"} <= self._columns("PARM"):
            return default
        cols = self._log.columns("PARM", ["Name", "Value"])
        hits = np.flatnonzero(cols["Name"] == name)
        if not hits.size:
            return default
        v = float(cols["Value"][hits[-1]])
        return int(v) if math.isfinite(v) else default

    # ------------------------------------------------------------------ reading

    def events(self, progress: Callable[[float], None] | None = None
               ) -> Iterator[tuple[Any, ...]]:
        """The samples in file order (see the module docstring); ``progress(bytes done)``
        is called once per scan window."""
        wanted: dict[str, Iterable[str] | None] = {p.message: p.fields for p in
                                                   self.plans.values()}
        last_imu_t = math.nan
        for block in self._log.blocks(wanted):
            streams = []
            imu_cols = block.get(self.plans["imu"].message)
            imu_t = decode.df_time_s(imu_cols) if imu_cols is not None else None
            clock = (imu_cols["_offset"], imu_t) if imu_cols is not None and \
                imu_t is not None else None
            for kind, plan in self.plans.items():
                cols = block.get(plan.message)
                if cols is None:
                    continue
                part = self._stream(kind, cols, clock, last_imu_t)
                if part is not None:
                    streams.append(part)
            if imu_t is not None and imu_t.size:
                last_imu_t = float(imu_t[-1])
            yield from merged(streams)
            if progress is not None and streams:
                progress(float(max(int(part[1][-1]) for part in streams)))

    def _stream(self, kind: str, cols: dict[str, np.ndarray],
                clock: tuple[np.ndarray, np.ndarray] | None, last_imu_t: float
                ) -> tuple[str, np.ndarray, list[Any]] | None:
        c = self.counts
        off = cols["_offset"]
        t = decode.df_gps_time_s(cols) if kind == "gnss" else decode.df_time_s(cols)
        if t is None:  # timed by the last IMU record before each record
            c.untimed += int(off.size)
            t = _time_from(off, clock, last_imu_t)
        keep = np.isfinite(t)
        c.bad_time += int(off.size - np.count_nonzero(keep))
        if kind == "imu":
            prim = decode.df_primary(cols)
            values: list[Any] = list(decode.df_imu(cols))
            name = "imu"
        elif kind == "baro":
            if "Press" in cols:
                prim = decode.df_primary(cols)
                p, temp = decode.df_baro(cols)
            else:
                prim = np.ones(off.size, bool)
                p, temp = decode.df_ctun_baro(cols), None
            values = [p, temp if temp is not None else [None] * off.size]
            name = "baro"
        elif kind == "attitude":
            prim = np.ones(off.size, bool)
            values = list(decode.df_attitude(cols))
            name = "attitude"
        elif kind == "armed":
            prim, armed = decode.df_armed(cols)
            keep = prim  # an arming event applies whatever its time
            values = [armed]
            name = "armed"
        elif kind == "ekf_height":
            prim, h, vh = decode.df_ekf_height(cols)
            values = [h, vh]
            name = "ekf_height"
        else:  # gnss
            fix, alt, vacc = decode.df_gnss(cols)
            primary = decode.df_primary(cols)
            c.no_fix += int(np.count_nonzero(keep & primary & ~fix))
            c.other_instance += int(np.count_nonzero(keep & ~primary))
            prim = fix
            values = [alt, [None if not math.isfinite(v) else v for v in vacc.tolist()]]
            name = "gnss"
        if kind not in ("armed", "gnss"):
            c.other_instance += int(np.count_nonzero(keep & ~prim))
        sel = np.flatnonzero(keep & prim)
        if not sel.size:
            return None
        c.used[kind] = c.used.get(kind, 0) + int(sel.size)
        cols_out = [t[sel]] + [v[sel] if isinstance(v, np.ndarray) else [v[i] for i in
                                                                         sel.tolist()]
                               for v in values]
        return name, off[sel], cols_out

    # ------------------------------------------------------------------ the report

    def read_stats(self) -> dict[str, Any]:
        """The reader's counts in the report's terms (DataFlash has no checksum)."""
        st = self._log.stats
        c = self.counts
        return {"frames": st.records, "crc_errors": 0, "bad_bytes": st.bad_bytes,
                "resyncs": st.resyncs, "truncated_tail": st.truncated_bytes,
                "unknown_types": st.unknown, "bad_formats": st.bad_formats,
                "duplicate_columns": st.duplicate_columns,
                **{k.upper(): v for k, v in c.used.items()},
                "other_instance": c.other_instance, "bad_time": c.bad_time,
                "untimed": c.untimed, "notes": list(st.notes)}


def _time_from(off: np.ndarray, clock: tuple[np.ndarray, np.ndarray] | None,
               last: float) -> np.ndarray:
    """The time of the last IMU record before each offset (``last`` before the block's
    first IMU record)."""
    if clock is None or not clock[0].size:
        return np.full(off.size, last)
    imu_off, imu_t = clock
    i = np.searchsorted(imu_off, off) - 1
    return np.where(i >= 0, imu_t[np.maximum(i, 0)], last)
