"""Hostile field values through the whole path: one message of the vehicle's own stream
(it passed the CRC: a corrupt autopilot, a bit flip the checksum missed, a spoof on an
unsigned link), or of the reference barometer's, carries an extreme value in one field —
NaN, ±inf, ±3.4e38 in a float, the limits of an integer — before the first send and once
the height is sent. Whatever the field, the library path (decode, pipeline, estimator,
output gate, encoder) raises nothing, and every message it sends carries a finite height
near the vehicle's, with a finite positive σ and finite x, y: a bad value is skipped,
counted or refused, never sent.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from typing import Any

import pytest

from companion.api import HeightFuse
from companion.output.gate import Outgoing

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mav

OFFSET = 500.0
HEIGHT_M = 2.0  # the vehicle rests 2 m above its EKF origin
FLOAT_VALUES = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38)
INT_LIMITS = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
              "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1),
              "int32_t": (-(2**31), 2**31 - 1), "uint64_t": (0, 2**64 - 1),
              "int64_t": (-(2**63), 2**63 - 1)}


def _hdr(m: Any, sysid: int = 1) -> Any:
    m._header = mav.MAVLink_header(m.id, srcSystem=sysid, srcComponent=1)
    return m


def stream(seconds: float, flavour: str = "px4") -> Iterator[tuple[float, Any]]:
    """A vehicle at rest: PX4's HIGHRES_IMU 200 Hz, ATTITUDE 100 Hz, SCALED_PRESSURE 50 Hz
    (ArduPilot's: SCALED_IMU 200 Hz and RAW_IMU 50 Hz, ATTITUDE_QUATERNION 100 Hz,
    SCALED_PRESSURE2 50 Hz), LOCAL_POSITION_NED 10 Hz, GPS_RAW_INT 5 Hz, HEARTBEAT 1 Hz;
    a ground reference barometer (system 2) at 5 Hz; arrival = vehicle time + OFFSET + 1 ms."""
    px4 = flavour == "px4"
    for k in range(int(seconds * 200)):
        t = k / 200.0
        r = OFFSET + t + 0.001
        ms = int(t * 1e3)
        if k % 200 == 0:
            yield r, _hdr(mav.MAVLink_heartbeat_message(2, 12 if px4 else 3, 0, 0, 3, 3))
        if k % 40 == 0:
            yield r, _hdr(mav.MAVLink_gps_raw_int_message(
                int(t * 1e6), 3, 473977420, 85455940, 584000 + 2000, 80, 120, 0, 0, 12,
                584000 + 2000 + 48000, 1500, 2500, 300, 0, 0))
        if k % 40 == 20:
            p_ref = 1013.0 + 1e-5 * k  # a new value each time (repeats are no new samples)
            yield r, _hdr(mav.MAVLink_scaled_pressure_message(int(t * 1e3), p_ref, 0.0, 1500,
                                                              0), sysid=2)
        if k % 20 == 0:
            yield r, _hdr(mav.MAVLink_local_position_ned_message(int(t * 1e3), 0.5, -0.25,
                                                                 -HEIGHT_M, 0.0, 0.0, 0.0))
        if k % 4 == 0:
            p = 1013.25 + 0.003 * math.sin(0.7 * k)
            make = mav.MAVLink_scaled_pressure_message if px4 \
                else mav.MAVLink_scaled_pressure2_message
            yield r, _hdr(make(ms, p, 20.0, 2000, 0))
        if px4:
            if k % 2 == 0:
                yield r, _hdr(mav.MAVLink_attitude_message(ms, 0.01, -0.02, 0.5, 0.0, 0.0,
                                                           0.0))
            yield r, _hdr(mav.MAVLink_highres_imu_message(
                int(t * 1e6), 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 1013.25, 0.0,
                0.0, 20.0, 0x1FFF, 0))
            continue
        if k % 2 == 0:
            yield r, _hdr(mav.MAVLink_attitude_quaternion_message(
                ms, 0.99996, 0.005, -0.01, 0.0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0]))
        if k % 4 == 1:
            yield r, _hdr(mav.MAVLink_raw_imu_message(int(t * 1e6), 0, 0, -1000, 0, 0, 0,
                                                      200, 0, 400, 0, 2000))
        yield r, _hdr(mav.MAVLink_scaled_imu_message(ms, 0, 0, -1000, 0, 0, 0, 200, 0, 400,
                                                     2000))


def cases() -> list[tuple[str, str, str, object]]:
    """(flavour, message@system, field, value) for every numeric field of the streams."""
    out = []
    for flavour in ("px4", "ardupilot"):
        samples = {f"{m.get_type()}@{m.get_srcSystem()}": m for _, m in stream(0.2, flavour)}
        for name, msg in sorted(samples.items()):
            for field, ftype in zip(msg.fieldnames, msg.fieldtypes, strict=True):
                if ftype == "float":
                    out += [(flavour, name, field, v) for v in FLOAT_VALUES]
                elif ftype in INT_LIMITS:
                    out += [(flavour, name, field, v) for v in INT_LIMITS[ftype]]
    return out


CASES = cases()


def run_with(flavour: str, name: str, field: str, value: object, at_s: float,
             seconds: float, until_s: float | None = None, bound_m: float = 1.0) -> None:
    """The stream with ``field`` of the first ``name`` at or after ``at_s`` set to
    ``value`` (of every one until ``until_s``, when given); the output asked for at 30 Hz
    throughout; every message sent checked: within ``bound_m`` of the vehicle's 2 m, or of
    0 where the autopilot's height was no datum and our own zero was kept."""
    hf = HeightFuse(reference_sysid=2)
    done = False
    next_out = OFFSET
    sent = 0
    for r, msg in stream(seconds, flavour):
        if f"{msg.get_type()}@{msg.get_srcSystem()}" == name and r >= OFFSET + at_s and not (
                done and (until_s is None or r >= OFFSET + until_s)):
            setattr(msg, field, value)
            done = True
        hf.feed(msg, r)
        if r >= next_out:
            next_out = r + 1.0 / 30.0
            out = hf.gate.next(r)
            if isinstance(out, Outgoing):
                sent += 1
                f = out.encoded.fields
                z, s = float(f["z"]), out.estimate.height_std_m
                near = min(abs(z + HEIGHT_M), abs(z))
                assert math.isfinite(z) and near < bound_m, (flavour, name, field, value, z)
                assert math.isfinite(s) and s > 0.0, (flavour, name, field, value, s)
                assert math.isfinite(float(f["x"])) and math.isfinite(float(f["y"]))
                assert abs(float(f["x"])) < 1e5 and abs(float(f["y"])) < 1e5
    assert done
    assert sent > 0, (flavour, name, field, value, hf.why_silent(next_out))


