"""Property tests of the decoders (hypothesis): for any field values a frame can carry —
every integer of the field's type, every float32 including NaN, ±inf, subnormals — the
MAVLink decoders give the same sample from pymavlink's message and from the fast reader's
record of the same frame, in SI units by the documented factors, and never raise; the
DataFlash column decoders take any column arrays (any width, NaN, huge or missing columns)
and return float64 columns of the same length by the documented formulas."""

from __future__ import annotations

import math
import struct

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion import decode
from companion.io.tlog import TlogReader
from companion.mavlink import CDEG_TO_DEG, HPA_TO_PA, MG_TO_MPS2, MRAD_TO_RAD, message_class
from fusion.atmosphere import isa_pressure

SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
RANGES = {"int8_t": (-(1 << 7), (1 << 7) - 1), "uint8_t": (0, 255),
          "int16_t": (-(1 << 15), (1 << 15) - 1), "uint16_t": (0, (1 << 16) - 1),
          "int32_t": (-(1 << 31), (1 << 31) - 1), "uint32_t": (0, (1 << 32) - 1),
          "uint64_t": (0, (1 << 64) - 1)}
F32 = st.floats(width=32, allow_nan=True, allow_infinity=True)


def frame_fields(name: str) -> st.SearchStrategy[dict[str, object]]:
    """Any values the fields of ``name`` can carry on the wire."""
    cls = message_class(name, mav2)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    out: dict[str, st.SearchStrategy[object]] = {}
    for f, t in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        one: st.SearchStrategy[object] = F32 if t == "float" else st.integers(*RANGES[t])
        n = lengths.get(f, 0)
        out[f] = st.lists(one, min_size=n, max_size=n) if n else one
    return st.fixed_dictionaries(out)


def both(name: str, fields: dict[str, object]) -> tuple[object, object]:
    """pymavlink's message of the packed frame, and the fast reader's record of it."""
    cls = message_class(name, mav2)
    link = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = cls(*(fields[f] for f in cls.fieldnames)).pack(link)
    rec = next(iter(TlogReader(struct.pack(">Q", 1_797_000_000_000_000) + frame)))
    parsed = mav2.MAVLink(None).decode(bytearray(frame))
    return parsed, rec


