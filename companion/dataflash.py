"""ArduPilot DataFlash (.bin) logs through the same pipeline, via pymavlink's DFReader.

Messages used (ArduPilot's log definitions; old firmware in brackets):

* ``IMU`` — AccX/Y/Z m/s², GyrX/Y/Z rad/s, body FRD; ``TimeUS`` µs [``TimeMS`` ms]. In new
  logs one message type carries every IMU with instance ``I``: instance 0 is used (the
  primary); old logs have IMU, IMU2, IMU3 as separate types: ``IMU`` is used.
* ``BARO`` — ``Press`` Pa, ``Temp`` °C (instance ``I`` 0 in new logs; ``BAR2`` ignored).
* ``ATT`` — ``Roll``, ``Pitch``, ``Yaw`` in **degrees** (converted to rad here).
* ``EV`` — Id 10 armed, 11 disarmed.
* ``GPS`` — ``Alt`` m (3-D fix: ``Status`` ≥ 3), ``VAcc`` m when logged; timed by ``T``
  (boot ms) in old firmware — there ``TimeMS`` is the GPS time of week — or ``TimeUS``.
* For comparison only (:func:`read_reference_heights`): ``EKF1.PD`` / ``XKF1.PD`` (core
  ``C`` 0) down position, and ``GPS.Alt`` timed by ``T`` (boot ms) in old firmware —
  there ``TimeMS`` is the GPS time of week — or by ``TimeUS``. ``MODE`` marks ACRO.

A DataFlash log has only the vehicle clock, so the samples go in through the pipeline's
sample-level entry points (no receive clock, no reference barometer).
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from companion.cli import UsageError

log = logging.getLogger(__name__)

DEG = math.pi / 180.0
EV_ARMED = 10
EV_DISARMED = 11
COPTER_ACRO = 1

_TYPES = ("IMU", "BARO", "ATT", "EV", "GPS")


def _time_s(m: Any) -> float:
    """Boot time of a DataFlash message: TimeUS (µs) or TimeMS (ms)."""
    t = getattr(m, "TimeUS", None)
    if t is not None:
        return t * 1.0e-6
    t = getattr(m, "TimeMS", None)
    if t is not None:
        return t * 1.0e-3
    return math.nan


def _gps_time_s(m: Any) -> float:
    """Boot time of a GPS message: ``T`` (ms) in old firmware (whose TimeMS is the GPS
    time of week), else TimeUS."""
    t = getattr(m, "T", None)
    if t is not None:
        return t * 1.0e-3
    t = getattr(m, "TimeUS", None)
    return t * 1.0e-6 if t is not None else math.nan


def _instance(m: Any) -> int:
    i = getattr(m, "I", 0)
    try:
        return int(i)
    except (TypeError, ValueError):
        return 0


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
    with tempfile.TemporaryFile(mode="w+b") as tmp:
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


def open_dataflash(path: str | Path) -> Any:
    """pymavlink's DFReader on ``path``; UsageError when it cannot read it."""
    try:
        from pymavlink import DFReader

        return DFReader.DFReader_binary(str(path), zero_time_base=False)
    except Exception as exc:
        raise UsageError(f"{path}: not a readable DataFlash log ({type(exc).__name__})") from exc


def iter_messages(reader: Any, types: tuple[str, ...]) -> Any:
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


def run_pipeline_dataflash(path: str | Path, pipe: Any, progress: bool = False
                           ) -> dict[str, Any]:
    """Feed a DataFlash log's IMU, BARO, ATT and arming events through the pipeline."""
    chatter = _Chatter()
    with _quiet(chatter):
        reader = open_dataflash(path)
        counts = _feed(reader, pipe, path)
    if chatter.lines:
        log.warning("DataFlash log damaged: %d reader complaints (first: %s)", chatter.lines,
                    chatter.first)
    return {"frames": sum(counts[k] for k in ("IMU", "BARO", "ATT", "EV", "GPS")),
            "crc_errors": 0, "bad_bytes": chatter.lines, "resyncs": 0, "truncated_tail": 0,
            **counts}


