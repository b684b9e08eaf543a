"""The fast tlog reader decodes exactly what pymavlink decodes, and survives damage."""

from __future__ import annotations

import math
import os
import random
import struct
from pathlib import Path

import pytest
from conftest import fixture_tlogs, shared_sitl_tlogs
from pymavlink import mavutil
from pymavlink.generator import mavcrc

from companion.io import frames, tlog
from companion.mavlink import message
from companion.pipeline import Pipeline
from companion.simulated.synthetic import mavlink_encoder, write_synthetic_tlog

TYPES = Pipeline.wanted_types() | {"SIM_STATE", "HIL_STATE_QUATERNION", "SYS_STATUS"}


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def pymavlink_messages(path: Path, types: set[str]) -> list:
    conn = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while True:
            m = conn.recv_match()
            if m is None:
                break
            if m.get_type() in types:
                out.append(m)
    finally:
        conn.close()
    return out


def assert_same_as_pymavlink(path: Path, types: set[str] = TYPES) -> int:
    """Field by field, header and receive time included; returns the number compared."""
    ours = list(tlog.TlogReader(path, types))
    theirs = pymavlink_messages(path, types)
    assert len(ours) == len(theirs)
    for a, b in zip(theirs, ours, strict=True):
        assert a.get_type() == b.get_type()
        assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (
            b.get_srcSystem(), b.get_srcComponent(), b.get_seq())
        assert a._timestamp == b._timestamp
        for f in a.get_fieldnames():
            assert _same(getattr(a, f), getattr(b, f)), (a.get_type(), f)
    return len(ours)


# ------------------------------------------------------------------ the checksum

def test_crc_matches_pymavlink_and_reference() -> None:
    rng = random.Random(1)
    for n in (0, 1, 2, 7, 63, 280):
        data = bytes(rng.randrange(256) for _ in range(n))
        ref = mavcrc.x25crc_slow(data).crc
        assert tlog.crc_mcrf4xx(data) == ref
        assert tlog.crc_mcrf4xx_slow(data) == ref


def test_crc_fallback_without_fastcrc() -> None:
    """The binascii.crc_hqx identity used when fastcrc is absent."""
    import binascii

    rng = random.Random(2)
    for n in (1, 5, 40, 255):
        data = bytes(rng.randrange(256) for _ in range(n))
        via_hqx = frames._rev16(binascii.crc_hqx(data.translate(frames._REV8), 0xFFFF))
        assert via_hqx == tlog.crc_mcrf4xx_slow(data)


# ------------------------------------------------------------------ synthetic logs

@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("tlogs")


@pytest.fixture(scope="module")
def flight() -> object:
    from fusion.sim.scenarios import multicopter_flight

    return multicopter_flight(3, duration_s=60.0)


@pytest.mark.parametrize("kw", [
    {"imu": ("HIGHRES_IMU",), "attitude": "ATTITUDE"},
    {"imu": ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU"),
     "attitude": "ATTITUDE_QUATERNION",
     "baro": ("SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3")},
    {"mavlink_version": 1, "imu": ("SCALED_IMU", "RAW_IMU")},
    {"signing_key": b"k" * 32},
    {"faults": ("nan",)},
], ids=["px4-set", "ardupilot-set", "mavlink1", "signed", "nan-fields"])
def test_equal_to_pymavlink_on_synthetic(synth_dir: Path, flight: object, kw: dict) -> None:
    path = synth_dir / f"s{abs(hash(str(kw)))}.tlog"
    write_synthetic_tlog(path, dataset=flight, crop_s=4.0, seed=3, **kw)
    n = assert_same_as_pymavlink(path)
    assert n > 1000
    st = tlog.TlogReader(path, ())
    list(st)
    assert st.stats.crc_errors == 0 and st.stats.bad_bytes == 0
    if kw.get("signing_key"):
        assert st.stats.signed_frames == st.stats.frames
    if kw.get("mavlink_version") == 1:
        assert st.stats.v1_frames == st.stats.frames and st.stats.v2_frames == 0


