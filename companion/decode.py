"""Messages -> plain samples (SI units, vehicle clock): MAVLink (PX4, ArduPilot) and DataFlash.

Every function takes one message object with the MAVLink fields as attributes — a
pymavlink message or a :mod:`companion.io.tlog` record, which look alike — and returns a
plain tuple of floats (the replay hot path stays allocation-light); ``None`` when the
message carries no new measurement. Units (MAVLink common.xml):

============================  ========================================================
HIGHRES_IMU                   time_usec µs; x/y/zacc m/s²; x/y/zgyro rad/s; FRD.
                              ``fields_updated`` bits 0-2 = accel (0 = not filled in).
RAW_IMU                       time_usec µs; ArduPilot fills it like SCALED_IMU
                              (milli-g, mrad/s); PX4 does not send it.
SCALED_IMU / 2 / 3            time_boot_ms ms; acc milli-g (int16); gyro mrad/s.
ATTITUDE                      time_boot_ms; roll, pitch, yaw rad (FRD w.r.t. NED).
ATTITUDE_QUATERNION           time_boot_ms; q1..q4 = w, x, y, z (body→NED).
SCALED_PRESSURE / 2 / 3       time_boot_ms; press_abs hPa; temperature cdegC.
HEARTBEAT                     base_mode bit 7 (MAV_MODE_FLAG_SAFETY_ARMED): armed;
                              autopilot MAV_AUTOPILOT_* (3 ArduPilot, 12 PX4).
LOCAL_POSITION_NED            time_boot_ms; z, vz down-positive (→ up via fusion.frames).
GPS_RAW_INT                   time_usec µs (the fix's boot time on ArduPilot and PX4); alt
                              mm MSL; fix_type GPS_FIX_TYPE; v_acc mm (MAVLink 2
                              extension, 0 = unknown). The receiver's own altitude, not the
                              autopilot's estimate (GLOBAL_POSITION_INT holds that: its
                              barometer is in it, so it is not fed to the estimator).
============================  ========================================================

The units and message families are :mod:`companion.mavlink`'s.

ArduPilot DataFlash logs are decoded a block of records at a time: the ``df_*`` functions
take the column arrays of one message type (:meth:`companion.io.dataflash_parser.
DataFlashLog.blocks`) and return float64 arrays in SI units; a value a hostile log makes
absurd stays what it is (NaN, huge) for the pipeline and the estimator to refuse and count.
ArduPilot's log definitions, old firmware in brackets:

============================  ========================================================
IMU                           AccX/Y/Z m/s², GyrX/Y/Z rad/s, body FRD; TimeUS µs
                              [TimeMS ms]. New logs carry every IMU in one type with
                              instance ``I`` (0: the primary); old logs: IMU, IMU2, IMU3.
BARO                          Press Pa, Temp °C (instance ``I``; BAR2 in old logs).
CTUN                          BarAlt [ArduCopter ≤ 3.2] / BAlt m: the barometer's
                              altitude, the only barometer of ArduCopter 3.1 logs (which
                              time no CTUN record); turned into a pressure through the
                              standard atmosphere.
ATT                           Roll, Pitch, Yaw in **degrees**.
EV                            Id 10 armed, 11 disarmed.
EKF1 / NKF1 / XKF1            PD, VD down (core ``C`` 0 where logged): the autopilot's
                              own height (EKF1: the first EKF, NKF1: EKF2, XKF1: EKF3).
GPS                           Alt m (AMSL), Status ≥ 3 (3-D fix), VAcc m where logged,
                              instance ``I``; boot time ``T`` ms in old firmware (there
                              ``TimeMS`` is the GPS time of week), else TimeUS.
============================  ========================================================
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from companion.mavlink import (
    CDEG_TO_DEG,
    GPS_FIX_TYPE_3D_FIX,
    HIGHRES_IMU_UPDATED_ACCEL,
    HPA_TO_PA,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MG_TO_MPS2,
    MM_TO_M,
    MRAD_TO_RAD,
    Message,
    is_autopilot,
)
from fusion.atmosphere import isa_pressure
from fusion.frames import down_to_up

ImuTuple = tuple[float, float, float, float, float, float, float]


def imu_highres(msg: Message) -> ImuTuple | None:
    """HIGHRES_IMU → (t, ax, ay, az, gx, gy, gz); None when accel was not updated."""
    fu = msg.fields_updated
    if fu and not fu & HIGHRES_IMU_UPDATED_ACCEL:
        return None
    return (msg.time_usec * 1.0e-6, msg.xacc, msg.yacc, msg.zacc,
            msg.xgyro, msg.ygyro, msg.zgyro)


def imu_scaled(msg: Message) -> ImuTuple:
    """SCALED_IMU/2/3 → (t, ax, ay, az, gx, gy, gz): milli-g and mrad/s to SI."""
    return (msg.time_boot_ms * 1.0e-3,
            msg.xacc * MG_TO_MPS2, msg.yacc * MG_TO_MPS2, msg.zacc * MG_TO_MPS2,
            msg.xgyro * MRAD_TO_RAD, msg.ygyro * MRAD_TO_RAD, msg.zgyro * MRAD_TO_RAD)


def imu_raw(msg: Message) -> ImuTuple:
    """RAW_IMU (ArduPilot: milli-g, mrad/s like SCALED_IMU, µs time) → SI."""
    return (msg.time_usec * 1.0e-6,
            msg.xacc * MG_TO_MPS2, msg.yacc * MG_TO_MPS2, msg.zacc * MG_TO_MPS2,
            msg.xgyro * MRAD_TO_RAD, msg.ygyro * MRAD_TO_RAD, msg.zgyro * MRAD_TO_RAD)


IMU_DECODERS = {
    "HIGHRES_IMU": imu_highres,
    "SCALED_IMU": imu_scaled,
    "SCALED_IMU2": imu_scaled,
    "SCALED_IMU3": imu_scaled,
    "RAW_IMU": imu_raw,
}


def attitude_euler(msg: Message) -> tuple[float, float, float, float]:
    """ATTITUDE → (t, roll, pitch, yaw) in rad."""
    return (msg.time_boot_ms * 1.0e-3, msg.roll, msg.pitch, msg.yaw)


def attitude_quaternion(msg: Message) -> tuple[float, float, float, float, float]:
    """ATTITUDE_QUATERNION → (t, w, x, y, z)."""
    return (msg.time_boot_ms * 1.0e-3, msg.q1, msg.q2, msg.q3, msg.q4)


def baro_scaled_pressure(msg: Message) -> tuple[float, float, float]:
    """SCALED_PRESSURE/2/3 → (t, pressure Pa, temperature °C)."""
    return (msg.time_boot_ms * 1.0e-3, msg.press_abs * HPA_TO_PA,
            msg.temperature * CDEG_TO_DEG)


def gnss_raw_int(msg: Message) -> tuple[float, float, float | None] | None:
    """GPS_RAW_INT → (t, altitude m MSL, vertical accuracy m or None); None without a 3-D
    fix."""
    if msg.fix_type < GPS_FIX_TYPE_3D_FIX:
        return None
    v_acc = getattr(msg, "v_acc", 0)
    return (msg.time_usec * 1.0e-6, msg.alt * MM_TO_M, v_acc * MM_TO_M if v_acc else None)


def heartbeat(msg: Message) -> tuple[bool, int, int]:
    """HEARTBEAT → (armed, autopilot, type)."""
    return (bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED), msg.autopilot, msg.type)


def is_autopilot_heartbeat(msg: Message) -> bool:
    """A HEARTBEAT from a flight controller (not a GCS, a companion or a script)."""
    return is_autopilot(msg.autopilot, msg.type)


def local_position_up(msg: Message) -> tuple[float, float, float]:
    """LOCAL_POSITION_NED → (t, height up m, vertical speed up m/s)."""
    return (msg.time_boot_ms * 1.0e-3, down_to_up(msg.z), down_to_up(msg.vz))


# ------------------------------------------------------------------ DataFlash
DF_EV_ARMED = 10
DF_EV_DISARMED = 11
DF_GPS_FIX_3D = 3
DEG_TO_RAD = math.pi / 180.0

Columns = Mapping[str, np.ndarray]
Array = np.ndarray


def _f64(cols: Columns, name: str, n: int, default: float = math.nan) -> Array:
    """Column ``name`` as float64 (``default`` where the record has no such column)."""
    a = cols.get(name)
    if a is None:
        return np.full(n, default)
    with np.errstate(invalid="ignore"):  # a signalling NaN widened stays a NaN (counted later)
        return np.asarray(a, dtype=np.float64)


def df_rows(cols: Columns) -> int:
    """Number of records in a block of columns."""
    return len(cols["_offset"]) if "_offset" in cols else len(next(iter(cols.values()), ()))


def df_time_s(cols: Columns) -> Array | None:
    """Boot time (s): TimeUS (µs) or TimeMS (ms); None when the type logs no time."""
    if "TimeUS" in cols:
        return np.asarray(cols["TimeUS"], dtype=np.float64) * 1.0e-6
    if "TimeMS" in cols:
        return np.asarray(cols["TimeMS"], dtype=np.float64) * 1.0e-3
    return None


def df_gps_time_s(cols: Columns) -> Array | None:
    """Boot time (s) of GPS records: ``T`` (ms) in old firmware, whose TimeMS is the GPS
    time of week, else TimeUS."""
    if "T" in cols:
        return np.asarray(cols["T"], dtype=np.float64) * 1.0e-3
    if "TimeUS" in cols:
        return np.asarray(cols["TimeUS"], dtype=np.float64) * 1.0e-6
    return None


def df_primary(cols: Columns) -> Array:
    """Rows of the primary sensor: instance ``I`` (or core ``C``) 0; all without one."""
    n = df_rows(cols)
    for name in ("I", "C"):
        if name in cols:
            primary: Array = np.asarray(cols[name]) == 0
            return primary
    return np.ones(n, dtype=bool)


def df_imu(cols: Columns) -> tuple[Array, Array, Array, Array, Array, Array]:
    """IMU → (ax, ay, az, gx, gy, gz), m/s² and rad/s (logged in SI; a missing gyro
    column reads 0)."""
    n = df_rows(cols)
    return (_f64(cols, "AccX", n), _f64(cols, "AccY", n), _f64(cols, "AccZ", n),
            _f64(cols, "GyrX", n, 0.0), _f64(cols, "GyrY", n, 0.0), _f64(cols, "GyrZ", n, 0.0))


def df_baro(cols: Columns) -> tuple[Array, Array | None]:
    """BARO → (pressure Pa, temperature °C or None without a Temp column)."""
    n = df_rows(cols)
    temp = _f64(cols, "Temp", n) if "Temp" in cols else None
    return _f64(cols, "Press", n), temp


CTUN_BARO_COLUMNS = ("BarAlt", "BAlt")


def df_ctun_baro(cols: Columns) -> Array:
    """CTUN's barometer altitude (m) → the standard atmosphere's pressure at it (Pa): the
    barometer of logs that have no BARO (the altitude is relative to the ground, so the
    pressure level is nominal; the estimator refers heights to its start anyway)."""
    n = df_rows(cols)
    name = next((c for c in CTUN_BARO_COLUMNS if c in cols), CTUN_BARO_COLUMNS[0])
    alt: Any = _f64(cols, name, n)  # isa_pressure is element-wise on arrays
    with np.errstate(invalid="ignore", over="ignore"):
        out: Array = np.asarray(isa_pressure(alt), dtype=np.float64)
    return out


def df_attitude(cols: Columns) -> tuple[Array, Array, Array]:
    """ATT → (roll, pitch, yaw) in rad (logged in degrees)."""
    n = df_rows(cols)
    return (_f64(cols, "Roll", n) * DEG_TO_RAD, _f64(cols, "Pitch", n) * DEG_TO_RAD,
            _f64(cols, "Yaw", n, 0.0) * DEG_TO_RAD)


def df_armed(cols: Columns) -> tuple[Array, Array]:
    """EV → (rows that are arming events, armed) — Id 10 armed, 11 disarmed."""
    ev = np.asarray(cols.get("Id", np.zeros(df_rows(cols), np.int64)))
    return (ev == DF_EV_ARMED) | (ev == DF_EV_DISARMED), ev == DF_EV_ARMED


def df_ekf_height(cols: Columns) -> tuple[Array, Array, Array]:
    """EKF1 / NKF1 / XKF1 → (rows of the primary core, height up m, vertical speed up
    m/s)."""
    n = df_rows(cols)
    return (df_primary(cols), down_to_up(_f64(cols, "PD", n)),
            down_to_up(_f64(cols, "VD", n, 0.0)))


def df_gnss(cols: Columns) -> tuple[Array, Array, Array]:
    """GPS → (rows of the primary receiver with a 3-D fix, altitude AMSL m, vertical
    accuracy m (NaN: not logged or 0))."""
    n = df_rows(cols)
    status = _f64(cols, "Status", n, 0.0)
    vacc = _f64(cols, "VAcc", n)
    vacc = np.where(vacc > 0, vacc, math.nan)
    return df_primary(cols) & (status >= DF_GPS_FIX_3D), _f64(cols, "Alt", n), vacc
