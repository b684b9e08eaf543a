"""Replay reports that stay readable on real logs: stream rates over the spans where a
stream is present (its gaps listed), the autopilot's EKF line from whichever EKF the log
has, CTUN's barometer for logs without BARO, the plot's σ band clipped to the data's range,
and errors that name what is missing."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import FIXTURES, need
from logwriters import DFWriter, ardupilot_dataflash, climb, write

from companion.apps.cli import main
from companion.apps.replay import replay_file
from companion.output import plots
from companion.pipeline.select import StreamInfo


def _arrive(s: StreamInfo, t: float) -> None:
    """The bookkeeping Pipeline._stream does per arrival (gaps over 1 s)."""
    if s.count == 0:
        s.first_recv = t
    s.count += 1
    if t - s.last_recv > 1.0:
        s.silence(t, t - s.last_recv)
    s.last_recv = t


def test_rate_over_the_spans_present() -> None:
    """A 25 Hz stream with a 200 s silence: 25 Hz where present (not 2.6 Hz averaged
    over the span), the silence listed as its gap."""
    s = StreamInfo()
    times = [i / 25.0 for i in range(500)] + [220.0 + i / 25.0 for i in range(500)]
    for t in times:
        _arrive(s, t)
    assert s.rate_hz() == pytest.approx(25.0, rel=1e-6)
    assert s.gaps == 1 and s.largest_gaps[0] == pytest.approx((19.96, 200.04))


def test_slow_and_irregular_streams_have_no_false_gaps() -> None:
    s = StreamInfo()
    rng = np.random.default_rng(3)
    t = 0.0
    for _ in range(200):  # a heartbeat at about 1 Hz, jittery
        _arrive(s, t)
        t += float(rng.uniform(0.6, 1.6))
    assert s.gaps == 0 and 0.8 < s.rate_hz() < 1.1


def test_report_lists_gaps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = need(FIXTURES / "faults.tlog")
    assert main(["-q", "replay", str(log), "--out", str(tmp_path / "o.csv"),
                 "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "rate where present, gaps" in out
    assert "gaps of HIGHRES_IMU 1/1: 3.0 s at +34.0 s" in out


@pytest.mark.parametrize(("ekf", "second", "params", "chosen"), [
    ("XKF1", None, {}, "XKF1"), ("NKF1", None, {}, "NKF1"), ("EKF1", None, {}, "EKF1"),
    ("XKF1", "NKF1", {"AHRS_EKF_TYPE": 2.0}, "NKF1"),
    ("XKF1", "NKF1", {"AHRS_EKF_TYPE": 3.0}, "XKF1"),
    ("XKF1", "NKF1", {}, "XKF1")])
def test_the_autopilots_ekf_line(tmp_path: Path, ekf: str, second: str | None,
                                 params: dict[str, float], chosen: str) -> None:
    log = write(tmp_path / "e.bin", ardupilot_dataflash(20.0, ekf=ekf, second_ekf=second,
                                                         params=params))
    res = replay_file(log, None, keep_track=True)
    t, h = (np.asarray(x) for x in res.lines["ekf"])
    truth = np.array([climb(x)[0] for x in t])
    offset = 3.0 if chosen != ekf else 0.0  # the second EKF is written 3 m higher
    assert np.allclose(h, truth + offset, atol=0.01)  # timed 0.7 ms after the IMU
    streams = {x["type"] for x in res.summary["streams"]}
    assert chosen in streams


def test_ctun_barometer_of_old_logs(tmp_path: Path) -> None:
    """ArduCopter 3.1: no BARO, the barometer's altitude only in CTUN (untimed)."""
    log = write(tmp_path / "c.bin", ardupilot_dataflash(30.0, baro="CTUN", ekf="EKF1"))
    out = tmp_path / "c.csv"
    res = replay_file(log, out)
    assert res.summary["baro"] == "CTUN" and res.read_stats["untimed"] > 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    t, h = data[:, 0], data[:, 1]
    truth = np.array([climb(x)[0] for x in t])
    assert float(np.sqrt(np.mean((h - truth) ** 2))) < 0.3