def _frame(msg_name: str, version: int = 2, **fields: object) -> bytes:
    mav, dialect = mavlink_encoder(version, 7, 1)
    return message(msg_name, module=dialect, **fields).pack(mav)


def _record(frame: bytes, t_us: int = 1_797_000_000_000_000) -> bytes:
    return struct.pack(">Q", t_us) + frame


def test_v2_truncated_zero_payload_is_padded(tmp_path: Path) -> None:
    full = tlog.spec_for("HIGHRES_IMU").size
    frame = _frame("HIGHRES_IMU", time_usec=123456, xacc=1.5)  # all later fields zero
    assert frame[1] < full  # MAVLink 2 dropped the trailing zeros
    path = tmp_path / "trunc.tlog"
    path.write_bytes(_record(frame) + _record(_frame("HEARTBEAT", type=2, autopilot=3)))
    recs = list(tlog.TlogReader(path))
    assert recs[0].time_usec == 123456 and recs[0].xacc == 1.5 and recs[0].id == 0
    assert recs[1].get_type() == "HEARTBEAT" and recs[1].autopilot == 3
    assert_same_as_pymavlink(path)


def test_record_looks_like_a_pymavlink_message() -> None:
    frame = _frame("SCALED_PRESSURE", time_boot_ms=42, press_abs=1013.25, temperature=2150)
    (r,) = list(tlog.TlogReader(_record(frame, 1_500_000_000_250_000)))
    assert r.get_type() == "SCALED_PRESSURE" and r.get_srcSystem() == 7
    assert r.get_srcComponent() == 1 and r._timestamp == pytest.approx(1_500_000_000.25)
    assert r.to_dict()["temperature"] == 2150 and "press_abs" in repr(r)
    q = _frame("ATTITUDE_QUATERNION", time_boot_ms=5, q1=1.0, repr_offset_q=[0.0, 1.0, 0, 0])
    (a,) = list(tlog.TlogReader(_record(q)))
    assert a.repr_offset_q == [0.0, 1.0, 0.0, 0.0] and a.q1 == 1.0


# ------------------------------------------------------------------ damage

def _clean_records(n: int = 50) -> list[bytes]:
    out = []
    for i in range(n):
        f = _frame("SCALED_PRESSURE", time_boot_ms=10 * i, press_abs=1000.0 + i,
                   temperature=2000)
        out.append(_record(f, 1_797_000_000_000_000 + 10_000 * i))
    return out


def test_resync_after_garbage_and_bad_crc() -> None:
    recs = _clean_records()
    damaged = bytearray()
    for i, r in enumerate(recs):
        if i == 10:
            damaged += b"\xfd\x05garbage\xfe\x00\x01"  # garbage with fake magic bytes
        if i == 20:
            r = bytearray(r)
            r[8 + 12] ^= 0xFF  # a payload byte flipped: CRC fails
            r = bytes(r)
        damaged += r
    reader = tlog.TlogReader(bytes(damaged), {"SCALED_PRESSURE"})
    got = [m.time_boot_ms for m in reader]
    assert got == [10 * i for i in range(50) if i != 20]
    assert reader.stats.crc_errors >= 1
    assert reader.stats.bad_bytes > 0 and reader.stats.resyncs >= 2


def test_truncated_last_record_is_counted() -> None:
    recs = _clean_records(5)
    data = b"".join(recs)[:-7]
    reader = tlog.TlogReader(data, {"SCALED_PRESSURE"})
    assert len(list(reader)) == 4
    assert reader.stats.truncated_tail == len(recs[-1]) - 7
    reader = tlog.TlogReader(b"".join(recs) + b"\x00\x01\x02", {"SCALED_PRESSURE"})
    assert len(list(reader)) == 5 and reader.stats.truncated_tail == 3


