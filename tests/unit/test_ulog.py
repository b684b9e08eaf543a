"""PX4 ULog replay input: the streams in SI units and height up, every PX4 field-name
variant, time-ordered events, and damaged or hostile files turned into ULogError (never
a hang, never a NaN passed on). The logs are written here by a minimal ULog writer (read
back through pyulog first); the shared PX4 samples are read when present."""

from __future__ import annotations

import math
import os
import struct
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from logwriters import G, ULogWriter

from companion.io.ulog import ULogError, definitions_problem, monotonic_rows, read_ulog
from fusion.atmosphere import isa_pressure, pressure_altitude

pyulog = pytest.importorskip("pyulog")

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "real_logs" / "ulog"


# --------------------------------------------------------------------------- a log

def height_at(t: float) -> float:
    """The written flight: on the ground, a 5 m climb from 4 s to 8 s, then level."""
    return 0.0 if t < 4.0 else 5.0 if t > 8.0 else 5.0 * (t - 4.0) / 4.0


def px4_log(variant: str = "new", seconds: float = 10.0,
            tweak: Callable[[str, int, list], list] | None = None) -> bytes:
    """A PX4-like log. ``variant``: "new" (PX4 ≥ 1.14 names), "old" (≤ 1.13 names, GPS
    altitude in mm), "raw" (only sensor_accel/sensor_gyro and two sensor_baro in
    millibar). ``tweak(topic, row, values)`` may change a row before it is written."""
    w = ULogWriter()
    w.info("sys_name", "PX4")
    w.info("ver_hw", "TEST_WRITER")
    if variant != "raw":
        w.format("sensor_combined", [
            ("uint64_t", "timestamp"), ("float[3]", "gyro_rad"), ("uint32_t", "gyro_integral_dt"),
            ("int32_t", "accelerometer_timestamp_relative"), ("float[3]", "accelerometer_m_s2"),
            ("uint32_t", "accelerometer_integral_dt"), ("uint8_t", "accelerometer_clipping"),
            ("uint8_t[3]", "_padding0")])
        temp = "ambient_temperature" if variant == "new" else "baro_temp_celcius"
        w.format("vehicle_air_data", [
            ("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"),
            ("uint32_t", "baro_device_id"), ("float", "baro_alt_meter"), ("float", temp),
            ("float", "baro_pressure_pa"), ("float", "rho")])
    else:
        for name in ("sensor_accel", "sensor_gyro"):
            w.format(name, [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"),
                            ("uint32_t", "device_id"), ("float", "x"), ("float", "y"),
                            ("float", "z"), ("float", "temperature")])
        w.format("sensor_baro", [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"),
                                 ("uint32_t", "device_id"), ("float", "pressure"),
                                 ("float", "temperature"), ("uint32_t", "error_count")])
    w.format("vehicle_attitude", [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"),
                                  ("float[4]", "q"), ("uint8_t", "quat_reset_counter"),
                                  ("uint8_t[7]", "_padding0")])
    w.format("vehicle_status", [("uint64_t", "timestamp"), ("uint8_t", "arming_state"),
                                ("uint8_t", "nav_state"), ("uint8_t[6]", "_padding0")])
    w.format("vehicle_local_position", [
        ("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float", "z"),
        ("float", "vz"), ("float", "ref_alt"), ("bool", "z_valid"), ("bool", "v_z_valid"),
        ("uint8_t[2]", "_padding0")])
    gps = "sensor_gps" if variant == "new" else "vehicle_gps_position"
    if variant == "new":
        w.format(gps, [("uint64_t", "timestamp"), ("double", "altitude_msl_m"),
                       ("float", "epv"), ("uint8_t", "fix_type"), ("uint8_t[3]", "_padding0")])
    else:
        w.format(gps, [("uint64_t", "timestamp"), ("int32_t", "alt"), ("float", "epv"),
                       ("uint8_t", "fix_type"), ("uint8_t[7]", "_padding0")])
    ids = {}
    if variant != "raw":
        ids["imu"] = w.add_logged("sensor_combined")
        ids["baro"] = w.add_logged("vehicle_air_data")
    else:
        ids["acc"] = w.add_logged("sensor_accel")
        ids["gyr"] = w.add_logged("sensor_gyro")
        ids["baro"] = w.add_logged("sensor_baro")
        ids["baro1"] = w.add_logged("sensor_baro", multi_id=1)
    ids["att"] = w.add_logged("vehicle_attitude")
    ids["status"] = w.add_logged("vehicle_status")
    ids["lpos"] = w.add_logged("vehicle_local_position")
    ids["gps"] = w.add_logged(gps)

    def put(topic: str, row: int, values: list) -> None:
        if tweak is not None:
            values = tweak(topic, row, values)
        w.data(ids[topic], *values)

    t0 = 2_000_000
    for i in range(round(seconds * 250)):
        t = t0 + i * 4000
        ts = t * 1e-6
        h = height_at(ts - 2.0)
        acc = [0.01 * math.sin(i), -0.02, -G]
        gyro = [0.001, -0.002, 0.003 * math.cos(i)]
        if variant != "raw":
            put("imu", i, [t, gyro, 4000, 0, acc, 4000, 0, [0, 0, 0]])
        else:
            put("acc", i, [t, t, 1, *acc, 40.0])
            put("gyr", i, [t + 100, t + 100, 2, *gyro, 40.0])
        if i % 5 == 0:
            put("att", i // 5, [t + 50, t, [1.0, 0.0, 0.0, 0.0], 0, [0] * 7])
        if i % 12 == 0:
            p = isa_pressure(100.0 + h)
            if variant == "raw":
                put("baro", i // 12, [t, t, 3, p / 100.0, 31.0, 0])
                put("baro1", i // 12, [t, t, 4, p / 100.0 + 0.05, 32.0, 0])
            else:
                put("baro", i // 12, [t + 200, t, 3, 100.0 + h, 31.0, p, 1.2])
        if i % 25 == 0:
            put("lpos", i // 25, [t + 300, t, -h, 0.0, 100.0, True, True, [0, 0]])
        if i % 50 == 0:
            alt = 100.0 + h
            fix = 2 if i < 250 else 3
            put("gps", i // 50, [t + 400, alt if variant == "new" else round(alt * 1000),
                                 0.8, fix, [0] * (3 if variant == "new" else 7)])
        if i % 125 == 0:
            armed = 2 if 2.0 <= ts - 2.0 < 9.0 else 1
            put("status", i // 125, [t, armed, 0, [0] * 6])
    return w.bytes()


def _write(tmp_path: Path, data: bytes, name: str = "x.ulg") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


# --------------------------------------------------------------------------- the writer

def test_writer_output_reads_back_through_pyulog(tmp_path: Path) -> None:
    path = _write(tmp_path, px4_log("old", seconds=2.0))
    u = pyulog.ULog(str(path))
    assert not u.file_corruption
    assert u.msg_info_dict["sys_name"] == "PX4"
    data = {(d.name, d.multi_id): d.data for d in u.data_list}
    sc = data[("sensor_combined", 0)]
    assert sc["timestamp"][:3].tolist() == [2_000_000, 2_004_000, 2_008_000]
    assert np.allclose(sc["accelerometer_m_s2[2]"], -G)
    assert "_padding0[0]" not in sc
    assert data[("vehicle_gps_position", 0)]["alt"][0] == 100_000
    assert data[("vehicle_status", 0)]["arming_state"].tolist() == [1, 1, 1, 1]
    assert len(sc["timestamp"]) == 500


# --------------------------------------------------------------------------- streams

@pytest.mark.parametrize("variant", ["new", "old", "raw"])
def test_streams_in_si_units_and_height_up(tmp_path: Path, variant: str) -> None:
    d = read_ulog(_write(tmp_path, px4_log(variant)))
    assert set(d.streams) == {"imu", "attitude", "baro", "armed", "local_position", "gnss"}
    imu = d.imu
    assert imu is not None and imu["t"].size == 2500
    assert np.allclose(imu["az"], -G) and np.allclose(imu["gx"], 0.001)
    assert np.allclose(np.diff(imu["t"]), 0.004)
    assert imu["t"][0] == 2.0
    baro = d.baro
    assert baro is not None
    truth = np.array([height_at(t - 2.0) for t in baro["t"]])
    h_baro = pressure_altitude(baro["pressure_pa"]) - pressure_altitude(isa_pressure(100.0))
    assert np.max(np.abs(h_baro - truth)) < 0.05
    assert np.allclose(baro["temperature_c"], 31.0)
    lp = d.local_position
    assert lp is not None
    assert np.allclose(lp["h"], [height_at(t - 2.0) for t in lp["t"]], atol=1e-5)
    assert lp["h_valid"].all() and np.allclose(lp["ref_alt"], 100.0)
    g = d.gnss
    assert g is not None and np.all(g["fix_type"] >= 3)
    assert d.stats.streams["gnss"].other == 5  # rows before the 3-D fix
    assert np.allclose(g["alt_amsl_m"], [100.0 + height_at(t - 2.0) for t in g["t"]],
                       atol=1e-3)
    att = d.attitude
    assert att is not None and np.allclose(att["w"], 1.0)
    assert np.allclose(np.diff(att["t"]), 0.02)  # timestamp_sample, not timestamp
    armed = d.armed
    assert armed is not None and armed["armed"].dtype == bool
    if variant == "raw":
        assert d.stats.streams["imu"].topic == "sensor_accel"
        assert d.stats.streams["baro"].note.startswith("pressure logged in millibar")
        assert d.stats.instances["sensor_baro"] == [0, 1]
        assert np.allclose(imu["gz"], [0.003 * math.cos(i) for i in range(2500)], atol=2e-3)


def test_other_instance_when_asked(tmp_path: Path) -> None:
    path = _write(tmp_path, px4_log("raw", seconds=2.0))
    b0, b1 = read_ulog(path).baro, read_ulog(path, baro_instance=1).baro
    assert b0 is not None and b1 is not None
    assert np.allclose(b1["pressure_pa"] - b0["pressure_pa"], 5.0, atol=0.02)
    assert np.allclose(b1["temperature_c"], 32.0)
    with pytest.raises(ULogError, match="sensor_baro instance 2 absent"):
        read_ulog(path, baro_instance=2)


def test_events_are_time_ordered_and_typed(tmp_path: Path) -> None:
    d = read_ulog(_write(tmp_path, px4_log("new", seconds=10.0)))
    ev = list(d.events(block=1000))
    t = [e[1] for e in ev]
    assert t == sorted(t)
    kinds = {e[0] for e in ev}
    assert kinds == {"imu", "attitude_q", "baro", "armed", "gnss", "ekf_height"}
    assert sum(e[0] == "imu" for e in ev) == 2500
    assert [e[2] for e in ev if e[0] == "armed"] == [False, True, False]
    armed_t = [e[1] for e in ev if e[0] == "armed"]
    assert armed_t[1] == pytest.approx(4.0) and armed_t[2] == pytest.approx(11.0)
    imu = next(e for e in ev if e[0] == "imu")
    assert len(imu) == 8 and imu[4] == pytest.approx(-G)
    assert all(len(e) == 6 for e in ev if e[0] == "attitude_q")
    baro = next(e for e in ev if e[0] == "baro")
    assert baro[2] > 90_000 and baro[3] == pytest.approx(31.0)
    only = list(d.events(kinds=["baro", "gnss"]))
    assert {e[0] for e in only} == {"baro", "gnss"}


def test_reference_heights_agree(tmp_path: Path) -> None:
    d = read_ulog(_write(tmp_path, px4_log("old")))
    ref = d.reference_heights()
    assert set(ref) == {"ekf", "gps", "baro"}
    ekf, gps, baro = ref["ekf"], ref["gps"], ref["baro"]
    at = np.interp(gps.t, ekf.t, ekf.h)
    assert np.max(np.abs((gps.h - 100.0) - at)) < 0.1
    b = np.interp(ekf.t, baro.t, baro.h)
    assert np.max(np.abs((b - b[0]) - (ekf.h - ekf.h[0]))) < 0.3


def test_missing_streams_are_named(tmp_path: Path) -> None:
    w = ULogWriter()
    w.format("vehicle_air_data", [("uint64_t", "timestamp"), ("float", "baro_alt_meter")])
    w.format("sensor_combined", [("uint64_t", "timestamp"), ("float[3]", "gyro_rad"),
                                 ("float[3]", "accelerometer_m_s2")])
    i = w.add_logged("vehicle_air_data")
    j = w.add_logged("sensor_combined")
    for k in range(5):
        w.data(i, 1000 + k, 10.0)
        w.data(j, 1000 + k, [0, 0, 0], [0, 0, -G])
    path = _write(tmp_path, w.bytes())
    with pytest.raises(ULogError) as info:
        read_ulog(path)
    assert str(info.value) == (f"{path}: no baro: vehicle_air_data has no baro_pressure_pa; "
                               "sensor_baro instance 0 absent")
    d = read_ulog(path, require=("imu",))
    assert "baro" in d.stats.missing and "gnss" in d.stats.missing
    assert d.imu is not None and d.baro is None
    assert list(d.events()) and {e[0] for e in d.events()} == {"imu"}
    assert "attitude" in d.stats.missing
    assert d.stats.missing["armed"] == "vehicle_status.arming_state and actuator_armed absent"


def test_non_finite_rows_skipped_and_counted(tmp_path: Path) -> None:
    def tweak(topic: str, row: int, values: list) -> list:
        if topic == "imu" and row % 100 == 7:
            values[4] = [math.nan, 0.0, -G]
        if topic == "baro" and row == 3:
            values[5] = math.inf
        if topic == "lpos" and row == 2:
            values[4] = math.nan  # ref_alt NaN: EKF2 without origin, the row stays
        return values

    d = read_ulog(_write(tmp_path, px4_log("old", tweak=tweak)))
    assert d.stats.streams["imu"].nonfinite == 25 and d.imu["t"].size == 2475
    assert d.stats.streams["baro"].nonfinite == 1
    assert d.stats.streams["local_position"].nonfinite == 0
    for kind, cols in d.streams.items():
        for name, a in cols.items():
            if a.dtype.kind == "f" and name != "ref_alt":
                assert np.isfinite(a).all(), (kind, name)
    assert all(math.isfinite(x) for e in d.events() for x in e[1:] if isinstance(x, float))


def test_timestamps_out_of_order_are_dropped_and_counted(tmp_path: Path) -> None:
    def tweak(topic: str, row: int, values: list) -> list:
        if topic == "imu" and row == 100:
            values[0] = values[0] ^ (1 << 40)  # one flipped bit: far in the future
        if topic == "imu" and row == 200:
            values[0] = 0  # one far in the past
        if topic == "imu" and row >= 2000:
            values[0] -= 100_000  # a lasting step back of 0.1 s
        return values

    d = read_ulog(_write(tmp_path, px4_log("new", tweak=tweak)))
    t = d.imu["t"]
    assert np.all(np.diff(t) > 0)
    st_imu = d.stats.streams["imu"]
    assert st_imu.non_monotonic == 2 + 25  # the two outliers, then 0.1 s of rows
    assert t.size == 2500 - st_imu.non_monotonic
    assert t[-1] == pytest.approx(2.0 + 2499 * 0.004 - 0.1)


def test_monotonic_rows() -> None:
    t = np.array([1.0, 2.0, 3.0, 1e9, 5.0, 6.0, 0.0, 8.0, 9.0, 7.5, 7.6, 10.0])
    assert t[monotonic_rows(t)].tolist() == [1.0, 2.0, 3.0, 5.0, 6.0, 8.0, 9.0, 10.0]
    assert monotonic_rows(np.array([5.0, 1.0, 2.0])).tolist() == [1, 2]
    assert monotonic_rows(np.array([1.0, 1.0, 1.0])).size == 1
    assert monotonic_rows(np.empty(0)).size == 0


# --------------------------------------------------------------------------- hostile

def _no_hang(fn: Callable[[], object], seconds: float = 20.0) -> BaseException | None:
    out: list[BaseException | None] = []

    def run() -> None:
        try:
            fn()
            out.append(None)
        except BaseException as exc:
            out.append(exc)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(seconds)
    assert not th.is_alive(), "reading did not finish"
    return out[0]


def test_unreadable_files_give_one_line_errors(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.ulg"
    os.mkfifo(fifo)
    exc = _no_hang(lambda: read_ulog(fifo))
    assert isinstance(exc, ULogError) and "not a regular file" in str(exc)
    cases = {
        "empty.ulg": b"",
        "text.ulg": b"not a log at all" * 10,
        "head.ulg": ULogWriter.MAGIC + b"\x01",
    }
    for name, data in cases.items():
        with pytest.raises(ULogError, match="not a ULog file"):
            read_ulog(_write(tmp_path, data, name))
    for path, why in ((tmp_path, "not a regular file"), (tmp_path / "nope.ulg", "cannot open")):
        with pytest.raises(ULogError, match=why):
            read_ulog(path)
    # incompatible flag bits: pyulog's own exception, converted
    data = bytearray(px4_log("new", seconds=0.2))
    data[16 + 3 + 8] = 2
    with pytest.raises(ULogError, match=r"unreadable ULog .*Incompatible") as info:
        read_ulog(_write(tmp_path, bytes(data), "flags.ulg"))
    assert "\n" not in str(info.value)


def test_truncated_log_reads_what_is_there(tmp_path: Path) -> None:
    data = px4_log("old")
    d = read_ulog(_write(tmp_path, data[: len(data) // 2 + 7]))
    assert 1000 < d.imu["t"].size < 1500
    assert np.all(np.diff(d.imu["t"]) > 0)


def test_definitions_that_pyulog_would_loop_on_are_refused(tmp_path: Path) -> None:
    w = ULogWriter()
    w.format("sensor_combined", [("uint64_t", "timestamp")])
    for _ in range(250):  # 100-byte info messages
        w.message(b"I", bytes([10]) + b"char[1] ab" + b"x" * 86)
    # a corrupt header (unknown type, size > 10000) the file ends 99 bytes into: pyulog
    # steps back 19 900 bytes, onto an info message, and walks here again, for ever
    data = w.bytes() + struct.pack("<HB", 20000, ord("z")) + bytes(99)
    assert "for ever" in (definitions_problem(data) or "")
    exc = _no_hang(lambda: read_ulog(_write(tmp_path, data)))
    assert isinstance(exc, ULogError) and "corrupt definitions section" in str(exc)
    assert definitions_problem(px4_log("new", seconds=0.1)) is None
    short = ULogWriter().bytes() + struct.pack("<HB", 20000, ord("z")) + bytes(99)
    assert "before the start" in (definitions_problem(short) or "")


def test_format_bombs_are_refused(tmp_path: Path) -> None:
    w = ULogWriter()
    w.message(b"F", b"sensor_combined:uint64_t timestamp;inner[200] a;")
    w.message(b"F", b"inner:inner2[200] b;")
    w.message(b"F", b"inner2:float[200] c;")
    exc = _no_hang(lambda: read_ulog(_write(tmp_path, w.bytes(), "bomb.ulg")))
    assert isinstance(exc, ULogError) and "more than" in str(exc)
    w = ULogWriter()
    w.message(b"F", b"vehicle_status:uint64_t timestamp;vehicle_status again;")
    with pytest.raises(ULogError, match="contains itself"):
        read_ulog(_write(tmp_path, w.bytes(), "loop.ulg"))


def test_missing_pyulog_names_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                        ) -> None:
    path = _write(tmp_path, px4_log("new", seconds=0.2))
    monkeypatch.setitem(sys.modules, "pyulog", None)
    with pytest.raises(ULogError, match=r"pyulog: pip install 'heightfuse\[ulog\]'"):
        read_ulog(path)


def test_pyulog_console_notes_are_captured(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    data = bytearray(px4_log("new", seconds=1.0))
    del data[len(data) // 2:len(data) // 2 + 3]  # the framing of the data messages shifts
    d = read_ulog(_write(tmp_path, bytes(data)))
    assert capsys.readouterr().out == ""
    assert d.stats.corrupt
    assert d.imu is not None and np.all(np.diff(d.imu["t"]) > 0)


SETTINGS = settings(max_examples=80, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])
BASE = px4_log("new", seconds=0.6)


@pytest.mark.timeout(300)
@SETTINGS
@given(ops=st.lists(st.tuples(st.sampled_from(["set", "insert", "delete", "cut"]),
                              st.floats(0.0, 1.0), st.binary(min_size=1, max_size=24)),
                    min_size=1, max_size=10))
def test_mutated_logs_read_or_give_ulog_error(tmp_path: Path,
                                              ops: list[tuple[str, float, bytes]]) -> None:
    b = bytearray(BASE)
    for op, where, payload in ops:
        # the header kept; where ** 0.25: most damage in the data section, behind the
        # definitions (hypothesis favours small numbers)
        i = 16 + int(where ** 0.25 * (len(b) - 16))
        if op == "set" and b:
            b[min(i, len(b) - 1)] = payload[0]
        elif op == "insert":
            b[i:i] = payload
        elif op == "delete":
            del b[i:i + 4 * payload[0]]
        elif op == "cut":
            del b[i:]
    path = _write(tmp_path, bytes(b), "m.ulg")
    exc = _no_hang(lambda: _read_all(path), 60.0)
    assert exc is None or isinstance(exc, ULogError), repr(exc)
    event("read" if exc is None else str(exc).split(": ", 1)[1][:40])


def _read_all(path: Path) -> None:
    d = read_ulog(path, require=())
    for cols in d.streams.values():
        t = cols["t"]
        assert np.all(np.diff(t) > 0)
        for name, a in cols.items():
            if a.dtype.kind == "f" and name != "ref_alt":
                assert np.isfinite(a).all()
    list(d.events())
    d.reference_heights()


@SETTINGS
@given(data=st.binary(max_size=2000))
def test_arbitrary_bytes_after_a_header(tmp_path: Path, data: bytes) -> None:
    path = _write(tmp_path, BASE[:16] + data, "a.ulg")
    exc = _no_hang(lambda: _read_all(path), 60.0)
    assert exc is None or isinstance(exc, ULogError), repr(exc)
    event("read" if exc is None else str(exc).split(": ", 1)[1][:40])


# --------------------------------------------------------------------------- shared

SAMPLES = {"sample_log_small.ulg": 200.0, "sample_px4_events.ulg": 250.0}


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_shared_px4_samples(name: str) -> None:
    path = SHARED / name
    if not path.exists():
        pytest.skip("shared ULog samples absent")
    d = read_ulog(path)
    assert set(d.streams) == {"imu", "attitude", "baro", "armed", "local_position", "gnss"}
    imu = d.imu
    rate = 1.0 / float(np.median(np.diff(imu["t"])))
    assert rate == pytest.approx(SAMPLES[name], rel=0.05)
    a = np.sqrt(imu["ax"] ** 2 + imu["ay"] ** 2 + imu["az"] ** 2)
    assert abs(float(np.median(a)) - G) < 0.3
    assert float(np.median(imu["az"])) < -9.0  # FRD: z down, specific force up
    p = d.baro["pressure_pa"]
    assert np.all((p > 80_000) & (p < 105_000))
    ref = d.reference_heights()
    ekf, baro = ref["ekf"], ref["baro"]
    b = np.interp(ekf.t, baro.t, baro.h)
    assert np.max(np.abs((b - b[0]) - (ekf.h - ekf.h[0]))) < 3.0
    assert np.all(np.diff([e[1] for e in d.events()]) >= 0)
    assert d.stats.streams["imu"].kept == d.stats.streams["imu"].rows


# --------------------------------------------------------------------------- zero runs

@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.binary(min_size=0, max_size=300),
                          st.sampled_from([0, 5, 70_000, 200_000])), min_size=1, max_size=5))
def test_trimmed_view_is_the_file_with_long_zero_runs_cut(parts: list) -> None:
    import mmap as _mmap

    from companion.io.files import zero_runs
    from companion.io.ulog import ZERO_RUN_KEEP, TrimmedView

    data = b"".join(chunk + bytes(n) for chunk, n in parts) + b"\x01"
    with _mmap.mmap(-1, len(data)) as mm:
        mm[:] = data
        runs = zero_runs(mm, ZERO_RUN_KEEP + 1)
        view = TrimmedView(mm, runs)
        expect = bytearray()
        pos = 0
        for start, end in runs:
            expect += data[pos:start + ZERO_RUN_KEEP]
            pos = end
        expect += data[pos:]
        assert len(view) == len(expect) and view.read_at(0, len(view) + 10) == bytes(expect)
        for i in (0, len(view) // 2, len(view) - 1):
            assert view[i] == expect[i]
        r = view.reader()
        r.seek(len(view) // 3)
        assert r.read(1000) == bytes(expect[len(view) // 3:len(view) // 3 + 1000])
        assert all(data[s:e] == bytes(e - s) and e - s > ZERO_RUN_KEEP for s, e in runs)


def test_zero_filled_tail_is_cut_before_pyulog(tmp_path: Path) -> None:
    """An SD card's preallocated zeros after the log (pyulog steps over them one byte at a
    time): cut short, the log read as without them, the cut noted."""
    base = px4_log("new", seconds=2.0)
    clean = read_ulog(_write(tmp_path, base, "a.ulg"))
    tail = read_ulog(_write(tmp_path, base + bytes(64 << 20), "b.ulg"))
    assert clean.imu is not None and tail.imu is not None
    assert np.array_equal(clean.imu["t"], tail.imu["t"])
    assert any("runs of zero bytes" in n for n in tail.stats.notes)