def same(a: tuple[float, ...] | None, b: tuple[float, ...] | None) -> bool:
    if a is None or b is None:
        return a is b
    return all((x == y) or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


def f32(x: object) -> float:
    return struct.unpack("<f", struct.pack("<f", float(x)))[0]  # type: ignore[arg-type]


@SETTINGS
@given(frame_fields("HIGHRES_IMU"))
def test_highres_imu(fields: dict[str, object]) -> None:
    pm, rec = both("HIGHRES_IMU", fields)
    a, b = decode.imu_highres(pm), decode.imu_highres(rec)
    assert same(a, b)
    if a is not None:
        assert a[0] == fields["time_usec"] * 1e-6  # type: ignore[operator]
        assert same(a[1:4], tuple(f32(fields[k]) for k in ("xacc", "yacc", "zacc")))
    else:
        assert fields["fields_updated"] and not fields["fields_updated"] & 0x7  # type: ignore[operator]


@SETTINGS
@given(st.sampled_from(["SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU"]), st.data())
def test_scaled_and_raw_imu(name: str, data: st.DataObject) -> None:
    fields = data.draw(frame_fields(name))
    pm, rec = both(name, fields)
    dec = decode.IMU_DECODERS[name]
    a, b = dec(pm), dec(rec)
    assert same(a, b) and a is not None
    assert all(math.isfinite(x) for x in a)
    assert a[3] == fields["zacc"] * MG_TO_MPS2  # type: ignore[operator]
    assert a[6] == fields["zgyro"] * MRAD_TO_RAD  # type: ignore[operator]


@SETTINGS
@given(st.sampled_from(["SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3"]),
       st.data())
def test_scaled_pressure(name: str, data: st.DataObject) -> None:
    fields = data.draw(frame_fields(name))
    pm, rec = both(name, fields)
    a, b = decode.baro_scaled_pressure(pm), decode.baro_scaled_pressure(rec)
    assert same(a, b)
    assert same((a[1], a[2]), (f32(fields["press_abs"]) * HPA_TO_PA,
                               fields["temperature"] * CDEG_TO_DEG))  # type: ignore[operator]


@SETTINGS
@given(frame_fields("ATTITUDE"), frame_fields("ATTITUDE_QUATERNION"),
       frame_fields("LOCAL_POSITION_NED"), frame_fields("HEARTBEAT"))
def test_attitude_position_heartbeat(att: dict[str, object], q: dict[str, object],
                                     lpos: dict[str, object], hb: dict[str, object]) -> None:
    for name, fields, dec in (("ATTITUDE", att, decode.attitude_euler),
                              ("ATTITUDE_QUATERNION", q, decode.attitude_quaternion),
                              ("LOCAL_POSITION_NED", lpos, decode.local_position_up)):
        pm, rec = both(name, fields)
        assert same(dec(pm), dec(rec))
    pm, rec = both("LOCAL_POSITION_NED", lpos)
    _, h, vz = decode.local_position_up(rec)
    assert same((h, vz), (-f32(lpos["z"]), -f32(lpos["vz"])))
    pm, rec = both("HEARTBEAT", hb)
    assert decode.heartbeat(pm) == decode.heartbeat(rec)
    assert decode.heartbeat(rec)[0] == bool(hb["base_mode"] & 0x80)  # type: ignore[operator]


# --------------------------------------------------------------------------- DataFlash

DTYPES = st.sampled_from([np.float32, np.float64, np.int16, np.int32, np.uint32, np.uint64,
                          np.int64, np.uint8])


def column(n: int) -> st.SearchStrategy[np.ndarray]:
    return DTYPES.flatmap(lambda dt: hnp.arrays(dt, n))


@st.composite
def columns(draw: st.DrawFn, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    n = draw(st.integers(0, 30))
    cols = {"_offset": np.arange(n, dtype=np.int64) * 40}
    for name in names:
        if draw(st.booleans()) or name in ("AccX", "Press", "Roll", "PD", "Alt", "Id"):
            cols[name] = draw(column(n))
    return cols


def _f(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


@SETTINGS
@given(columns(("TimeUS", "TimeMS", "T", "I", "C", "AccX", "AccY", "AccZ", "GyrX", "GyrY",
                "GyrZ", "Press", "Temp", "Roll", "Pitch", "Yaw", "PD", "VD", "Alt", "Status",
                "VAcc", "Id", "BarAlt")))
def test_dataflash_column_decoders(cols: dict[str, np.ndarray]) -> None:
    n = len(cols["_offset"])
    with np.errstate(all="ignore"):
        outs = [*decode.df_imu(cols), decode.df_baro(cols)[0], *decode.df_attitude(cols),
                *decode.df_ekf_height(cols)[1:], *decode.df_gnss(cols)[1:],
                decode.df_ctun_baro(cols)]
    for a in outs:
        assert a.dtype == np.float64 and a.shape == (n,)
    for mask in (decode.df_primary(cols), *decode.df_armed(cols), decode.df_gnss(cols)[0]):
        assert mask.dtype == bool and mask.shape == (n,)
    t = decode.df_time_s(cols)
    if "TimeUS" in cols:
        assert t is not None and np.array_equal(t, _f(cols["TimeUS"]) * 1e-6, equal_nan=True)
    elif "TimeMS" in cols:
        assert t is not None and np.array_equal(t, _f(cols["TimeMS"]) * 1e-3, equal_nan=True)
    else:
        assert t is None
    ax = decode.df_imu(cols)[0]
    assert np.array_equal(ax, _f(cols["AccX"]), equal_nan=True)
    roll = decode.df_attitude(cols)[0]
    assert np.array_equal(roll, _f(cols["Roll"]) * (math.pi / 180.0), equal_nan=True)
    h = decode.df_ekf_height(cols)[1]
    assert np.array_equal(h, -_f(cols["PD"]), equal_nan=True)
    armed_rows, armed = decode.df_armed(cols)
    ids = np.asarray(cols["Id"])
    assert np.array_equal(armed, ids == 10)
    assert np.array_equal(armed_rows, (ids == 10) | (ids == 11))


@SETTINGS
@given(hnp.arrays(np.float64, st.integers(0, 20),
                  elements=st.floats(-1000.0, 9000.0, allow_nan=False)))
def test_ctun_altitude_is_the_standard_atmosphere(alt: np.ndarray) -> None:
    p = decode.df_ctun_baro({"_offset": np.arange(alt.size), "BarAlt": alt})
    assert np.allclose(p, [isa_pressure(float(a)) for a in alt], rtol=1e-12)
