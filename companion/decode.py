"""MAVLink messages -> plain samples (SI units, vehicle clock), PX4 and ArduPilot sets.

Every function takes one message object with the MAVLink fields as attributes — a
pymavlink message or a :mod:`companion.tlog` record, which look alike — and returns a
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

Accelerations in milli-g are converted with 1 mg = 9.80665e-3 m/s² (standard gravity, as
the autopilots scale them); the local-gravity difference is the estimator's business.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from fusion.frames import down_to_up

MG_TO_MPS2 = 9.80665e-3
MRAD_TO_RAD = 1.0e-3
HPA_TO_PA = 100.0
CDEG_TO_DEG = 0.01

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18

HIGHRES_ACCEL_BITS = 0x07

AUTOPILOT_NAMES = {
    MAV_AUTOPILOT_GENERIC: "generic",
    MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot",
    MAV_AUTOPILOT_PX4: "px4",
}

IMU_TYPES = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")
BARO_TYPES = ("SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3")
ATTITUDE_TYPES = ("ATTITUDE", "ATTITUDE_QUATERNION")
GNSS_TYPES = ("GPS_RAW_INT",)
OTHER_TYPES = ("HEARTBEAT", "LOCAL_POSITION_NED")
ALL_TYPES = IMU_TYPES + BARO_TYPES + ATTITUDE_TYPES + GNSS_TYPES + OTHER_TYPES

ImuTuple = tuple[float, float, float, float, float, float, float]


def imu_highres(msg: Any) -> ImuTuple | None:
    """HIGHRES_IMU → (t, ax, ay, az, gx, gy, gz); None when accel was not updated."""
    fu = msg.fields_updated
    if fu and not fu & HIGHRES_ACCEL_BITS:
        return None
    return (msg.time_usec * 1.0e-6, msg.xacc, msg.yacc, msg.zacc,
            msg.xgyro, msg.ygyro, msg.zgyro)


def imu_scaled(msg: Any) -> ImuTuple:
    """SCALED_IMU/2/3 → (t, ax, ay, az, gx, gy, gz): milli-g and mrad/s to SI."""
    return (msg.time_boot_ms * 1.0e-3,
            msg.xacc * MG_TO_MPS2, msg.yacc * MG_TO_MPS2, msg.zacc * MG_TO_MPS2,
            msg.xgyro * MRAD_TO_RAD, msg.ygyro * MRAD_TO_RAD, msg.zgyro * MRAD_TO_RAD)


def imu_raw(msg: Any) -> ImuTuple:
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


def attitude_euler(msg: Any) -> tuple[float, float, float, float]:
    """ATTITUDE → (t, roll, pitch, yaw) in rad."""
    return (msg.time_boot_ms * 1.0e-3, msg.roll, msg.pitch, msg.yaw)


def attitude_quaternion(msg: Any) -> tuple[float, float, float, float, float]:
    """ATTITUDE_QUATERNION → (t, w, x, y, z)."""
    return (msg.time_boot_ms * 1.0e-3, msg.q1, msg.q2, msg.q3, msg.q4)


def baro_scaled_pressure(msg: Any) -> tuple[float, float, float]:
    """SCALED_PRESSURE/2/3 → (t, pressure Pa, temperature °C)."""
    return (msg.time_boot_ms * 1.0e-3, msg.press_abs * HPA_TO_PA,
            msg.temperature * CDEG_TO_DEG)


def gnss_raw_int(msg: Any) -> tuple[float, float, float | None] | None:
    """GPS_RAW_INT → (t, altitude m MSL, vertical accuracy m or None); None without a 3-D
    fix."""
    if msg.fix_type < mavlink.GPS_FIX_TYPE_3D_FIX:
        return None
    v_acc = getattr(msg, "v_acc", 0)
    return (msg.time_usec * 1.0e-6, msg.alt * 1.0e-3, v_acc * 1.0e-3 if v_acc else None)


def heartbeat(msg: Any) -> tuple[bool, int, int]:
    """HEARTBEAT → (armed, autopilot, type)."""
    return (bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED), msg.autopilot, msg.type)


def is_autopilot_heartbeat(msg: Any) -> bool:
    """A HEARTBEAT from a flight controller (not a GCS, a companion or a script)."""
    return msg.autopilot != MAV_AUTOPILOT_INVALID and msg.type not in (
        MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER)


def local_position_up(msg: Any) -> tuple[float, float, float]:
    """LOCAL_POSITION_NED → (t, height up m, vertical speed up m/s)."""
    return (msg.time_boot_ms * 1.0e-3, down_to_up(msg.z), down_to_up(msg.vz))


def autopilot_name(autopilot: int | None) -> str:
    if autopilot is None:
        return "unknown"
    return AUTOPILOT_NAMES.get(autopilot, f"autopilot {autopilot}")