def test_random_corruption_never_invents_messages() -> None:
    """Random byte damage: every record decoded is one that was written."""
    recs = _clean_records(300)
    clean = {(i * 10) for i in range(300)}
    rng = random.Random(5)
    data = bytearray(b"".join(recs))
    for _ in range(60):
        data[rng.randrange(len(data))] = rng.randrange(256)
    reader = tlog.TlogReader(bytes(data), {"SCALED_PRESSURE"})
    got = [m.time_boot_ms for m in reader]
    assert set(got) <= clean
    assert len(got) >= 300 - 70  # at most about one record lost per damaged byte
    assert reader.stats.crc_errors + reader.stats.resyncs > 0


def test_unknown_message_id_skipped_in_alignment() -> None:
    # a frame with an id the dialect does not know (msgid 0xABCDE), valid framing
    body = bytes([4, 0, 0, 1, 7, 1, 0xDE, 0xBC, 0x0A]) + b"\x01\x02\x03\x04"
    frame = b"\xfd" + body + struct.pack("<H", tlog.crc_mcrf4xx(body))
    recs = _clean_records(3)
    data = recs[0] + _record(frame) + recs[1] + recs[2]
    reader = tlog.TlogReader(data, {"SCALED_PRESSURE"})
    assert len(list(reader)) == 3
    assert reader.stats.unknown_ids == 1 and reader.stats.bad_bytes == 0


def test_looks_like_tlog(tmp_path: Path) -> None:
    good = tmp_path / "a.tlog"
    good.write_bytes(b"".join(_clean_records(3)))
    text = tmp_path / "b.tlog"
    text.write_text("hello, this is not a log\n" * 100)
    rnd = tmp_path / "c.tlog"
    rnd.write_bytes(os.urandom(5000))
    assert tlog.looks_like_tlog(good)
    assert not tlog.looks_like_tlog(text)
    assert not tlog.looks_like_tlog(rnd)


# ------------------------------------------------------------------ shared recordings

@pytest.mark.parametrize("path", shared_sitl_tlogs() or [None],
                         ids=lambda p: p.name if p else "none")
@pytest.mark.slow
def test_equal_to_pymavlink_on_shared_logs(path: Path | None, tmp_path: Path) -> None:
    """The first MB of every shared log (cut mid-record: a truncated tail as well)."""
    if path is None:
        pytest.skip("shared SITL logs absent")
    head = tmp_path / path.name
    with path.open("rb") as fh:
        head.write_bytes(fh.read(300_000))
    n = assert_same_as_pymavlink(head)
    assert n > 1000


@pytest.mark.slow
def test_equal_to_pymavlink_on_a_whole_shared_log() -> None:
    logs = [p for p in shared_sitl_tlogs() if p.name == "flight1_baseline.tlog"]
    if not logs:
        pytest.skip("shared PX4 log absent")
    assert assert_same_as_pymavlink(logs[0]) > 30000


def test_set_plan_switches_to_header_only_records_mid_stream() -> None:
    recs = _clean_records(10)
    reader = tlog.TlogReader(b"".join(recs), {"SCALED_PRESSURE"})
    out = []
    for i, m in enumerate(reader):
        out.append(m)
        if i == 3:
            reader.set_plan(full=(), header_only={"SCALED_PRESSURE"})
    assert len(out) == 10
    assert out[3].time_boot_ms == 30 and not getattr(out[3], "_HEADER_ONLY", False)
    hdr = out[4]
    assert hdr._HEADER_ONLY and hdr.get_type() == "SCALED_PRESSURE"
    assert hdr.get_srcSystem() == 7 and hdr.get_srcComponent() == 1
    assert hdr._timestamp == pytest.approx(1_797_000_000.04)
    with pytest.raises(AttributeError):
        _ = hdr.time_boot_ms
    reader = tlog.TlogReader(b"".join(recs), {"SCALED_PRESSURE"})
    reader.set_plan(full=(), header_only=())
    assert list(reader) == [] and reader.stats.frames == 10


