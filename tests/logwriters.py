"""Logs the tests write themselves, so that the suite never depends on the shared ones:
minimal DataFlash and ULog writers, a physically consistent flight (the accelerometer sees
the climb the barometer sees), ArduPilot-like DataFlash and PX4-like ULog files of it, and
helpers to damage a tlog the way a flipped bit or a faulty sensor would.

Import with ``from logwriters import ...`` (the tests folder is on the path).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from pathlib import Path

from companion.io.tlog import crc_mcrf4xx, spec_for
from fusion.atmosphere import isa_pressure

G = 9.80665
HDR = b"\xa3\x95"

# ArduPilot's format characters as C types (AP_Logger/LogStructure.h), for the writer
STRUCT = {"a": "32h", "b": "b", "B": "B", "g": "e", "h": "h", "H": "H", "i": "i", "I": "I",
          "f": "f", "d": "d", "n": "4s", "N": "16s", "Z": "64s", "c": "h", "C": "H",
          "e": "i", "E": "I", "L": "i", "M": "B", "q": "q", "Q": "Q"}


# --------------------------------------------------------------------------- DataFlash

class DFWriter:
    """A minimal DataFlash writer: FMT records and records packed as ArduPilot does."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.packers: dict[int, struct.Struct] = {}
        self.fmt(0x80, "FMT", "BBnNZ", ["Type", "Length", "Name", "Format", "Columns"])

    def fmt(self, type_id: int, name: str, fmt: str, columns: list[str],
            length: int | None = None) -> None:
        packer = struct.Struct("<" + "".join(STRUCT.get(c, "") for c in fmt))
        n = 3 + packer.size if length is None else length
        self.buf += HDR + bytes([0x80]) + struct.pack(
            "<BB4s16s64s", type_id, n, name.encode(), fmt.encode(), ",".join(columns).encode())
        self.packers[type_id] = packer

    def rec(self, type_id: int, *values: object) -> None:
        flat: list[object] = []
        for v in values:
            flat.extend(v if isinstance(v, list) else [v])
        self.buf += HDR + bytes([type_id]) + self.packers[type_id].pack(*flat)

    def bytes(self) -> bytes:
        return bytes(self.buf)


# --------------------------------------------------------------------------- ULog

ULOG_TYPES = {"int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H",
              "int32_t": "i", "uint32_t": "I", "int64_t": "q", "uint64_t": "Q",
              "float": "f", "double": "d", "bool": "?", "char": "c"}


