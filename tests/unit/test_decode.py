"""MAVLink → samples: units and conventions for the PX4 and ArduPilot message sets,
for pymavlink messages and fast-reader records alike."""

from __future__ import annotations

import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion import decode
from companion.io.tlog import TlogReader
from companion.mavlink import autopilot_label, message


def both(name: str, **fields: object) -> list[object]:
    """The same message as a pymavlink object and as a fast-reader record."""
    msg = message(name, **fields)
    link = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = msg.pack(link)
    (rec,) = list(TlogReader(struct.pack(">Q", 1_797_000_000_000_000) + frame))
    return [msg, rec]


@pytest.mark.parametrize("i", [0, 1])
def test_highres_imu_si_units(i: int) -> None:
    m = both("HIGHRES_IMU", time_usec=12_345_678, xacc=0.1, yacc=-0.2, zacc=-9.8,
             xgyro=0.01, ygyro=0.02, zgyro=-0.03, fields_updated=0x3F)[i]
    t, ax, ay, az, gx, gy, gz = decode.imu_highres(m)
    assert t == pytest.approx(12.345678)
    assert (ax, ay, az) == pytest.approx((0.1, -0.2, -9.8), abs=1e-6)
    assert (gx, gy, gz) == pytest.approx((0.01, 0.02, -0.03), abs=1e-6)


def test_highres_imu_without_new_accel_is_skipped() -> None:
    m = both("HIGHRES_IMU", time_usec=1, zacc=-9.8, fields_updated=0x38)[1]  # gyro only
    assert decode.imu_highres(m) is None
    m = both("HIGHRES_IMU", time_usec=1, zacc=-9.8, fields_updated=0)[1]  # not filled in
    assert decode.imu_highres(m) is not None


@pytest.mark.parametrize("name", ["SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"])
@pytest.mark.parametrize("i", [0, 1])
def test_scaled_imu_milli_g(name: str, i: int) -> None:
    m = both(name, time_boot_ms=2500, xacc=20, yacc=-15, zacc=-1000, xgyro=100, ygyro=-5,
             zgyro=0)[i]
    t, ax, ay, az, gx, gy, gz = decode.IMU_DECODERS[name](m)
    assert t == pytest.approx(2.5)
    assert az == pytest.approx(-9.80665)  # 1000 mg = standard gravity
    assert (ax, ay) == pytest.approx((20 * 9.80665e-3, -15 * 9.80665e-3))
    assert (gx, gy, gz) == pytest.approx((0.1, -0.005, 0.0))


def test_raw_imu_ardupilot_units() -> None:
    m = both("RAW_IMU", time_usec=2_451_519, xacc=20, yacc=-15, zacc=-970, xgyro=1)[1]
    t, _ax, _ay, az, gx, _, _ = decode.imu_raw(m)
    assert t == pytest.approx(2.451519)
    assert az == pytest.approx(-970 * 9.80665e-3) and gx == pytest.approx(1e-3)


def test_attitude_and_quaternion() -> None:
    m = both("ATTITUDE", time_boot_ms=1000, roll=0.1, pitch=-0.2, yaw=3.0)[1]
    assert decode.attitude_euler(m) == pytest.approx((1.0, 0.1, -0.2, 3.0), abs=1e-6)
    q = both("ATTITUDE_QUATERNION", time_boot_ms=20, q1=1.0, q2=0.0, q3=0.0, q4=0.0)[1]
    assert decode.attitude_quaternion(q) == pytest.approx((0.02, 1.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("name", ["SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3"])
def test_scaled_pressure_hpa_and_cdeg(name: str) -> None:
    for m in both(name, time_boot_ms=2484, press_abs=944.99, temperature=2536):
        t, p, temp = decode.baro_scaled_pressure(m)
        assert t == pytest.approx(2.484)
        assert p == pytest.approx(94499.0, abs=0.01)
        assert temp == pytest.approx(25.36)


def test_heartbeat_armed_and_autopilot() -> None:
    armed = both("HEARTBEAT", type=2, autopilot=3, base_mode=217)[1]
    assert decode.heartbeat(armed) == (True, 3, 2)
    assert decode.is_autopilot_heartbeat(armed)
    disarmed = both("HEARTBEAT", type=2, autopilot=12, base_mode=89)[1]
    assert decode.heartbeat(disarmed)[0] is False
    assert autopilot_label(12) == "px4" and autopilot_label(3) == "ardupilot"
    gcs = both("HEARTBEAT", type=6, autopilot=8)[1]
    assert not decode.is_autopilot_heartbeat(gcs)
    companion = both("HEARTBEAT", type=18, autopilot=8)[1]
    assert not decode.is_autopilot_heartbeat(companion)


def test_local_position_is_turned_up() -> None:
    m = both("LOCAL_POSITION_NED", time_boot_ms=500, z=-3.5, vz=0.25)[1]
    t, h, vz = decode.local_position_up(m)
    assert (t, h, vz) == pytest.approx((0.5, 3.5, -0.25))
