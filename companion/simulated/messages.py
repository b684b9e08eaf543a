"""A simulated vehicle's samples as MAVLink fields: the one encoder of the simulated autopilot
and of the synthetic tlogs (SI units in, MAVLink's units out, as the autopilots send them).

Times are given as the integers the messages carry (``time_usec`` µs, ``time_boot_ms``
ms); accelerations in m/s² become milli-g and rates in rad/s become mrad/s for the integer
IMU messages (clamped to int16, NaN as 0, as an autopilot's driver would), pressures in Pa
become hPa and temperatures in °C become c°C.
"""

from __future__ import annotations

import math
import struct
from typing import Any

from companion.mavlink import (
    CDEG_TO_DEG,
    HPA_TO_PA,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_TYPE_QUADROTOR,
    MG_TO_MPS2,
    MRAD_TO_RAD,
)
from fusion.frames import quaternion_from_euler

INT16_MIN, INT16_MAX = -32768, 32767
HIGHRES_UPDATED_IMU = 0x003F  # accel and gyro
HIGHRES_UPDATED_IMU_AND_BARO = 0x1E3F  # ... and abs/diff pressure, pressure altitude, temp
MAG_GAUSS = (0.2, 0.0, 0.4)  # a constant magnetic field (not used by the companion)
IMU_TEMPERATURE_CDEG = 2500
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
_TLOG_TIME = struct.Struct(">Q")


def _int16(v: float, scale: float) -> int:
    if not math.isfinite(v):
        return 0
    return max(INT16_MIN, min(INT16_MAX, round(v / scale)))


def scaled_imu_ints(ax: float, ay: float, az: float, gx: float, gy: float, gz: float
                    ) -> dict[str, int]:
    """Accelerations (m/s²) and rates (rad/s) as SCALED_IMU / RAW_IMU carry them."""
    return {"xacc": _int16(ax, MG_TO_MPS2), "yacc": _int16(ay, MG_TO_MPS2),
            "zacc": _int16(az, MG_TO_MPS2), "xgyro": _int16(gx, MRAD_TO_RAD),
            "ygyro": _int16(gy, MRAD_TO_RAD), "zgyro": _int16(gz, MRAD_TO_RAD)}


def imu_fields(name: str, time_usec: int, ax: float, ay: float, az: float, gx: float,
               gy: float, gz: float, pressure_pa: float | None = None,
               temperature_c: float = 20.0) -> dict[str, Any]:
    """HIGHRES_IMU (SI; with the barometer's pressure when given), RAW_IMU (µs time) or
    SCALED_IMU/2/3 (ms time) fields of one IMU sample."""
    if name == "HIGHRES_IMU":
        baro = pressure_pa is not None
        return {"time_usec": time_usec, "xacc": ax, "yacc": ay, "zacc": az, "xgyro": gx,
                "ygyro": gy, "zgyro": gz, "xmag": MAG_GAUSS[0], "ymag": MAG_GAUSS[1],
                "zmag": MAG_GAUSS[2],
                "abs_pressure": pressure_pa / HPA_TO_PA if pressure_pa is not None else 0.0,
                "diff_pressure": 0.0, "pressure_alt": 0.0,
                "temperature": temperature_c if baro else 20.0,
                "fields_updated": HIGHRES_UPDATED_IMU_AND_BARO if baro else HIGHRES_UPDATED_IMU,
                "id": 0}
    ints = scaled_imu_ints(ax, ay, az, gx, gy, gz)
    time = {"time_usec": time_usec} if name == "RAW_IMU" else {
        "time_boot_ms": (time_usec // 1000) & 0xFFFFFFFF}
    return {**time, **ints, "xmag": 0, "ymag": 0, "zmag": 0,
            "temperature": IMU_TEMPERATURE_CDEG}


def pressure_fields(time_boot_ms: int, pressure_pa: float, temperature_c: float
                    ) -> dict[str, Any]:
    """SCALED_PRESSURE/2/3 fields: hPa and c°C (an integer, as autopilots send it)."""
    return {"time_boot_ms": time_boot_ms & 0xFFFFFFFF, "press_abs": pressure_pa / HPA_TO_PA,
            "press_diff": 0.0, "temperature": round(temperature_c * (1.0 / CDEG_TO_DEG)),
            "temperature_press_diff": 0}


def attitude_fields(name: str, time_boot_ms: int, roll: float, pitch: float, yaw: float,
                    rates: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> dict[str, Any]:
    """ATTITUDE (Euler, rad) or ATTITUDE_QUATERNION (w, x, y, z) fields."""
    ms = time_boot_ms & 0xFFFFFFFF
    rollspeed, pitchspeed, yawspeed = rates
    speeds = {"rollspeed": rollspeed, "pitchspeed": pitchspeed, "yawspeed": yawspeed}
    if name == "ATTITUDE":
        return {"time_boot_ms": ms, "roll": roll, "pitch": pitch, "yaw": yaw, **speeds}
    w, x, y, z = quaternion_from_euler(roll, pitch, yaw)
    return {"time_boot_ms": ms, "q1": w, "q2": x, "q3": y, "q4": z, **speeds}


def heartbeat_fields(autopilot: int, armed: bool, system_status: int,
                     mav_type: int = MAV_TYPE_QUADROTOR,
                     base_mode: int = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) -> dict[str, Any]:
    """A vehicle's HEARTBEAT (the armed flag added to ``base_mode``)."""
    base = base_mode | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return {"type": mav_type, "autopilot": autopilot, "base_mode": base, "custom_mode": 0,
            "system_status": system_status, "mavlink_version": 3}


def local_position_fields(time_boot_ms: int, x: float, y: float, height_m: float,
                          vz_up_mps: float) -> dict[str, Any]:
    """The autopilot's own estimate: LOCAL_POSITION_NED (z and vz down)."""
    return {"time_boot_ms": time_boot_ms & 0xFFFFFFFF, "x": x, "y": y, "z": -height_m,
            "vx": 0.0, "vy": 0.0, "vz": -vz_up_mps}


def tlog_record(recv_s: float, frame: bytes) -> bytes:
    """One tlog record: the 8-byte big-endian receive time (µs since the epoch), the frame."""
    return _TLOG_TIME.pack(int(recv_s * 1e6)) + frame
