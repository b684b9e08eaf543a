"""The DataFlash reader: pymavlink's values, the plain reference's records, and damage
(garbage, zero-filled tails, truncation, duplicate columns, FMT redefinitions, unknown
types, non-regular files) skipped and counted, never raised past DataFlashError."""

from __future__ import annotations

import array
import math
import os
import random
import struct
import threading
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from logwriters import HDR, STRUCT, DFWriter
from pymavlink import DFReader

from companion.io.dataflash_parser import (
    WINDOW,
    DataFlashError,
    DataFlashLog,
    boot_time_s,
    column_names,
    reference_records,
)

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared"
SHARED_LOGS = [SHARED / "real_logs" / "arducopter-log171.bin",
               SHARED / "repro" / "R1_df_dup_fmt_columns_AttributeError.bin",
               SHARED / "repro" / "R2_df_imu_time_huge_math_domain_error.bin",
               SHARED / "repro" / "R8_df_imu_time_fwd_1e9ms_71km_height.bin"]

IMU_COLS = ["TimeUS", "GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ", "ErrG", "ErrA", "Temp"]
ALL_FMT = ("bBhHiIqQdgnaC", "cEeLMNZf")  # a FMT's format holds 16 characters at most
ALL_COLS = (["Vb", "VB", "Vh", "VH", "Vi", "VI", "Vq", "VQ", "Vd", "Vg", "Vn", "Va", "VC"],
            ["Vc", "VE", "Ve", "VL", "VM", "VN", "VZ", "Vf"])


def sample_log(seconds: float = 1.0) -> tuple[bytes, dict[str, list[tuple]]]:
    """A small log using every format character, and the values written (raw)."""
    w = DFWriter()
    w.fmt(1, "IMU", "QffffffIIf", IMU_COLS)
    w.fmt(2, "BARO", "QffcfI", ["TimeUS", "Alt", "Press", "Temp", "CRt", "SMS"])
    w.fmt(3, "GPS", "QBIHBcLLeEefB", ["TimeUS", "Status", "GMS", "GWk", "NSats", "HDop",
                                       "Lat", "Lng", "Alt", "Spd", "GCrs", "VZ", "U"])
    w.fmt(4, "MSG", "QZ", ["TimeUS", "Message"])
    w.fmt(5, "PARM", "QNf", ["TimeUS", "Name", "Value"])
    w.fmt(6, "MODE", "QMBB", ["TimeUS", "Mode", "ModeNum", "Rsn"])
    w.fmt(7, "ALL1", ALL_FMT[0], ALL_COLS[0])
    w.fmt(11, "ALL2", ALL_FMT[1], ALL_COLS[1])
    w.fmt(8, "UNIT", "QbZ", ["TimeUS", "Id", "Label"])
    w.fmt(9, "MULT", "Qbd", ["TimeUS", "Id", "Mult"])
    w.fmt(10, "FMTU", "QBNN", ["TimeUS", "FmtType", "UnitIds", "MultIds"])
    written: dict[str, list[tuple]] = {k: [] for k in ("IMU", "BARO", "GPS", "MSG", "PARM",
                                                       "MODE", "ALL1", "ALL2")}
    for uid, label in ((ord("s"), "s"), (ord("E"), "rad/s"), (ord("o"), "m/s/s"),
                       (ord("O"), "degC"), (ord("-"), "")):
        w.rec(8, 10**6, uid, label.encode())
    for mid, mult in ((ord("F"), 1e-6), (ord("-"), 0.0), (ord("0"), 1.0)):
        w.rec(9, 10**6, mid, mult)
    w.rec(10, 10**6, 1, b"sEEEooo--O", b"F000000--0")
    w.rec(5, 10**6, b"GND_TEMP", 21.5)
    w.rec(4, 10**6, "Höhe test ünicode".encode())
    w.rec(6, 10**6, 3, 3, 1)
    rng = random.Random(7)
    for i in range(round(seconds * 100)):
        t = 2_000_000 + i * 10_000
        imu = (t, 0.01 * i, -0.002, 0.003, 0.1, -0.2, -9.8 + 0.01 * rng.random(), 0, 0, 31.5)
        w.rec(1, *imu)
        written["IMU"].append(imu)
        if i % 10 == 0:
            baro = (t, 0.1 * i, 101325.0 - i, 2150 + i, 0.01, t // 1000)
            w.rec(2, *baro)
            written["BARO"].append(baro)
        if i % 20 == 0:
            gps = (t, 3, 123456, 2200, 12, 87, -353632610, 1491652300, 58400 + i, 23,
                   35999, 0.1, 1)
            w.rec(3, *gps)
            written["GPS"].append(gps)
        if i % 25 == 0:
            vals1 = (-5, 250, -30000, 60000, -2_000_000_000, 4_000_000_000, -(2**62),
                     2**63 + 5, math.pi, 0.5, b"abc", [j - 16 for j in range(32)], 65535)
            vals2 = (-32768, 4_000_000_000, -2_000_000_000, -1_234_567_890, 5, b"N16",
                     b"Z64", 1.25)
            w.rec(7, *vals1)
            w.rec(11, *vals2)
            written["ALL1"].append(vals1)
            written["ALL2"].append(vals2)
    w.rec(6, 3_000_000, 5, 5, 2)
    return w.bytes(), written


@pytest.fixture
def log_file(tmp_path: Path) -> Path:
    data, _ = sample_log()
    p = tmp_path / "sample.bin"
    p.write_bytes(data)
    return p


def _write(tmp_path: Path, data: bytes, name: str = "x.bin") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


# --------------------------------------------------------------------------- comparing

def _same(a: object, b: object) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))  # type: ignore[arg-type]
    if isinstance(a, list | tuple | array.array) or isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def assert_same_as_pymavlink(path: Path) -> int:
    """Every message type pymavlink decodes, field by field; returns the types compared.
    Where a FMT repeats a column name pymavlink's attribute is the last such field."""
    reader = DFReader.DFReader_binary(str(path), zero_time_base=False)
    theirs: dict[str, list] = {}
    while True:
        m = reader.recv_msg()
        if m is None:
            break
        theirs.setdefault(m.get_type(), []).append(m)
    with DataFlashLog(path) as log:
        for name, msgs in theirs.items():
            cols = log.columns(name)
            assert cols["_offset"].size == len(msgs), name
            logged = msgs[0].fmt.columns
            ours = log.formats(name)[-1].columns
            for c in logged:
                idx = max(i for i, x in enumerate(logged) if x == c)
                values = cols[ours[idx]].tolist()
                for k, m in enumerate(msgs):
                    assert _same(getattr(m, c), values[k]), (name, c, k)
    return len(theirs)


