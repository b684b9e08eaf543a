"""Vehicle clock ↔ receive clock: Timeline (reboots, jumps) and ClockMap (offset, skew)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from companion.pipeline.clock import ClockMap, Timeline


def _feed(tl: Timeline, tv: np.ndarray, tr: np.ndarray | None) -> list[float | None]:
    return [tl.map(float(v), None if tr is None else float(r))
            for v, r in zip(tv, tr if tr is not None else tv, strict=True)]


def test_timeline_passes_normal_time_through() -> None:
    tv = np.arange(0.0, 10.0, 0.005) + 3.0
    out = _feed(Timeline(), tv, tv + 1000.0)
    assert out == pytest.approx(list(tv))


def test_timeline_small_backsteps_pass_to_the_estimator() -> None:
    tl = Timeline()
    assert tl.map(10.0, 100.0) == 10.0
    assert tl.map(10.0, 100.005) == 10.0  # duplicate
    assert tl.map(9.9, 100.01) == 9.9  # 0.1 s back: the estimator's business
    assert tl.stats.epochs == 0


def test_timeline_reboot_starts_a_new_continuous_epoch() -> None:
    tl = Timeline(confirm=5)
    before = np.arange(0.0, 50.0, 0.01)
    out = _feed(tl, before, before + 500.0)
    after = np.arange(1.5, 20.0, 0.01)  # the boot clock restarts; 4 s of receive time lost
    out2 = _feed(tl, after, after - 1.5 + 50.0 + 4.0 + 500.0)
    assert tl.stats.epochs == 1
    assert out2[:4] == [None] * 4  # held until confirmed
    cont = [x for x in out + out2 if x is not None]
    assert all(b > a for a, b in itertools.pairwise(cont))
    # continuous time goes on by the receive-time gap
    assert out2[4] == pytest.approx(50.0 - 0.01 + 4.0 + 0.01 + 0.04, abs=0.02)


def test_timeline_isolated_outliers_are_dropped() -> None:
    tl = Timeline(confirm=5)
    tv = np.arange(0.0, 10.0, 0.01)
    out = []
    for i, v in enumerate(tv):
        vv = v
        if i == 300:
            vv = v + 1000.0  # one timestamp far in the future
        if i == 600:
            vv = v - 100.0  # one far in the past
        out.append(tl.map(float(vv), float(v) + 77.0))
    assert out[300] is None and out[600] is None
    assert tl.stats.epochs == 0 and tl.stats.dropped == 2
    good = [x for x in out if x is not None]
    assert len(good) == len(tv) - 2 and max(good) < 10.0


def test_timeline_without_receive_clock() -> None:
    tl = Timeline()
    before = _feed(tl, np.arange(0, 30, 0.02), None)
    after = _feed(tl, np.arange(1.0, 5.0, 0.02), None)
    assert tl.stats.epochs == 1
    vals = [x for x in before + after if x is not None]
    assert all(b > a for a, b in itertools.pairwise(vals))
    assert tl.map(float("nan"), None) is None


def _latency(rng: np.random.Generator, n: int) -> np.ndarray:
    """Positive, mostly small, sometimes large (bursts)."""
    lat = 0.002 + rng.exponential(0.004, n)
    spikes = rng.random(n) < 0.02
    lat[spikes] += rng.uniform(0.05, 0.4, spikes.sum())
    return lat


def test_clockmap_constant_offset_from_the_lower_envelope() -> None:
    rng = np.random.default_rng(0)
    tv = np.arange(0.0, 60.0, 0.005)
    tr = tv + 1.7e9 + _latency(rng, tv.size)
    cm = ClockMap()
    errs = []
    for v, r in zip(tv, tr, strict=True):
        cm.update(v, r)
        if v > 5.0:
            # a message sent at vehicle time v arriving with the minimum latency
            errs.append(cm.to_vehicle(v + 1.7e9 + 0.002) - v)
    errs = np.abs(np.array(errs))
    assert np.percentile(errs, 99) < 0.004
    assert abs(cm.skew) < 1e-3


def test_clockmap_tracks_a_slow_simulator() -> None:
    """SIH at 0.95× real time: the offset grows by ~5 % of the elapsed time."""
    rng = np.random.default_rng(1)
    tv = np.arange(0.0, 120.0, 0.005)
    tr = 1.7e9 + tv / 0.95 + _latency(rng, tv.size)
    cm = ClockMap()
    errs = []
    for v, r in zip(tv, tr, strict=True):
        cm.update(v, r)
        if v > 10.0:
            errs.append(cm.to_vehicle(1.7e9 + v / 0.95 + 0.002) - v)
    errs = np.abs(np.array(errs))
    assert cm.skew == pytest.approx(1 / 0.95 - 1, rel=0.02)
    assert np.percentile(errs, 99) < 0.01
    # a constant offset would be off by ~5 s after 100 s
    assert cm.to_receive(100.0) == pytest.approx(1.7e9 + 100 / 0.95 + 0.002, abs=0.01)


@pytest.mark.parametrize("speed", [3.0, 10.0, 40.0])
def test_clockmap_tracks_a_simulation_run_faster_than_real_time(speed: float) -> None:
    """SITL at --speedup N (PX4_SIM_SPEED_FACTOR): the receive clock runs at 1/N of the
    vehicle's. The map believes it (up to 50×), so a receive time is placed on the vehicle
    clock where it belongs."""
    rng = np.random.default_rng(2)
    tv = np.arange(0.0, 60.0, 0.005)
    tr = 1.7e9 + tv / speed + _latency(rng, tv.size) / speed
    cm = ClockMap()
    for v, r in zip(tv, tr, strict=True):
        cm.update(v, r)
    assert 1.0 + cm.skew == pytest.approx(1.0 / speed, rel=0.02)
    assert cm.to_vehicle(1.7e9 + 50.0 / speed) == pytest.approx(50.0, abs=0.05)


def test_clockmap_does_not_believe_a_rate_no_clock_runs_at() -> None:
    """A tlog written as fast as it could be: every receive time within microseconds. No
    relation of two clocks: the skew stays 0 (and the samples fall off the vehicle clock,
    counted, rather than being placed by a wild rate)."""
    cm = ClockMap()
    for v in np.arange(0.0, 30.0, 0.005):
        cm.update(float(v), 1.7e9 + float(v) * 1e-6)
    assert cm.skew == 0.0


def test_clockmap_resets_on_a_lasting_step_and_ignores_outliers() -> None:
    cm = ClockMap()
    tv = np.arange(0.0, 20.0, 0.005)
    for v in tv:
        cm.update(float(v), float(v) + 100.0 + 0.003)
    cm.update(20.0, 20.0 + 100.0 + 5.0)  # one message delayed by 5 s
    assert cm.stats.outliers == 1 and cm.stats.resets == 0
    assert cm.to_vehicle(120.003) == pytest.approx(20.0, abs=0.005)
    # the link's offset changes for good (a re-routed link): re-learned within a second
    for v in np.arange(20.0, 25.0, 0.005):
        cm.update(float(v), float(v) + 103.0)
    assert cm.stats.resets == 1
    assert cm.to_vehicle(124.0 + 103.0) == pytest.approx(124.0, abs=0.005)
    assert ClockMap().to_vehicle(5.0) is None


def test_timeline_ignores_a_receive_clock_step() -> None:
    """The logging host's clock steps (NTP) while the vehicle clock runs on: no epoch."""
    tl = Timeline()
    tv = np.arange(0.0, 20.0, 0.01)
    tr = tv + 1000.0
    tr[1000:] += 30.0  # the host clock jumps forward ...
    tr[1500:] -= 60.0  # ... and back
    out = _feed(tl, tv, tr)
    assert out == pytest.approx(list(tv)) and tl.stats.epochs == 0