class ULogWriter:
    """The ULog file format (docs.px4.io, "ULog File Format"), enough for these tests:
    the 16-byte header (magic, version 1, start time µs), the flag bits message ('B'),
    formats ('F'), info ('I'), add-logged ('A') and data ('D')."""

    MAGIC = b"ULog\x01\x12\x35"

    def __init__(self, start_us: int = 1_000_000) -> None:
        self.buf = bytearray(self.MAGIC + bytes([1]) + struct.pack("<Q", start_us))
        self.message(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
        self.packers: dict[str, struct.Struct] = {}
        self.topics: dict[int, str] = {}

    def message(self, kind: bytes, payload: bytes) -> None:
        self.buf += struct.pack("<HB", len(payload), kind[0]) + payload

    def info(self, key: str, value: str) -> None:
        k = f"char[{len(value)}] {key}".encode()
        self.message(b"I", bytes([len(k)]) + k + value.encode())

    def format(self, name: str, fields: list[tuple[str, str]]) -> None:
        """``fields``: (type, name), the type as in PX4's msg files ("float[3]"). Like
        PX4's logger, data messages leave out the trailing ``_padding`` fields."""
        self.message(b"F", (name + ":" + "".join(f"{t} {n};" for t, n in fields)).encode())
        while fields and fields[-1][1].startswith("_padding"):
            fields = fields[:-1]
        codes = ""
        for t, _ in fields:
            base, _, count = t.partition("[")
            codes += (count[:-1] if count else "") + ULOG_TYPES[base]
        self.packers[name] = struct.Struct("<" + codes)

    def add_logged(self, name: str, multi_id: int = 0) -> int:
        msg_id = len(self.topics)
        self.topics[msg_id] = name
        self.message(b"A", struct.pack("<BH", multi_id, msg_id) + name.encode())
        return msg_id

    def data(self, msg_id: int, *values: object) -> None:
        flat: list[object] = []
        for v in values:
            flat.extend(v if isinstance(v, list | tuple) else [v])
        packer = self.packers[self.topics[msg_id]]
        count = len(struct.unpack(packer.format, bytes(packer.size)))
        self.message(b"D", struct.pack("<H", msg_id) + packer.pack(*flat[:count]))

    def bytes(self) -> bytes:
        return bytes(self.buf)


# --------------------------------------------------------------------------- a flight

def climb(t: float, t0: float = 10.0, duration: float = 8.0, height: float = 6.0
          ) -> tuple[float, float]:
    """(height m, vertical acceleration m/s²) of a smooth climb by ``height`` from ``t0``
    (half a cosine: the acceleration is continuous), level before and after."""
    if t <= t0:
        return 0.0, 0.0
    if t >= t0 + duration:
        return height, 0.0
    w = math.pi / duration
    x = w * (t - t0)
    return 0.5 * height * (1.0 - math.cos(x)), 0.5 * height * w * w * math.cos(x)


GROUND_AMSL_M = 120.0  # where the written flights take off


def ardupilot_dataflash(seconds: float = 30.0, *, imu_hz: float = 100.0,
                        baro_hz: float = 20.0, ekf: str = "XKF1",
                        baro: str = "BARO", time_shift_us: tuple[float, int] = (math.inf, 0),
                        bad_imu_times: dict[int, int] | None = None,
                        params: dict[str, float] | None = None,
                        second_ekf: str | None = None) -> bytes:
    """An ArduCopter-like DataFlash log of :func:`climb`: IMU (instance column ``I``), BARO
    (or, ``baro="CTUN"``, only CTUN.BarAlt without time, as ArduCopter 3.1), ATT, EV
    (armed at 5 s), the EKF's height (``ekf``: XKF1 / NKF1 / EKF1) and GPS.

    ``time_shift_us``: (from this time on, add this many µs to the IMU's TimeUS only);
    ``bad_imu_times``: {IMU record index: TimeUS written instead}; ``params``: PARM
    records; ``second_ekf``: another EKF's message too (NKF1 / EKF1), 3 m off."""
    w = DFWriter()
    w.fmt(129, "PARM", "QNf", ["TimeUS", "Name", "Value"])
    for name, value in (params or {}).items():
        w.rec(129, 0, name.encode(), value)
    w.fmt(130, "IMU", "QBffffff", ["TimeUS", "I", "GyrX", "GyrY", "GyrZ",
                                   "AccX", "AccY", "AccZ"])
    if baro == "BARO":
        w.fmt(131, "BARO", "QBfff", ["TimeUS", "I", "Alt", "Press", "Temp"])
    else:  # ArduCopter 3.1's CTUN: no time, the barometer's altitude in cm ('e')
        w.fmt(131, "CTUN", "hcefhhhhh", ["ThrIn", "SonAlt", "BarAlt", "WPAlt", "NavThr",
                                         "AngBst", "CRate", "ThrOut", "DCRate"])
    w.fmt(132, "ATT", "QccccCC", ["TimeUS", "DesRoll", "Roll", "DesPitch", "Pitch",
                                  "DesYaw", "Yaw"])
    w.fmt(133, "EV", "QB", ["TimeUS", "Id"])
    if ekf == "XKF1":
        w.fmt(134, "XKF1", "QBffff", ["TimeUS", "C", "VN", "VD", "PN", "PD"])
    else:
        w.fmt(134, ekf, "Qffff", ["TimeUS", "VN", "VD", "PN", "PD"])
    w.fmt(135, "GPS", "QBBfff", ["TimeUS", "I", "Status", "Alt", "VAcc", "Spd"])
    if second_ekf:
        w.fmt(136, second_ekf, "Qffff", ["TimeUS", "VN", "VD", "PN", "PD"])
    n = round(seconds * imu_hz)
    baro_every = max(1, round(imu_hz / baro_hz))
    bad = bad_imu_times or {}
    for i in range(n):
        t = i / imu_hz
        us = round(t * 1e6)
        h, a = climb(t)
        imu_us = bad.get(i, us + (time_shift_us[1] if t >= time_shift_us[0] else 0))
        w.rec(130, imu_us, 0, 0.001, -0.002, 0.0005, 0.02, -0.01, -(G + a))
        w.rec(130, us, 1, 0.0, 0.0, 0.0, 0.0, 0.0, -G)  # a second IMU: not the primary
        if i % baro_every == 0:
            p = isa_pressure(GROUND_AMSL_M + h)
            if baro == "BARO":
                w.rec(131, us + 300, 0, h, p, 25.0)
            else:
                w.rec(131, 0, 0, round(h * 100.0), 0.0, 0, 0, 0, 0, 0)
            w.rec(132, us + 500, 0, 0, 0, 0, 0, 0)
            vd = -a  # not the true speed: the comparison reads only PD
            if ekf == "XKF1":
                w.rec(134, us + 700, 0, 0.0, vd, 0.0, -h)
                w.rec(134, us + 700, 1, 0.0, vd, 0.0, -h - 5.0)  # another core
            else:
                w.rec(134, us + 700, 0.0, vd, 0.0, -h)
            if second_ekf:
                w.rec(136, us + 800, 0.0, vd, 0.0, -h - 3.0)
        if i % round(imu_hz / 5) == 0:
            w.rec(135, us + 900, 0, 3 if t > 2.0 else 1, GROUND_AMSL_M + h, 1.5, 0.0)
        if i == round(5.0 * imu_hz):
            w.rec(133, us, 10)  # armed
    return w.bytes()


def px4_ulog(seconds: float = 30.0, *, imu_hz: float = 200.0, baro_hz: float = 20.0
             ) -> bytes:
    """A PX4-like ULog of :func:`climb` (sensor_combined, vehicle_air_data,
    vehicle_attitude, vehicle_status, vehicle_local_position with EKF2's height,
    vehicle_gps_position), timestamps µs since boot from 2 s."""
    w = ULogWriter()
    w.info("sys_name", "PX4")
    w.format("sensor_combined", [
        ("uint64_t", "timestamp"), ("float[3]", "gyro_rad"), ("uint32_t", "gyro_integral_dt"),
        ("int32_t", "accelerometer_timestamp_relative"), ("float[3]", "accelerometer_m_s2"),
        ("uint32_t", "accelerometer_integral_dt"), ("uint8_t", "accelerometer_clipping"),
        ("uint8_t[3]", "_padding0")])
    w.format("vehicle_air_data", [
        ("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"),
        ("uint32_t", "baro_device_id"), ("float", "baro_alt_meter"),
        ("float", "baro_temp_celcius"), ("float", "baro_pressure_pa"), ("float", "rho")])
    w.format("vehicle_attitude", [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"),
                                  ("float[4]", "q"), ("uint8_t", "quat_reset_counter"),
                                  ("uint8_t[7]", "_padding0")])
    w.format("vehicle_status", [("uint64_t", "timestamp"), ("uint8_t", "arming_state"),
                                ("uint8_t[7]", "_padding0")])
    w.format("vehicle_local_position", [
        ("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("float", "z"),
        ("float", "vz"), ("float", "ref_alt"), ("bool", "z_valid"), ("bool", "v_z_valid"),
        ("uint8_t[2]", "_padding0")])
    w.format("vehicle_gps_position", [("uint64_t", "timestamp"), ("int32_t", "alt"),
                                      ("float", "epv"), ("uint8_t", "fix_type"),
                                      ("uint8_t[7]", "_padding0")])
    ids = {name: w.add_logged(name) for name in (
        "sensor_combined", "vehicle_air_data", "vehicle_attitude", "vehicle_status",
        "vehicle_local_position", "vehicle_gps_position")}
    t0 = 2_000_000
    n = round(seconds * imu_hz)
    step = round(1e6 / imu_hz)
    baro_every = max(1, round(imu_hz / baro_hz))
    for i in range(n):
        us = t0 + i * step
        t = i / imu_hz
        h, a = climb(t)
        w.data(ids["sensor_combined"], us, [0.001, -0.002, 0.0005], step, 0,
               [0.02, -0.01, -(G + a)], step, 0)
        if i % 4 == 0:
            w.data(ids["vehicle_attitude"], us + 50, us, [1.0, 0.0, 0.0, 0.0], 0)
        if i % baro_every == 0:
            p = isa_pressure(GROUND_AMSL_M + h)
            w.data(ids["vehicle_air_data"], us + 200, us, 3, GROUND_AMSL_M + h, 25.0, p, 1.2)
            w.data(ids["vehicle_local_position"], us + 300, us, -h, 0.0, GROUND_AMSL_M,
                   True, True)
        if i % round(imu_hz / 5) == 0:
            w.data(ids["vehicle_gps_position"], us + 400, round((GROUND_AMSL_M + h) * 1000),
                   1.2, 3 if t > 2.0 else 2)
        if i % round(imu_hz) == 0:
            w.data(ids["vehicle_status"], us, 2 if t >= 5.0 else 1)
    return w.bytes()


# --------------------------------------------------------------------------- tlog damage

def tlog_records(data: bytes) -> Iterator[tuple[int, int, int, int]]:
    """(record offset, message id, sysid, payload offset) of every record of a clean tlog."""
    pos, n = 0, len(data)
    while pos + 18 < n:
        m = pos + 8
        if data[m] == 0xFD:
            plen, sysid = data[m + 1], data[m + 5]
            msgid = data[m + 7] | (data[m + 8] << 8) | (data[m + 9] << 16)
            sig = 13 if data[m + 2] & 1 else 0
            yield pos, msgid, sysid, m + 10
            pos = m + 10 + plen + 2 + sig
        elif data[m] == 0xFE:
            plen, sysid, msgid = data[m + 1], data[m + 3], data[m + 5]
            yield pos, msgid, sysid, m + 6
            pos = m + 6 + plen + 2
        else:
            raise ValueError(f"not a clean tlog at {pos}")


def flip_receive_time_bit(data: bytes, msg: str, sysid: int, nth: int, bit: int) -> bytes:
    """The tlog with one bit of the ``nth`` ``msg`` record of ``sysid``'s receive time
    flipped (the 8-byte big-endian µs stamp carries no checksum)."""
    out = bytearray(data)
    mid = spec_for(msg).msgid
    hits = [r[0] for r in tlog_records(data) if r[1] == mid and r[2] == sysid]
    off = hits[nth]
    (tus,) = struct.unpack_from(">Q", out, off)
    struct.pack_into(">Q", out, off, tus ^ (1 << bit))
    return bytes(out)


def shift_pressure(data: bytes, sysid: int, delta_hpa: float, from_fraction: float = 0.5
                   ) -> bytes:
    """The tlog with ``sysid``'s SCALED_PRESSURE.press_abs changed by ``delta_hpa`` from
    ``from_fraction`` of its records on (a lasting barometer step), CRCs made good again."""
    out = bytearray(data)
    spec = spec_for("SCALED_PRESSURE")
    extra = bytes([spec.crc_extra])
    recs = [r for r in tlog_records(data) if r[1] == spec.msgid and r[2] == sysid]
    for off, _, _, pay in recs[int(len(recs) * from_fraction):]:
        m = off + 8
        plen = out[m + 1]
        head = 10 if out[m] == 0xFD else 6
        if plen < 8:
            continue
        (p,) = struct.unpack_from("<f", out, pay + 4)  # wire order: time_boot_ms, press_abs
        struct.pack_into("<f", out, pay + 4, p + delta_hpa)
        body_end = m + head + plen
        crc = crc_mcrf4xx(extra, crc_mcrf4xx(bytes(out[m + 1:body_end])))
        struct.pack_into("<H", out, body_end, crc)
    return bytes(out)


def write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path