def assert_same_as_reference(path: Path, window: int | None = None) -> DataFlashLog | None:
    """The fast reader's records and counts equal the byte-by-byte reference's."""
    data = path.read_bytes()
    ref, ref_stats = reference_records(data)
    kw = {} if window is None else {"window": window}
    try:
        log = DataFlashLog(path, **kw)
    except DataFlashError:
        assert all(r[1] == "FMT" for r in ref)
        return None
    with log:
        ours = [(r.get_offset(), r.get_type(), tuple(r[:-1])) for r in log.messages()]
        assert len(ours) == len(ref)
        for a, b in zip(ours, ref, strict=True):
            assert a[:2] == b[:2]
            assert _same(a[2], b[2]), (a, b)
        assert log.stats == ref_stats
        for name, n in log.types().items():
            assert log.columns(name)["_offset"].size == n
    return log


# --------------------------------------------------------------------------- values

def test_values_as_written(log_file: Path) -> None:
    _, written = sample_log()
    with DataFlashLog(log_file) as log:
        assert log.stats.records == sum(log.types().values())
        assert log.stats.bad_bytes == 0 and log.stats.truncated == 0
        imu = log.columns("IMU")
        assert list(imu)[1:] == IMU_COLS
        w = np.array(written["IMU"])
        assert np.array_equal(imu["TimeUS"], w[:, 0].astype(np.uint64))
        for j, c in enumerate(IMU_COLS[1:7], start=1):
            assert np.array_equal(imu[c], w[:, j].astype(np.float32))
        assert imu["AccZ"].dtype == np.float32
        assert np.all(np.diff(imu["_offset"]) > 0)
        baro = log.columns("BARO")
        assert baro["Temp"].tolist() == [r[3] / 100.0 for r in written["BARO"]]
        gps = log.columns("GPS")
        g = written["GPS"][0]
        assert gps["Lat"][0] == g[6] / 1e7 and gps["Lng"][0] == g[7] / 1e7
        assert gps["HDop"][0] == 0.87 and gps["Alt"][0] == g[8] / 100.0
        assert gps["GCrs"][0] == 359.99 and gps["Status"].dtype == np.uint8
        a = {**log.columns("ALL1"), **log.columns("ALL2")}
        v = written["ALL1"][0]
        row = {c: a[c][0] for c in ALL_COLS[0] + ALL_COLS[1]}
        assert [int(row[c]) for c in ("Vb", "VB", "Vh", "VH", "Vi", "VI", "Vq", "VQ")] == list(
            v[:8])
        assert row["Vd"] == math.pi and row["Vg"] == 0.5 and row["Vn"] == "abc"
        assert a["Va"].shape == (a["Va"].shape[0], 32) and a["Va"][0].tolist() == v[11]
        assert row["VC"] == 655.35 and row["Vc"] == -327.68
        assert row["VE"] == 40_000_000.0 and row["Ve"] == -20_000_000.0
        assert row["VL"] == -123.456789 and row["VM"] == 5
        assert row["VN"] == "N16" and row["VZ"] == "Z64" and row["Vf"] == 1.25
        assert log.columns("MSG")["Message"][0] == "Höhe test ünicode"
        assert log.columns("PARM")["Name"][0] == "GND_TEMP"
        assert log.columns("MODE")["Mode"].tolist() == [3, 5]
        t = boot_time_s(imu)
        assert t[0] == 2.0 and t.dtype == np.float64


