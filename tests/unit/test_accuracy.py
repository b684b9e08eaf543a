"""Accuracy bounds on short simulated scenarios (the full figures are in BENCHMARKS.md,
from `heightfuse bench accuracy`). Bounds are loose multiples of what the benchmark
measures, so that a regression shows, not a lucky seed."""

from __future__ import annotations

import numpy as np
import pytest

from fusion import evaluation as ev
from fusion.atmosphere import hypsometric_scale
from fusion.sim import SCENARIOS, ErrorSources, multicopter_flight, paper_exp2


def _runs(name: str, seed: int, **kw):
    ds = SCENARIOS[name](seed=seed, **kw)
    cal = ev.static_calibration(ds, seed) if name.startswith("paper") else None
    track, est = ev.run_default(ds, ev.default_config(ds, cal))
    return ds, track, est, cal


@pytest.mark.parametrize(("name", "bound"), [("paper_exp1", 0.05), ("paper_exp2", 0.08)])
def test_paper_experiments_beat_the_paper_and_stay_near_the_oracle(name: str, bound: float) -> None:
    for seed in (0, 1):
        ds, track, est, cal = _runs(name, seed)
        m = ev.metrics(ds, track)
        paper = ev.metrics(ds, ev.run_paper(ds, cal))
        oracle = ev.metrics(ds, ev.run_oracle(ds))
        assert m.rms < bound, f"seed {seed}: RMS {m.rms:.3f}"
        assert m.rms < 0.25 * paper.rms
        assert m.rms < 4.0 * oracle.rms
        assert np.all(np.isfinite(track.height[np.isfinite(track.std)]))
        assert est.stats.zupt_updates > 0


@pytest.mark.slow
def test_staircase_top_floor() -> None:
    tops = []
    for seed in (0, 1, 2):
        ds, track, _, _ = _runs("paper_exp2", seed)
        tops.append(np.mean(ev.plateau_heights(ds, track)[:2]))
    assert abs(np.mean(tops) - 3.42) < 0.05


def test_scale_error_is_learned_on_the_staircase() -> None:
    """At the scenario's 25 °C air both the standard atmosphere at the pressure altitude
    (~14.7 °C) and the paper's 15 °C formula read ~3.5 % short; the scale-error state learns
    it from the IMU over the climb, so both find the staircase's 3.42 m."""
    ds = paper_exp2(seed=0)
    cal = ev.static_calibration(ds, 0)
    k_true = hypsometric_scale(14.7) / hypsometric_scale(ds.meta["air_temperature_c"]) - 1.0
    for formula in ("paper", "hypsometric"):
        cfg = ev.default_config(ds, cal)
        cfg.baro.formula = formula
        track, est = ev.run_default(ds, cfg)
        top = np.mean(ev.plateau_heights(ds, track)[:2])
        assert abs(top - 3.42) < 0.03, formula
        assert est.scale_error == pytest.approx(k_true, abs=0.015), formula
        assert "learned scale error" in est.info()["scale"]


def test_short_flight_bounds_and_honest_sigma() -> None:
    ds = multicopter_flight(seed=0, duration_s=120.0)
    track, est = ev.run_default(ds, ev.default_config(ds))
    m = ev.metrics(ds, track)
    assert m.rms < 0.4
    assert 0.2 < m.nees < 5.0
    assert m.rms < 0.1 * ev.metrics(ds, ev.run_paper(ds)).rms
    assert est.stats.baro_used > 0.9 * len(ds.baro)


def test_flight_without_unobservable_baro_errors_is_near_the_goal() -> None:
    """Thermal drift and prop wash are offsets of the vehicle's barometer that no IMU +
    barometer filter can observe in flight; without them, and with the air temperature
    known (configured: in flight the scale is not learned), a short flight is near the
    0.15 m goal."""
    ds = multicopter_flight(
        seed=1, duration_s=120.0, errors=ErrorSources().without("thermal_drift", "prop_wash")
    )
    cfg = ev.default_config(ds)
    cfg.site.air_temperature_c = ds.meta["air_temperature_c"]
    track, _ = ev.run_default(ds, cfg)
    assert ev.metrics(ds, track).rms < 0.16


@pytest.mark.slow
def test_reference_removes_the_weather_front() -> None:
    ds = multicopter_flight(seed=2, duration_s=240.0, front_pa=-200.0)
    with_ref, _ = ev.run_default(ds, ev.default_config(ds), with_reference=True)
    without, _ = ev.run_default(ds, ev.default_config(ds), with_reference=False)
    assert ev.metrics(ds, with_ref).rms < 0.5 * ev.metrics(ds, without).rms