def _feed(reader: Any, pipe: Any, path: str | Path) -> dict[str, int]:
    counts = {"IMU": 0, "BARO": 0, "ATT": 0, "EV": 0, "GPS": 0, "other_instance": 0,
              "bad_time": 0}
    peer = pipe.peer_log  # a list when the caller wants the autopilot's EKF height
    types = _TYPES + (("EKF1", "XKF1") if peer is not None else ())
    for m in iter_messages(reader, types):
        name = m.get_type()
        if name == "EV":  # old firmware logs EV without a time: it applies now
            ev = getattr(m, "Id", None)
            if ev in (EV_ARMED, EV_DISARMED):
                counts["EV"] += 1
                pipe.armed_sample(ev == EV_ARMED)
            continue
        t = _gps_time_s(m) if name == "GPS" else _time_s(m)
        if not math.isfinite(t):
            counts["bad_time"] += 1
            continue
        if name == "IMU":
            if _instance(m) != 0:
                counts["other_instance"] += 1
                continue
            counts["IMU"] += 1
            pipe.imu_sample(t, m.AccX, m.AccY, m.AccZ, m.GyrX, m.GyrY, m.GyrZ, source="IMU")
        elif name == "BARO":
            if _instance(m) != 0:
                counts["other_instance"] += 1
                continue
            counts["BARO"] += 1
            pipe.baro_sample(t, m.Press, getattr(m, "Temp", None), source="BARO")
        elif name == "GPS":
            if _instance(m) != 0:
                counts["other_instance"] += 1
                continue
            if getattr(m, "Status", 0) >= 3:
                counts["GPS"] += 1
                vacc = getattr(m, "VAcc", None)
                pipe.gnss_sample(t, m.Alt, vacc if vacc else None)
        elif name == "ATT":
            counts["ATT"] += 1
            pipe.attitude_sample(t, m.Roll * DEG, m.Pitch * DEG, m.Yaw * DEG, source="ATT")
        elif name in ("EKF1", "XKF1") and peer is not None and getattr(m, "C", 0) in (0, None):
            peer.append((t, -m.PD, -getattr(m, "VD", 0.0)))
    if counts["IMU"] == 0:
        raise UsageError(f"{path}: DataFlash log without IMU messages")
    return counts


def read_reference_heights(path: str | Path) -> dict[str, Any]:
    """The log's own heights for comparison: the EKF's (−PD of EKF1, or XKF1 core 0), GPS
    altitude (3-D fix only), and the boot time of the first ACRO switch."""


    chatter = _Chatter()
    with _quiet(chatter):
        return _reference_heights(open_dataflash(path))


def _reference_heights(reader: Any) -> dict[str, Any]:
    import numpy as np

    from companion.compare import Series

    ekf_t: list[float] = []
    ekf_h: list[float] = []
    gps_t: list[float] = []
    gps_h: list[float] = []
    stress_from = math.inf
    for m in iter_messages(reader, ("EKF1", "XKF1", "GPS", "MODE")):
        name = m.get_type()
        if name in ("EKF1", "XKF1"):
            if getattr(m, "C", 0) not in (0, None):
                continue
            ekf_t.append(_time_s(m))
            ekf_h.append(-m.PD)
        elif name == "GPS":
            if getattr(m, "I", 0) not in (0, None) or getattr(m, "Status", 3) < 3:
                continue
            gps_t.append(_gps_time_s(m))
            gps_h.append(m.Alt)
        elif name == "MODE":
            mode = getattr(m, "ModeNum", getattr(m, "Mode", None))
            if mode == COPTER_ACRO and not math.isfinite(stress_from):
                stress_from = _time_s(m)
    return {
        "ekf": Series(np.array(ekf_t), np.array(ekf_h)),
        "gps": Series(np.array(gps_t), np.array(gps_h)),
        "stress_from": stress_from,
    }