def test_units_from_fmtu(log_file: Path) -> None:
    with DataFlashLog(log_file) as log:
        u = log.units("IMU")
    assert u["TimeUS"] == ("s", 1e-6)
    assert u["GyrX"] == ("rad/s", 1.0) and u["AccZ"] == ("m/s/s", 1.0)
    assert u["Temp"] == ("degC", 1.0)


def test_messages_in_file_order(log_file: Path) -> None:
    with DataFlashLog(log_file) as log:
        recs = list(log.messages(["IMU", "BARO", "MODE"]))
        offsets = [r.get_offset() for r in recs]
        assert offsets == sorted(offsets)
        assert {r.get_type() for r in recs} == {"IMU", "BARO", "MODE"}
        assert len(recs) == sum(log.types()[k] for k in ("IMU", "BARO", "MODE"))
        first_imu = next(r for r in recs if r.get_type() == "IMU")
        assert first_imu.TimeUS == 2_000_000 and first_imu.AccX == np.float32(0.1)
        assert first_imu.to_dict()["mavpackettype"] == "IMU"
        assert first_imu.get_fieldnames() == tuple(IMU_COLS)


def test_same_as_pymavlink_on_written_log(log_file: Path) -> None:
    assert assert_same_as_pymavlink(log_file) >= 10


@pytest.mark.parametrize("path", SHARED_LOGS, ids=lambda p: p.name)
def test_same_as_pymavlink_on_shared_logs(path: Path) -> None:
    if not path.exists():
        pytest.skip("shared logs absent")
    assert assert_same_as_pymavlink(path) >= 20


@pytest.mark.parametrize("window", [16, 97, 4096, None])
def test_same_as_reference_any_window(log_file: Path, window: int | None) -> None:
    assert assert_same_as_reference(log_file, window) is not None


@pytest.mark.parametrize("window", [64, 1000, None])
def test_blocks_are_columns_a_window_at_a_time(log_file: Path, window: int | None) -> None:
    kw = {} if window is None else {"window": window}
    wanted = {"IMU": ["TimeUS", "AccZ"], "BARO": None, "MODE": ["Mode"]}
    with DataFlashLog(log_file, **kw) as log:
        pieces: dict[str, list[dict[str, np.ndarray]]] = {k: [] for k in wanted}
        last = -1
        for block in log.blocks(wanted):
            first = min(int(c["_offset"][0]) for c in block.values())
            assert first > last  # blocks come in file order
            last = max(int(c["_offset"][-1]) for c in block.values())
            for name, cols in block.items():
                pieces[name].append(cols)
        for name, fields in wanted.items():
            whole = log.columns(name, fields)
            for c, a in whole.items():
                assert np.array_equal(np.concatenate([p[c] for p in pieces[name]]), a)
        if window == 64:
            assert len(pieces["IMU"]) > 10


