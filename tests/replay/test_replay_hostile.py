"""``heightfuse replay`` on hostile input: the inputs that broke the first release (their
shared reproducers when present, and equivalents made here so the suite covers them without
the shared folder), non-regular files, unwritable outputs. Every case ends in exit 0 with a
track that never shows a step as healthy, or in one line and exit 2 — never a traceback,
never a hang."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import FIXTURES, SHARED, need
from logwriters import ardupilot_dataflash, flip_receive_time_bit, shift_pressure, write

import companion.apps.replay as replay_app
from companion.apps.cli import main
from fusion.samples import Health

REPRO = SHARED / "repro"
REAL = SHARED / "real_logs" / "arducopter-log171.bin"
MAX_HEALTHY_STEP_M = 0.5  # between consecutive rows both flagged healthy
REAL_STRESS_FROM_S = 230.0  # the real flight's ACRO part (see its README)


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["-q", "replay", *args, "--no-progress"])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code: int, err: str) -> None:
    lines = [x for x in err.splitlines() if x.strip()]
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith("heightfuse replay: error:") and "Traceback" not in err


def track(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def healthy_steps(data: np.ndarray) -> np.ndarray:
    """|Δh| between consecutive rows that are both healthy, but for the estimator's
    declared resets (the ``resets`` column changes: ODOMETRY's reset_counter)."""
    health = data[:, 9].astype(np.int64)
    ok = np.array([Health(int(x)).healthy for x in health])
    both = ok[1:] & ok[:-1] & (np.diff(data[:, 11]) == 0)
    return np.abs(np.diff(data[:, 1]))[both]


def check_no_step_sent_as_healthy(data: np.ndarray) -> None:
    steps = healthy_steps(data)
    assert steps.size == 0 or steps.max() <= MAX_HEALTHY_STEP_M, steps.max()


# --------------------------------------------------------------------------- files

def test_fifo_as_log_is_refused_without_waiting(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "x.tlog"
    os.mkfifo(fifo)
    result: list[int] = []
    th = threading.Thread(target=lambda: result.append(
        main(["-q", "replay", str(fifo), "--out", str(tmp_path / "o.csv"), "--no-progress"])),
        daemon=True)
    th.start()
    th.join(30.0)
    if th.is_alive():  # unblock the reader before failing
        with open(fifo, "wb"):
            pass
        pytest.fail("replay waited on a FIFO")
    _, err = capsys.readouterr()
    one_line_error(result[0], err)
    assert "not a regular file" in err


@pytest.mark.parametrize("what", ["missing", "empty", "directory", "foreign"])
def test_unusable_log_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                  what: str) -> None:
    p = tmp_path / "x.bin"
    if what == "empty":
        p.write_bytes(b"")
    elif what == "directory":
        p.mkdir()
        (p / "notes.txt").write_text("no logs")
    elif what == "foreign":
        p.write_bytes(b"GIF89a" + bytes(range(256)) * 40)
    code, _, err = run([str(p), "--out", str(tmp_path / "o.csv")], capsys)
    one_line_error(code, err)


@pytest.mark.parametrize(("option", "target"), [
    ("--out", "/dev/full"), ("--out", "/proc/nope.csv"), ("--plot", "/proc/x.png"),
    ("--out", "{tmp}"), ("--out", "/proc/nope/deeper/x.csv")])
def test_unwritable_outputs_fail_before_the_work(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        option: str, target: str) -> None:
    if not Path("/proc/self").exists() or not Path("/dev/full").exists():
        pytest.skip("needs Linux /proc and /dev/full")
    log = write(tmp_path / "f.bin", ardupilot_dataflash(5.0))

    def no_work(*_a: object, **_k: object) -> None:
        raise AssertionError("the log was read before the outputs were checked")

    monkeypatch.setattr(replay_app, "detect_kind", no_work)
    args = [str(log), "--out", str(tmp_path / "o.csv")]
    target = target.format(tmp=tmp_path)
    if option == "--out":
        args[2] = target
    else:
        args += ["--plot", target]
    code, _, err = run(args, capsys)
    one_line_error(code, err)
    assert target in err


@pytest.mark.parametrize("how", ["same", "spelled", "symlink", "hardlink", "plot",
                                 "plot_is_out"])
def test_an_output_never_overwrites_the_log(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                            how: str) -> None:
    """``replay LOG --out LOG`` wrote the CSV over the log (and ``--plot LOG`` would have
    written a PNG over it): an output that is the input — by another spelling, a symlink
    or a hard link too — or the other output is a one-line error, and the log is intact."""
    log = write(tmp_path / "f.bin", ardupilot_dataflash(5.0))
    before = log.read_bytes()
    other = tmp_path / "o.csv"
    alias = {"same": log, "spelled": tmp_path / "." / ".." / tmp_path.name / "f.bin",
             "symlink": tmp_path / "l.csv", "hardlink": tmp_path / "h.csv"}
    if how == "symlink":
        alias["symlink"].symlink_to(log)
    elif how == "hardlink":
        os.link(log, alias["hardlink"])
    if how == "plot":
        args = [str(log), "--out", str(other), "--plot", str(log)]
    elif how == "plot_is_out":
        args = [str(log), "--out", str(other), "--plot", str(other)]
    else:
        args = [str(log), "--out", str(alias[how])]
    code, _, err = run(args, capsys)
    one_line_error(code, err)
    assert "is the input" in err or "is --out too" in err
    assert log.read_bytes() == before


def test_calibrate_never_overwrites_its_log(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    log = write(tmp_path / "f.bin", ardupilot_dataflash(5.0))
    before = log.read_bytes()
    assert main(["calibrate", str(log), "--out", str(log)]) == 2
    assert "is the input" in capsys.readouterr().err
    assert log.read_bytes() == before


def test_output_written_to_a_pipe_device(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """/dev/null takes the CSV (a device that accepts writes is fine)."""
    log = write(tmp_path / "f.bin", ardupilot_dataflash(8.0))
    code, out, _ = run([str(log), "--out", os.devnull], capsys)
    assert code == 0 and "rows" in out


# --------------------------------------------------------------------------- DataFlash

def test_zero_filled_tail_is_skipped_quietly(tmp_path: Path,
                                             capfd: pytest.CaptureFixture[str]) -> None:
    """An SD card's preallocated zeros after the log: skipped in one search, nothing
    printed per byte, the log replayed."""
    log = write(tmp_path / "z.bin", ardupilot_dataflash(12.0) + bytes(16 << 20))
    out = tmp_path / "z.csv"
    assert main(["-q", "replay", str(log), "--out", str(out), "--no-progress"]) == 0
    cap = capfd.readouterr()
    assert cap.err.count("\n") < 3
    reader = next(x for x in cap.out.splitlines() if x.startswith("reader"))
    assert f"bad bytes {16 << 20}" in reader
    assert len(track(out)) > 1000


@pytest.mark.slow
def test_zero_tail_of_the_real_log(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    log = write(tmp_path / "z.bin", need(REAL).read_bytes() + bytes(63 << 20))
    out = tmp_path / "z.csv"
    assert main(["-q", "replay", str(log), "--out", str(out), "--no-progress"]) == 0
    assert capfd.readouterr().err.count("\n") < 3
    assert track(out)[-1, 0] > 240.0


def test_duplicate_fmt_columns(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """An IMU FMT naming its columns "TimeUS,TimeUS,...": no AccX to read — one line
    naming what is missing, not an AttributeError."""
    data = ardupilot_dataflash(5.0)
    good = b"TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"
    bad = b"TimeUS,TimeUS,TimeUS".ljust(len(good), b"\0")
    assert data.count(good) == 1
    log = write(tmp_path / "dup.bin", data.replace(good, bad))
    code, _, err = run([str(log), "--out", str(tmp_path / "o.csv")], capsys)
    one_line_error(code, err)
    assert "AccX" in err


def test_huge_imu_times_are_dropped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A few IMU records with absurd TimeUS (a uint32 overflow, 2^40 µs): dropped as
    isolated outliers, no math domain error, no jump in the track."""
    bad = {200: 4_294_967_295_000, 201: 1 << 40, 950: 4_294_967_295}
    log = write(tmp_path / "huge.bin", ardupilot_dataflash(15.0, bad_imu_times=bad))
    out = tmp_path / "o.csv"
    code, _, err = run([str(log), "--out", str(out)], capsys)
    assert code == 0, err
    data = track(out)
    assert data[:, 0].max() < 16.0 and np.abs(data[:, 1]).max() < 8.0


def test_imu_time_jump_is_an_epoch_not_dead_reckoned(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The IMU's TimeUS jumps 1e9 ms ahead from the middle on while the other streams go
    on: a new epoch, the barometer still fused, heights stay those of the flight."""
    log = write(tmp_path / "jump.bin",
                ardupilot_dataflash(30.0, time_shift_us=(15.0, 10**12)))
    out = tmp_path / "o.csv"
    code, stdout, err = run([str(log), "--out", str(out)], capsys)
    assert code == 0, err
    assert "clock epochs 1" in stdout
    data = track(out)
    assert np.abs(data[:, 1]).max() < 8.0 and abs(data[-1, 1] - 6.0) < 1.0
    assert data[-1, 0] < 31.0 and (np.diff(data[:, 0]) > 0).all()
    assert data[-1, 3] < 2.0  # σ stays that of a fused barometer
    check_no_step_sent_as_healthy(data)


# --------------------------------------------------------------------------- tlog

def test_bit_flip_in_a_reference_receive_time(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """One bit (2^35 µs ≈ 9.5 h) flipped in one reference record's receive time: the
    record is refused (counted), no step in the track."""
    src = need(FIXTURES / "ardupilot_ref.tlog").read_bytes()
    log = write(tmp_path / "flip.tlog",
                flip_receive_time_bit(src, "SCALED_PRESSURE", 2, 400, 35))
    out = tmp_path / "o.csv"
    code, stdout, err = run([str(log), "--out", str(out)], capsys)
    assert code == 0, err
    assert "reference_bad_time 1" in stdout
    data = track(out)
    check_no_step_sent_as_healthy(data)
    assert np.abs(data[:, 1]).max() < 15.0


def test_lasting_barometer_step_is_never_sent_as_healthy(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = need(FIXTURES / "ardupilot_ref.tlog").read_bytes()
    log = write(tmp_path / "step.tlog", shift_pressure(src, 1, -50.0))
    out = tmp_path / "o.csv"
    code, _, err = run([str(log), "--out", str(out)], capsys)
    assert code == 0, err
    check_no_step_sent_as_healthy(track(out))


# --------------------------------------------------------------------------- the shared ones

def _repro(name: str) -> Path:
    return need(REPRO / name)


def test_repro_dataflash_duplicate_columns(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    log = _repro("R1_df_dup_fmt_columns_AttributeError.bin")
    code, _, err = run([str(log), "--out", str(tmp_path / "o.csv")], capsys)
    one_line_error(code, err)


@pytest.mark.parametrize(("name", "source"), [
    ("R2_df_imu_time_huge_math_domain_error.bin", REAL),
    ("R8_df_imu_time_fwd_1e9ms_71km_height.bin", REAL),
    ("R6b_tlog_one_bitflip_in_receive_timestamp_48m_step.tlog",
     FIXTURES / "ardupilot_ref.tlog")])
def test_repro_replays_without_a_step(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      name: str, source: Path) -> None:
    """Exit 0, heights of the flight, and no step flagged healthy that the damage made:
    none above the bound, or above what the undamaged flight shows (the real flight's own
    largest healthy step is the estimator's, not the damage's; its last part, ACRO with
    rolls through ±180°, a stress case of the estimator's, is left out)."""
    log = _repro(name)
    out, clean = tmp_path / "o.csv", tmp_path / "clean.csv"
    code, _, err = run([str(log), "--out", str(out)], capsys)
    assert code == 0, err
    data = track(out)
    healthy = np.array([Health(int(x)).healthy for x in data[:, 9]])
    assert np.abs(data[:, 1]).max() < 20.0 and data[healthy, 3].max() < 5.0
    code, _, err = run([str(need(source)), "--out", str(clean)], capsys)
    assert code == 0, err
    own = healthy_steps(_before_stress(track(clean)))
    bound = max(MAX_HEALTHY_STEP_M, (own.max() if own.size else 0.0) + 0.05)
    steps = healthy_steps(_before_stress(data))
    assert steps.size == 0 or steps.max() <= bound, (steps.max(), bound)


def _before_stress(data: np.ndarray) -> np.ndarray:
    return data[data[:, 0] < REAL_STRESS_FROM_S]


def test_repro_lasting_barometer_step(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = _repro("R7_tlog_baro_lasting_step_-50hPa_498m_step.tlog")
    out = tmp_path / "o.csv"
    code, _, err = run([str(log), "--out", str(out)], capsys)
    assert code == 0, err
    check_no_step_sent_as_healthy(track(out))