# ---------------------------------------------------------------- a log without receive clock

def _log(tl: Timeline, rows: list[tuple[str, float]]) -> list[tuple[str, float | None]]:
    """Feed a log's rows (stream, boot time) in file order: "imu" drives, others follow."""
    out = []
    for name, t in rows:
        v = tl.map(t, None, drive=True) if name == "imu" else tl.follow_log(name, t)
        out.append((name, v))
    return out


def _interleaved(t0: float, t1: float, imu_shift: float = 0.0, baro_shift: float = 0.0,
                 from_t: float = math.inf) -> list[tuple[str, float]]:
    """IMU at 50 Hz and a barometer at 10 Hz; from ``from_t`` on their boot times shifted."""
    rows = []
    for i, t in enumerate(np.arange(t0, t1, 0.02)):
        t = float(t)
        rows.append(("imu", t + (imu_shift if t >= from_t else 0.0)))
        if i % 5 == 2:
            rows.append(("baro", t + 0.005 + (baro_shift if t >= from_t else 0.0)))
    return rows


def test_log_clock_jump_of_one_stream_is_a_new_epoch_not_a_gap() -> None:
    """The IMU's boot time jumps 1e6 s ahead while the barometer's goes on: the IMU starts
    a new epoch continuing by its own period (no 11-day gap to dead-reckon across), the
    barometer keeps its place beside it."""
    tl = Timeline()
    out = _log(tl, _interleaved(10.0, 30.0, imu_shift=1e6, from_t=20.0))
    assert tl.stats.epochs == 1 and tl.stats.pauses == 0
    imu = [v for n, v in out if n == "imu" and v is not None]
    assert all(b > a for a, b in itertools.pairwise(imu)) and max(imu) < 31.0
    baro = [(i, v) for i, (n, v) in enumerate(out) if n == "baro"]
    assert all(v is not None for _, v in baro)  # none dropped
    # each barometer sample sits within one IMU period or two of its IMU neighbours
    for i, v in baro:
        prev = next(x for n, x in reversed(out[:i]) if n == "imu" and x is not None)
        assert abs(v - prev) < 0.1


def test_log_pause_of_every_stream_is_kept_as_a_gap() -> None:
    """Logging paused for 60 s (every stream jumps): a gap of 60 s, no new epoch."""
    tl = Timeline()
    rows = _interleaved(10.0, 20.0) + _interleaved(80.0, 90.0)
    out = _log(tl, rows)
    assert tl.stats.epochs == 0 and tl.stats.pauses == 1
    vals = [v for _, v in out if v is not None]
    assert max(vals) == pytest.approx(90.0, abs=0.05)
    dropped = sum(v is None for _, v in out)
    assert 0 < dropped <= 5  # the IMU samples held until the barometer spoke


def test_log_isolated_huge_times_are_dropped() -> None:
    """A few records with absurd times (uint32 overflow) between normal ones."""
    tl = Timeline()
    rows = _interleaved(10.0, 20.0)
    for k in (40, 41, 300):
        rows[k] = ("imu", 4294967.295)
    out = _log(tl, rows)
    assert tl.stats.epochs == 0
    assert [out[k][1] for k in (40, 41, 300)] == [None, None, None]
    vals = [v for _, v in out if v is not None]
    assert max(vals) < 20.1


def test_log_jump_without_any_other_stream_is_a_pause() -> None:
    tl = Timeline()
    out = [tl.map(float(t), None) for t in np.arange(0.0, 5.0, 0.01)]
    out += [tl.map(float(t), None) for t in np.arange(100.0, 105.0, 0.01)]
    assert tl.stats.pauses == 1 and tl.stats.epochs == 0
    assert max(v for v in out if v is not None) == pytest.approx(105.0, abs=0.02)