def test_types_filter_keeps_counts(log_file: Path) -> None:
    with DataFlashLog(log_file) as full, DataFlashLog(log_file, types=["IMU"]) as part:
        assert part.types() == full.types()
        assert np.array_equal(part.columns("IMU")["AccZ"], full.columns("IMU")["AccZ"])
        with pytest.raises(DataFlashError, match="not indexed"):
            part.columns("BARO")
        assert part.units("IMU") == full.units("IMU")  # FMTU and friends always kept
        sub = full.columns("IMU", ["TimeUS", "AccZ"])
        assert list(sub) == ["_offset", "TimeUS", "AccZ"]
        with pytest.raises(DataFlashError, match="no column"):
            full.columns("IMU", ["Nope"])
        with pytest.raises(DataFlashError, match="no message type"):
            full.columns("NOPE")


# --------------------------------------------------------------------------- damage

def test_duplicate_and_unusable_column_names(tmp_path: Path) -> None:
    w = DFWriter()
    w.fmt(1, "IMU", "QfffI", ["TimeUS", "AccX", "AccX", "", "get_type"])
    w.fmt(2, "SHRT", "QBB", ["TimeUS"])
    w.rec(1, 5, 1.0, 2.0, 3.0, 4)
    w.rec(2, 6, 7, 8)
    with DataFlashLog(_write(tmp_path, w.bytes())) as log:
        assert log.formats("IMU")[0].columns == ("TimeUS", "AccX", "AccX_2", "col3", "col4")
        c = log.columns("IMU")
        assert (c["AccX"][0], c["AccX_2"][0], c["col3"][0], c["col4"][0]) == (1.0, 2.0, 3.0, 4)
        assert log.columns("SHRT")["col2"].tolist() == [8]
        assert log.stats.duplicate_columns == 1 and log.stats.renamed_columns == 4
        assert any("AccX_2" in n for n in log.stats.notes)
    assert column_names(["A", "A", "A_2"], 3)[0] == ("A", "A_1", "A_2")
    assert column_names(["A", "B", "C"], 2) == (("A", "B"), 0, 1)


def test_shared_duplicate_columns_repro() -> None:
    path = SHARED / "repro" / "R1_df_dup_fmt_columns_AttributeError.bin"
    if not path.exists():
        pytest.skip("shared repro absent")
    with DataFlashLog(path) as log:
        assert log.stats.duplicate_columns == 2
        imu = log.columns("IMU")
        assert {"TimeUS", "TimeUS_1", "TimeUS_2"} <= set(imu)
        assert imu["TimeUS"].dtype == np.uint32  # the first field keeps the name


def test_zero_filled_tail_is_skipped_fast_and_quietly(tmp_path: Path, log_file: Path,
                                                      capfd: pytest.CaptureFixture[str]
                                                      ) -> None:
    tail = 64 << 20
    p = tmp_path / "tail.bin"
    with p.open("wb") as f:
        f.write(log_file.read_bytes())
        f.truncate(log_file.stat().st_size + tail)  # zeros, as a preallocated SD card
    tracemalloc.start()
    try:
        with DataFlashLog(p) as log, DataFlashLog(log_file) as clean:
            assert log.stats.bad_bytes == tail and log.stats.trailing_bytes == tail
            assert log.types() == clean.types()
            for name in clean.types():
                a, b = log.columns(name), clean.columns(name)
                assert all(np.array_equal(a[k], b[k]) for k in b if a[k].dtype != object)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 3 * WINDOW  # the scan window's temporaries; nothing per skipped byte
    out, err = capfd.readouterr()
    assert out == "" and err == ""


@pytest.mark.slow
def test_shared_log_with_64_mib_of_zeros(tmp_path: Path) -> None:
    src = SHARED_LOGS[0]
    if not src.exists():
        pytest.skip("shared logs absent")
    p = tmp_path / "z.bin"
    with p.open("wb") as f:
        f.write(src.read_bytes())
        f.truncate(src.stat().st_size + (64 << 20))
    with DataFlashLog(p) as log, DataFlashLog(src) as clean:
        assert log.stats.trailing_bytes == 64 << 20
        assert np.array_equal(log.columns("IMU")["AccZ"], clean.columns("IMU")["AccZ"])


def test_garbage_between_records_is_resynchronised(tmp_path: Path) -> None:
    data, written = sample_log()
    cut = data.index(HDR + b"\x01", 3000)
    garbage = bytes(random.Random(1).randrange(256) for _ in range(777)).replace(HDR, b"xx")
    damaged = data[:cut] + garbage + b"\xa3\x95\xee" + data[cut:]  # and an unknown type
    with DataFlashLog(_write(tmp_path, damaged)) as log:
        assert log.stats.bad_bytes == 780 and log.stats.resyncs == 1
        assert log.stats.unknown == 1
        assert log.types()["IMU"] == len(written["IMU"])
    assert assert_same_as_reference(_write(tmp_path, damaged, "y.bin"), 64) is not None