IDS = [f"{a}:{n}.{f}={v!r}" for a, n, f, v in CASES]


@pytest.mark.parametrize("flavour,name,field,value", CASES, ids=IDS)
def test_one_hostile_field_before_the_first_send(flavour: str, name: str, field: str,
                                                 value: object) -> None:
    run_with(flavour, name, field, value, at_s=0.5, seconds=4.5)


@pytest.mark.slow
@pytest.mark.parametrize("flavour,name,field,value", CASES, ids=IDS)
def test_one_hostile_field_while_sending(flavour: str, name: str, field: str,
                                         value: object) -> None:
    run_with(flavour, name, field, value, at_s=3.0, seconds=6.0)


AUTOPILOT_HEIGHT = [c for c in CASES if c[1] == "LOCAL_POSITION_NED@1"]


@pytest.mark.parametrize("flavour,name,field,value", AUTOPILOT_HEIGHT,
                         ids=[f"{a}:{n}.{f}={v!r}" for a, n, f, v in AUTOPILOT_HEIGHT])
def test_a_hostile_autopilot_height_when_the_datum_is_taken(flavour: str, name: str,
                                                            field: str, value: object) -> None:
    """Every LOCAL_POSITION_NED around the first send carries the value: the datum is
    taken from one of them (a z of 3.4e38 was every height sent, at 9c60cca)."""
    run_with(flavour, name, field, value, at_s=1.0, seconds=4.5, until_s=2.5)


WRONG_ATTITUDES = [("px4", "ATTITUDE@1", "roll", math.pi), ("px4", "ATTITUDE@1", "roll", -1.0),
                   ("px4", "ATTITUDE@1", "pitch", 1.5), ("px4", "ATTITUDE@1", "pitch", -0.8),
                   ("ardupilot", "ATTITUDE_QUATERNION@1", "q1", 0.0),
                   ("ardupilot", "ATTITUDE_QUATERNION@1", "q2", 1.0),
                   ("ardupilot", "ATTITUDE_QUATERNION@1", "q3", -0.7)]


@pytest.mark.parametrize("flavour,name,field,value", WRONG_ATTITUDES,
                         ids=[f"{a}:{n}.{f}={v!r}" for a, n, f, v in WRONG_ATTITUDES])
def test_one_attitude_no_rotation_reaches(flavour: str, name: str, field: str,
                                          value: object) -> None:
    """A well-formed attitude that no rotation reaches from the last one in 10 ms (upside
    down, at rest): the vertical through it would be 2 g wrong until the next sample —
    0.8 m sent with σ 0.03 m at 9c60cca. It is refused (fusion.attitude_check)."""
    run_with(flavour, name, field, value, at_s=3.0, seconds=6.0, bound_m=0.1)
