"""``heightfuse replay x.ulg``: PX4 ULogs through the same pipeline, CSV contract and plots;
``compare`` with EKF2's height and GNSS altitude beside ours. A ULog written here covers
it without the shared PX4 samples, which are replayed when present."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from conftest import SHARED
from logwriters import G, climb, px4_ulog, write

from companion.apps.cli import main
from companion.apps.compare import compare_ulog
from companion.apps.replay import replay_file
from companion.io.logs import ULOG, detect_kind
from companion.output.track import CSV_COLUMNS

pytest.importorskip("pyulog")

ULOGS = sorted((SHARED / "real_logs" / "ulog").glob("*.ulg")) if (
    SHARED / "real_logs" / "ulog").is_dir() else []


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write(tmp_path_factory.mktemp("ulog") / "flight.ulg", px4_ulog(30.0))


def test_detected_by_its_bytes(flight: Path, tmp_path: Path) -> None:
    renamed = tmp_path / "flight.bin"  # the name says DataFlash, the bytes ULog
    renamed.write_bytes(flight.read_bytes())
    assert detect_kind(renamed) == ULOG


def test_replay_follows_the_flight(flight: Path, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "u.csv"
    assert main(["-q", "replay", str(flight), "--out", str(out), "--no-progress"]) == 0
    report = capsys.readouterr().out
    assert "(ulog)" in report and "sensor_combined" in report and "vehicle_air_data" in report
    with out.open() as fh:
        assert tuple(next(csv.reader(fh))) == CSV_COLUMNS
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert np.isfinite(data).all() and (np.diff(data[:, 0]) > 0).all()
    assert (data[:, 10] == 0).all()  # nothing held
    t, h = data[:, 0], data[:, 1]
    truth = np.array([climb(x - 2.0)[0] for x in t])
    m = t > t[0] + 2.0
    err = (h[m] - h[m][:50].mean()) - (truth[m] - truth[m][:50].mean())
    assert float(np.sqrt(np.mean(err ** 2))) < 0.3
    assert abs(len(data) - 30 * 200) < 50  # one row per IMU sample


def test_lines_and_compare(flight: Path) -> None:
    res = replay_file(flight, None, keep_track=True)
    assert set(res.lines) == {"ekf", "gnss"}
    assert len(res.lines["ekf"][0]) > 500 and len(res.lines["gnss"][0]) > 100
    row = compare_ulog(flight)
    assert row["ours_vs_ekf"] < 0.3 and row["max_vs_baro"] < 1.0
    assert row["ours_vs_gps"] <= 1.1 * row["ekf_vs_gps"] + 0.2


def test_plot_shows_ekf2_and_gnss(flight: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    png = tmp_path / "u.png"
    res = replay_file(flight, tmp_path / "u.csv", plot=png)
    assert res.plot == str(png) and png.stat().st_size > 10_000


def test_ulog_without_a_barometer_names_what_is_missing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from logwriters import ULogWriter

    w = ULogWriter()
    w.format("sensor_combined", [("uint64_t", "timestamp"), ("float[3]", "gyro_rad"),
                                 ("float[3]", "accelerometer_m_s2")])
    i = w.add_logged("sensor_combined")
    for k in range(200):
        w.data(i, 1_000_000 + 5000 * k, [0.0, 0.0, 0.0], [0.0, 0.0, -G])
    p = write(tmp_path / "nobaro.ulg", w.bytes())
    code = main(["-q", "replay", str(p), "--out", str(tmp_path / "o.csv"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "no baro" in err[0] and "vehicle_air_data" in err[0] and "sensor_baro" in err[0]


@pytest.mark.parametrize("path", ULOGS, ids=[p.name for p in ULOGS])
def test_shared_ulogs_replay(path: Path, tmp_path: Path) -> None:
    out = tmp_path / "u.csv"
    assert main(["-q", "replay", str(path), "--out", str(out), "--no-progress"]) == 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert np.isfinite(data).all() and (np.diff(data[:, 0]) > 0).all()
    row = compare_ulog(path)
    assert row["max_vs_baro"] < 3.0 and row["max_vs_ekf"] < 3.0


GPS_FALLS = pytest.mark.xfail(
    reason="6.5 s of flight whose GNSS altitude falls 4 m while the barometer stays level: "
           "EKF2 follows the GNSS, ours the barometer (within 0.6 m of it)", strict=True)


@pytest.mark.parametrize("path", [pytest.param(p, marks=GPS_FALLS)
                                  if p.name == "sample_log_small.ulg" else p for p in ULOGS],
                         ids=[p.name for p in ULOGS])
def test_shared_ulogs_as_close_to_gps_as_ekf2(path: Path) -> None:
    row = compare_ulog(path)
    assert row["ours_vs_gps"] <= 1.1 * row["ekf_vs_gps"] + 0.2, row