def test_truncated_last_record(tmp_path: Path) -> None:
    data, written = sample_log()
    cut = data.rindex(HDR + b"\x01") + 20
    with DataFlashLog(_write(tmp_path, data[:cut])) as log:
        assert log.stats.truncated == 1 and log.stats.truncated_bytes == 20
        assert log.types()["IMU"] == len(written["IMU"]) - 1


def test_fmt_redefinition_is_a_new_version(tmp_path: Path) -> None:
    w = DFWriter()
    w.fmt(1, "BARO", "Qf", ["TimeUS", "Press"])
    w.rec(1, 1, 100000.0)
    w.fmt(1, "BARO", "Qff", ["TimeUS", "Press", "Temp"])  # the same type, now longer
    w.rec(1, 2, 100001.0, 20.0)
    w.fmt(1, "BARO", "Qff", ["TimeUS", "Press", "Temp"])  # repeated: no new version
    w.rec(1, 3, 100002.0, 21.0)
    with DataFlashLog(_write(tmp_path, w.bytes())) as log:
        assert log.stats.redefinitions == 1 and len(log.formats("BARO")) == 2
        c = log.columns("BARO")
        assert c["TimeUS"].tolist() == [1, 2, 3]
        assert c["Press"].tolist() == [100000.0, 100001.0, 100002.0]
        assert "Temp" not in c  # not in every version


def test_signalling_nan_across_versions_is_a_quiet_nan(tmp_path: Path) -> None:
    """A float32 column whose type is redefined as a double: the versions' values meet in
    one float64 column, and a float32 signalling NaN (a bit pattern garbage holds) is
    widened to a NaN without a numpy warning (an error in the test run)."""
    w = DFWriter()
    w.fmt(1, "BARO", "Qf", ["TimeUS", "Press"])
    w.rec(1, 1, 12345.0)
    w.fmt(1, "BARO", "Qd", ["TimeUS", "Press"])
    w.rec(1, 2, 100001.0)
    raw = w.bytes()
    snan = struct.pack("<I", 0x7FA00000)
    assert raw.count(struct.pack("<f", 12345.0)) == 1
    raw = raw.replace(struct.pack("<f", 12345.0), snan)
    with DataFlashLog(_write(tmp_path, raw)) as log:
        press = log.columns("BARO")["Press"]
    assert press.dtype == np.float64
    assert math.isnan(press[0]) and press[1] == 100001.0


def test_unusable_fmt_is_refused_and_its_records_skipped(tmp_path: Path) -> None:
    w = DFWriter()
    w.fmt(1, "GOOD", "Qf", ["TimeUS", "V"])
    w.fmt(2, "BADC", "Qx", ["TimeUS", "V"])  # no such format character
    w.fmt(3, "BADL", "Qf", ["TimeUS", "V"], length=40)  # length disagrees with format
    w.fmt(0x80, "FMT", "BB", ["Type", "Length"], length=89)  # FMT cannot be redefined
    w.packers[2] = w.packers[3] = struct.Struct("<Qf")
    for i in range(3):
        w.rec(1, i, 1.0)
        w.rec(2, i, 2.0)
        w.rec(3, i, 3.0)
    with DataFlashLog(_write(tmp_path, w.bytes())) as log:
        assert log.stats.bad_formats == 3
        assert log.types() == {"FMT": 5, "GOOD": 3}
        assert log.stats.unknown == 6
        assert log.columns("GOOD")["V"].tolist() == [1.0, 1.0, 1.0]


