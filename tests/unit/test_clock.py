"""Vehicle clock ↔ receive clock: Timeline (reboots, jumps) and ClockMap (offset, skew)."""

from __future__ import annotations

import itertools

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