@pytest.mark.parametrize("path", fixture_tlogs() or [None],
                         ids=lambda p: p.name if p else "none")
@pytest.mark.slow
def test_equal_to_pymavlink_on_fixtures(path: Path | None) -> None:
    """Every recorded fixture, whole (each is under 3 MB)."""
    if path is None:
        pytest.skip("sitl_fixtures not recorded yet")
    probe = tlog.TlogReader(path, ())
    list(probe)
    if probe.stats.crc_errors == 0 and probe.stats.bad_bytes == 0:
        assert assert_same_as_pymavlink(path) > 0
        return
    # a damaged log: pymavlink loses sync differently; everything it decodes we decode
    # identically, and we lose nothing it keeps
    ours = {(m.get_type(), m.get_srcSystem(), m.get_seq(), m._timestamp): m
            for m in tlog.TlogReader(path, TYPES)}
    theirs = pymavlink_messages(path, TYPES)
    assert len(ours) >= len(theirs) > 0
    for a in theirs:
        b = ours[(a.get_type(), a.get_srcSystem(), a.get_seq(), a._timestamp)]
        for f in a.get_fieldnames():
            assert _same(getattr(a, f), getattr(b, f)), (a.get_type(), f)


# ------------------------------------------------------------------ windows

def _whole_and_windowed(data: bytes, window: int) -> tuple[tuple, tuple]:
    """(records, counters) of one pass over ``data`` (the reference) and of the
    window-at-a-time pass over the same bytes."""
    wanted = {frames.spec_for(n).msgid: frames.spec_for(n) for n in ("SCALED_PRESSURE",)}
    headers = {frames.spec_for("HEARTBEAT").msgid: frames.header_record_class("HEARTBEAT")}
    extras = frames.crc_extra_bytes()
    out = []
    for run in (lambda st: frames.iter_frames(data, st, wanted, headers, extras),
                lambda st: frames.iter_windows(data, st, wanted, headers, extras,
                                               window=window)):
        st = frames.ReadStats()
        recs = [(type(r).__name__, tuple(r)) for r in run(st)]
        out.append((recs, st.as_dict()))
    return out[0], out[1]


@pytest.mark.parametrize("seed", range(6))
def test_windows_agree_with_one_pass_on_damaged_bytes(seed: int) -> None:
    """Random damage, garbage runs longer than a window and a truncated tail: the windowed
    pass yields the same records and counts the same as one pass over the whole."""
    rng = random.Random(seed)
    hb = _record(_frame("HEARTBEAT", type=2, autopilot=3, base_mode=0, custom_mode=0,
                        system_status=4))
    data = bytearray()
    for i, r in enumerate(_clean_records(400)):
        data += r
        if i % 7 == 0:
            data += hb
        if i in (50, 200):  # no magic byte for longer than a window and its overlap
            data += bytes(rng.choice((0, 1, 0x41)) for _ in range(9000))
    for _ in range(40):
        data[rng.randrange(len(data))] = rng.randrange(256)
    data = bytes(data[: len(data) - rng.randrange(40)])
    for window in (700, 1500, 5000, 1 << 20):
        whole, windowed = _whole_and_windowed(data, window)
        assert windowed == whole, window


def test_windows_agree_with_one_pass_on_a_fixture() -> None:
    paths = fixture_tlogs()
    if not paths:
        pytest.skip("sitl_fixtures not recorded yet")
    data = paths[0].read_bytes()
    whole, windowed = _whole_and_windowed(data, 4096)
    assert whole[0] and windowed == whole
    mapped = list(tlog.TlogReader(paths[0], TYPES))  # a path is mapped: windows
    assert [tuple(m) for m in mapped] == [tuple(m) for m in
                                          tlog.TlogReader(data, TYPES)]