def test_dataflash_errors_name_what_is_missing(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    w = DFWriter()
    w.fmt(130, "IMU", "Qffffff", ["TimeUS", "GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ"])
    for i in range(100):
        w.rec(130, i * 10_000, 0.0, 0.0, 0.0, 0.0, 0.0, -9.8)
    log = write(tmp_path / "nobaro.bin", w.bytes())
    assert main(["-q", "replay", str(log), "--out", str(tmp_path / "o.csv"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "BARO" in err[0] and "CTUN" in err[0] and "has IMU" in err[0]


def test_tlog_errors_name_what_is_missing(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """A tlog whose vehicle sends no barometer: the error names what replay looked for."""
    from logwriters import tlog_records

    from companion.io.tlog import spec_for

    src = need(FIXTURES / "px4_noref.tlog").read_bytes()[:300_000]
    drop = {spec_for(n).msgid for n in ("SCALED_PRESSURE", "SCALED_PRESSURE2",
                                        "SCALED_PRESSURE3")}
    recs = list(tlog_records(src))
    kept = b"".join(src[off:(recs[i + 1][0] if i + 1 < len(recs) else len(src))]
                    for i, (off, mid, _, _) in enumerate(recs) if mid not in drop)
    log = write(tmp_path / "nobaro.tlog", kept)
    assert main(["-q", "replay", str(log), "--out", str(tmp_path / "o.csv"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "SCALED_PRESSURE" in err[0] and "HIGHRES_IMU" in err[0]


# --------------------------------------------------------------------------- the plot

def test_data_range_and_clipped_spans() -> None:
    t = np.arange(100.0)
    h = np.sin(t / 10.0)
    lo, hi = plots.data_range([h, np.array([math.nan, 2.0])])
    assert lo < -1.0 < 2.0 < hi < 2.5
    std = np.where((t > 40) & (t < 50), 5600.0, 0.1)
    spans = plots.clipped_spans(t, (h - std < lo) | (h + std > hi))
    assert spans == [(41.0, 49.0)]
    many = plots.clipped_spans(t, (t.astype(int) % 2) == 0, max_spans=10)
    assert len(many) <= 10 and many[0][0] == 0.0


def test_plot_with_a_sigma_of_kilometres(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    log = write(tmp_path / "f.bin", ardupilot_dataflash(20.0))
    res = replay_file(log, None, keep_track=True)
    cols = dict(res.cols or {})
    std = np.array(cols["height_std_m"])
    std[500:800] = 5600.0  # what a gap did to the first release's plot
    cols["height_std_m"] = std
    png = plots.plot_replay(cols, tmp_path / "p.png", lines=res.lines)
    assert png.stat().st_size > 10_000


# --------------------------------------------------------------------------- progress

def test_progress_bar_ends_with_the_figures(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    log = write(tmp_path / "f.bin", ardupilot_dataflash(20.0))
    out = str(tmp_path / "o.csv")
    assert main(["-q", "replay", str(log), "--out", out, "--progress"]) == 0
    err = capsys.readouterr().err
    last = err.replace("\r", "\n").strip().splitlines()[-1]
    assert "100%" in last and "rows" in last and "s of flight in" in last, last
    assert main(["-q", "replay", str(log), "--out", out, "--no-progress"]) == 0
    assert capsys.readouterr().err == ""
    assert main(["-q", "replay", str(log), "--out", out]) == 0  # stderr no terminal
    assert capsys.readouterr().err == ""


def test_progress_over_a_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    for i in range(3):
        write(logs / f"f{i}.bin", ardupilot_dataflash(8.0 + i))
    write(logs / "broken.bin", b"\xa3\x95" + bytes(100))
    code = main(["-q", "replay", str(logs), "--out", str(tmp_path / "out"), "--progress",
                 "--jobs", "1"])
    cap = capsys.readouterr()
    assert code == 2  # one log failed
    last = cap.err.replace("\r", "\n").strip().splitlines()[-1]
    assert "4/4" in last and "3 ok, 1 failed" in last, last
    assert "3/4 logs ok" in cap.out and "× real time" in cap.out