def test_non_regular_files_are_refused_at_once(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.bin"
    os.mkfifo(fifo)
    result: list[BaseException] = []

    def attempt() -> None:
        try:
            DataFlashLog(fifo)
        except BaseException as exc:
            result.append(exc)

    th = threading.Thread(target=attempt, daemon=True)
    th.start()
    th.join(10.0)
    assert not th.is_alive(), "a FIFO made the reader block"
    assert isinstance(result[0], DataFlashError) and "not a regular file" in str(result[0])
    for path, why in ((tmp_path, "not a regular file"), (Path("/dev/null"), "regular"),
                      (tmp_path / "missing.bin", "cannot open")):
        with pytest.raises(DataFlashError, match=why):
            DataFlashLog(path)
    with pytest.raises(DataFlashError, match="empty"):
        DataFlashLog(_write(tmp_path, b""))
    with pytest.raises(DataFlashError, match="no DataFlash records"):
        DataFlashLog(_write(tmp_path, bytes(range(256)) * 10))


# --------------------------------------------------------------------------- properties

FLOAT_SIZE = {"f": ("<f", 4), "d": ("<d", 8), "g": ("<e", 2)}


def _field_offsets(fmt: str) -> list[int]:
    out, k = [], 0
    for c in fmt:
        out.append(k)
        k += struct.calcsize("<" + STRUCT[c])
    return out


def assert_nan_only_from_nan_bytes(log: DataFlashLog, data: bytes) -> None:
    """Every NaN a float column holds is a NaN in the file at that record's field."""
    for name in log.types():
        versions = log.formats(name)
        if len(versions) != 1:
            continue
        info = versions[0]
        cols = log.columns(name)
        offs = _field_offsets(info.format)
        for i, c in enumerate(info.format):
            col = cols[info.columns[i]]
            if c not in FLOAT_SIZE:
                assert col.dtype == object or not np.isnan(col.astype(np.float64)).any()
                continue
            code, _ = FLOAT_SIZE[c]
            for k in np.flatnonzero(np.isnan(col)).tolist():
                at = int(cols["_offset"][k]) + 3 + offs[i]
                assert math.isnan(struct.unpack_from(code, data, at)[0])


MUTATION = st.tuples(st.sampled_from(["set", "insert", "delete", "header", "copy"]),
                     st.floats(0.0, 1.0), st.binary(min_size=1, max_size=40))


def _mutate(data: bytes, ops: list[tuple[str, float, bytes]]) -> bytes:
    b = bytearray(data)
    for op, where, payload in ops:
        i = int(where * len(b)) if b else 0
        if op == "set" and b:
            b[min(i, len(b) - 1)] = payload[0]
        elif op == "insert":
            b[i:i] = payload
        elif op == "delete":
            del b[i:i + payload[0]]
        elif op == "header":
            b[i:i] = HDR + payload[:1]
        elif op == "copy" and b:
            j = int(payload[0] / 256 * len(b))
            b[i:i] = b[j:j + 4 * len(payload)]
    return bytes(b)


# a FMT body defining type 0x21, and its start (the rest then comes from what follows)
FMT_BODY = struct.pack("<BB4s16s64s", 0x21, 3 + 12, b"RND", b"fQ", b"A,B")
FMT_BODY_SEED = FMT_BODY[:40]
SETTINGS = settings(max_examples=120, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


@pytest.mark.timeout(240)
@SETTINGS
@given(data=st.binary(max_size=3000), seeds=st.lists(st.binary(min_size=3, max_size=3),
                                                       max_size=20), define=st.booleans())
def test_arbitrary_bytes_give_records_or_dataflash_error(tmp_path: Path, data: bytes,
                                                          seeds: list[bytes],
                                                          define: bool) -> None:
    # sprinkle header-like triples so that the scan has something to chew on
    b = bytearray(data)
    for s in seeds:
        i = s[0] * len(b) // 256
        kind = s[2] % 3
        b[i:i] = (HDR + b"\x80" + FMT_BODY_SEED if kind == 0 else
                  HDR + b"\x21" if kind == 1 else HDR + s[1:2])
    if define:
        b[0:0] = HDR + b"\x80" + FMT_BODY + HDR + b"\x21" + struct.pack("<fQ", 1.5, 7)
    path = _write(tmp_path, bytes(b), "arb.bin")
    read = assert_same_as_reference(path, window=64) is not None
    event("records read" if read else "DataFlashError")
    if read:
        with DataFlashLog(path) as log:
            assert_nan_only_from_nan_bytes(log, bytes(b))


@pytest.mark.timeout(240)
@SETTINGS
@given(ops=st.lists(MUTATION, min_size=1, max_size=12), window=st.sampled_from([16, 300,
                                                                                 None]))
def test_mutated_logs_read_as_the_reference_does(tmp_path: Path,
                                                 ops: list[tuple[str, float, bytes]],
                                                 window: int | None) -> None:
    data = _mutate(sample_log(0.4)[0], ops)
    path = _write(tmp_path, data, "mut.bin")
    if assert_same_as_reference(path, window) is not None:
        with DataFlashLog(path) as again:
            assert_nan_only_from_nan_bytes(again, data)
