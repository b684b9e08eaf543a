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

ArduPilot DataFlash messages (DFReader objects; ArduPilot's log definitions, old firmware in
brackets) decode with the ``df_*`` functions:

============================  ========================================================
IMU                           AccX/Y/Z m/s², GyrX/Y/Z rad/s, body FRD; TimeUS µs
                              [TimeMS ms]. New logs carry every IMU in one type with
                              instance ``I`` (0: the primary); old logs: IMU, IMU2, IMU3.
BARO                          Press Pa, Temp °C (instance ``I``; BAR2 in old logs).
ATT                           Roll, Pitch, Yaw in **degrees**.
EV                            Id 10 armed, 11 disarmed (old firmware: no time stamp).
GPS                           Alt m MSL, Status ≥ 3 a 3-D fix, VAcc m when logged; boot
                              time ``T`` ms in old firmware (TimeMS: GPS week time), else
                              TimeUS.
EKF1 / XKF1                   PD, VD down (core ``C`` 0): the autopilot's own height.
============================  ========================================================
"""

from __future__ import annotations

import math

from companion.io.dataflash import DataflashMessage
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
DF_GPS_3D_FIX = 3  # GPS.Status (AP_GPS::GPS_OK_FIX_3D)
DEG_TO_RAD = math.pi / 180.0


def df_time_s(m: DataflashMessage) -> float:
    """Boot time of a DataFlash message: TimeUS (µs) or TimeMS (ms); NaN without either."""
    t = getattr(m, "TimeUS", None)
    if t is not None:
        return float(t) * 1.0e-6
    t = getattr(m, "TimeMS", None)
    if t is not None:
        return float(t) * 1.0e-3
    return math.nan


def df_instance(m: DataflashMessage) -> int:
    """The sensor instance ``I`` of a DataFlash IMU/BARO message (0 when absent)."""
    try:
        return int(getattr(m, "I", 0))
    except (TypeError, ValueError):
        return 0


def df_imu(m: DataflashMessage) -> tuple[float, float, float, float, float, float]:
    """IMU → (ax, ay, az, gx, gy, gz) in m/s² and rad/s (already SI)."""
    return (m.AccX, m.AccY, m.AccZ, m.GyrX, m.GyrY, m.GyrZ)


def df_baro(m: DataflashMessage) -> tuple[float, float | None]:
    """BARO → (pressure Pa, temperature °C or None)."""
    return (m.Press, getattr(m, "Temp", None))


def df_attitude(m: DataflashMessage) -> tuple[float, float, float]:
    """ATT → (roll, pitch, yaw) in rad."""
    return (m.Roll * DEG_TO_RAD, m.Pitch * DEG_TO_RAD, m.Yaw * DEG_TO_RAD)


def df_armed(m: DataflashMessage) -> bool | None:
    """EV → True (armed), False (disarmed), None (another event)."""
    ev = getattr(m, "Id", None)
    if ev == DF_EV_ARMED:
        return True
    if ev == DF_EV_DISARMED:
        return False
    return None


def df_gnss(m: DataflashMessage) -> tuple[float, float, float | None] | None:
    """GPS (instance 0, a 3-D fix: ``Status`` ≥ 3) → (boot time s, altitude m MSL, vertical
    accuracy m or None); None otherwise. Old firmware times it by ``T`` (boot ms) — its
    TimeMS is the GPS time of week — newer by TimeUS."""
    if df_instance(m) != 0 or getattr(m, "Status", 0) < DF_GPS_3D_FIX:
        return None
    t = getattr(m, "T", None)
    ts = float(t) * 1.0e-3 if t is not None else df_time_s(m)
    vacc = getattr(m, "VAcc", None)
    return (ts, m.Alt, float(vacc) if vacc else None)


def df_ekf_height(m: DataflashMessage) -> tuple[float, float] | None:
    """EKF1 / XKF1 of the primary core → (height up m, vertical speed up m/s); None for
    another core."""
    if getattr(m, "C", 0) not in (0, None):
        return None
    return (down_to_up(m.PD), down_to_up(getattr(m, "VD", 0.0)))
