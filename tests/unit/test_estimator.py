"""fusion.estimator.Estimator on small synthetic sequences (200 Hz IMU, 50 Hz barometer).

Each sequence is built inline from a vertical acceleration profile, integrated with the
filter's own scheme, so the truth is exact. The vehicle is level (attitude 0, 0); the
accelerometer reads the body-FRD specific force ``f_z = −(g + a_up)`` plus bias and noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from fusion.atmosphere import G0, P0_PA, hypsometric_height, isothermal_pressure
from fusion.config import EstimatorConfig
from fusion.estimator import Estimator
from fusion.filters.height import WD_
from fusion.samples import Health

DT = 0.005
BARO_EVERY = 4  # 50 Hz
TEMP_C = 15.0  # the estimator's default temperature (no temperature given)


@dataclass
class Track:
    t: np.ndarray
    h: np.ndarray  # true height (m, up)
    v: np.ndarray
    a: np.ndarray  # true vertical acceleration


def track(a_up: np.ndarray) -> Track:
    """Integrate an acceleration profile with the filter's scheme (exact truth)."""
    n = len(a_up)
    t = np.arange(1, n + 1) * DT
    v = np.cumsum(a_up) * DT
    v_prev = np.concatenate([[0.0], v[:-1]])
    h = np.cumsum((v_prev + 0.5 * a_up * DT) * DT)
    return Track(t, h, v, a_up)


def rest(seconds: float) -> np.ndarray:
    return np.zeros(round(seconds / DT))


def run(
    est: Estimator,
    tr: Track,
    *,
    seed: int = 0,
    bias_z: float = 0.0,
    accel_noise: float = 0.02,
    baro_noise_m: float = 0.05,
    baro_offset_m: np.ndarray | None = None,
    weather_pa: np.ndarray | None = None,
    reference_until: float = -math.inf,
    reference_every: int = 20,
    probe=None,
) -> dict[str, np.ndarray]:
    """Feed the estimator; returns its height, vz and σ at every IMU sample."""
    rng = np.random.default_rng(seed)
    n = len(tr.t)
    az = -(G0 + tr.a) + bias_z + rng.normal(0.0, accel_noise, n)
    baro_h = tr.h + rng.normal(0.0, baro_noise_m, n)
    if baro_offset_m is not None:
        baro_h = baro_h + baro_offset_m
    weather = np.zeros(n) if weather_pa is None else weather_pa
    p_vehicle = P0_PA * np.exp(-baro_h / (287.05287 * (TEMP_C + 273.15) / G0)) + weather
    p_ref = 100800.0 + weather + rng.normal(0.0, 0.5, n)
    out_h, out_v, out_s = np.empty(n), np.empty(n), np.empty(n)
    est.attitude(0.0, 0.0, 0.0)
    for i in range(n):
        ti = float(tr.t[i])
        est.imu(ti, 0.0, 0.0, float(az[i]))
        if i % BARO_EVERY == 0:
            est.baro(ti, float(p_vehicle[i]))
        if ti < reference_until and i % reference_every == 0 and i >= 20:
            # the arrival time, 0.1 s after the sample was taken (the configured latency)
            est.reference(ti, float(p_ref[i - 20]))
        out_h[i], out_v[i], out_s[i] = est.height, est.vz, est.height_std
        if probe is not None:
            probe(i, ti, est)
    return {"h": out_h, "v": out_v, "s": out_s}


# ---------------------------------------------------------------- bias and rest
def test_accel_bias_learned_at_rest() -> None:
    """A +0.3 m/s² bias on body z (FRD, down) reads as −0.3 m/s² of vertical (up)
    acceleration: the zero-velocity updates teach it within 0.01 m/s² in 10 s."""
    est = Estimator()
    tr = track(rest(10.0))
    out = run(est, tr, bias_z=0.3)
    assert est.stats.zupt_updates > 50
    assert est.accel_bias == pytest.approx(-0.3, abs=0.01)
    assert np.all(np.isfinite(out["h"]))
    assert abs(out["h"][-1] - tr.h[-1]) < 0.1
    assert abs(est.vz) < 0.02
    assert est.health & Health.AT_REST


def test_steady_climb_is_not_rest() -> None:
    """Rest 10 s, accelerate to 1 m/s, climb 10 s at constant speed (accelerometer reads
    exactly g: the still test passes), stop, rest. No ZUPT may be fused during the climb."""
    a = np.concatenate([rest(10.0), np.full(400, 0.5), rest(10.0), np.full(400, -0.5), rest(5)])
    tr = track(a)
    est = Estimator()
    i_climb0, i_climb1 = 2000 + 400, 2000 + 400 + 2000
    counts = {}

    def probe(i: int, t: float, e: Estimator) -> None:
        if i in (i_climb0, i_climb1):
            counts[i] = (e.stats.zupt_updates, e.stats.zupt_rejected)

    out = run(est, tr, bias_z=0.1, probe=probe)
    zu0, _ = counts[i_climb0]
    zu1, _ = counts[i_climb1]
    assert zu1 == zu0, "zero-velocity updates fused during a steady climb"
    assert tr.v[i_climb0:i_climb1].min() > 0.99
    err = np.abs(out["h"] - tr.h)
    assert err[i_climb0:i_climb1].max() < 0.3
    assert err.max() < 0.3
    assert abs(out["h"][-1] - tr.h[-1]) < 0.2
    assert out["v"][i_climb0:i_climb1] == pytest.approx(1.0, abs=0.15)
    # rest is found again after the stop
    assert est.stats.zupt_updates > zu1


# ---------------------------------------------------------------- barometer faults
def test_single_baro_spike_does_not_move_height() -> None:
    tr = track(rest(20.0))
    offset = np.zeros(len(tr.t))
    k = 15 * 200  # on a baro sample (index divisible by 4)
    offset[k] = 5.0
    ref = run(Estimator(), tr, seed=4)
    spiked_est = Estimator()
    spiked = run(spiked_est, tr, seed=4, baro_offset_m=offset)
    assert np.max(np.abs(spiked["h"] - ref["h"])) < 0.01
    assert spiked_est.stats.baro_rejected >= 1


def test_lasting_baro_step_the_imu_did_not_see_is_a_fault() -> None:
    """A +3 m barometer step at rest, the IMU still: a barometer fault. The height stays
    on the IMU, the step is never taken in, and the output goes unhealthy."""
    tr = track(rest(30.0))
    t_step = 15.0
    offset = np.where(tr.t >= t_step, 3.0, 0.0)
    est = Estimator()
    flags = []

    def probe(i: int, t: float, e: Estimator) -> None:
        if i % 50 == 0:
            flags.append((t, e.health))

    out = run(est, tr, seed=5, baro_offset_m=offset, probe=probe)
    assert est.stats.baro_faults == 1 and est.height_resets == 0
    assert np.max(np.abs(out["h"] - tr.h)) < 0.1
    assert np.all(np.isfinite(out["h"])) and np.all(np.isfinite(out["s"]))
    assert all(h & Health.BARO_REJECTING for t, h in flags if t_step + 0.1 <= t)
    assert all(h & Health.BARO_FAULT for t, h in flags if t_step + 2.5 <= t)
    late = [h for t, h in flags if t > t_step + 5.5]
    assert late and all(h & Health.BARO_REJECTED_TOO_LONG and not h.healthy for h in late)


def test_lasting_baro_step_with_the_imu_clipping_is_taken() -> None:
    """The same step while the accelerometer clips: the IMU is the one that is wrong, so
    the height is reset to the barometer — counted, the jump exposed, flagged."""
    tr = track(rest(30.0))
    t_step = 15.0
    offset = np.where(tr.t >= t_step, 3.0, 0.0)
    est = Estimator()
    flags = []

    def probe(i: int, t: float, e: Estimator) -> None:
        if t_step - 0.2 < t < t_step + 0.3 and i % 20 == 0:
            e.imu(t + 1e-4, 160.0, 0.0, -G0)  # clipped samples (a shock)
        if i % 50 == 0:
            flags.append((t, e.health))

    out = run(est, tr, seed=5, baro_offset_m=offset, probe=probe)
    assert est.stats.imu_clipped > 0
    assert est.height_resets == 1 and est.stats.baro_resets == 1
    assert est.last_reset_m == pytest.approx(3.0, abs=0.3)
    after = tr.t >= t_step + 4.0
    assert np.max(np.abs(out["h"][after] - 3.0)) < 0.15
    assert any(h & Health.BARO_RESET for t, h in flags if t_step <= t <= t_step + 8)
    assert est.estimate().height_resets == 1


@pytest.mark.parametrize("az", [-321.3, 321.3, 160.0])  # int16 mG at its limits; 16 g
def test_a_sample_at_the_sensor_range_bounds_the_acceleration_not_measures_it(
        az: float) -> None:
    """One sample at or beyond the accelerometer's range (an impact, or SCALED_IMU's zacc
    at −32768 mG) says the acceleration was at least that, not what it was: integrated
    as measured, 5 ms of −32 g was 1.6 m/s and a 1 m excursion of a vehicle at rest. The
    previous acceleration is held and the speed it could hide is uncertainty instead."""
    tr = track(rest(12.0))
    est = Estimator()
    after: dict[str, float] = {}

    def probe(i: int, t: float, e: Estimator) -> None:
        if i == 1600:  # at 8 s, the sample after this one: clipped
            e.imu(t + DT / 2, 0.0, 0.0, az)
            after["vz_std"] = e.vz_std

    out = run(est, tr, seed=4, probe=probe)
    assert est.stats.imu_clipped == 1
    assert after["vz_std"] > 0.3  # what the clipped sample may hide, said
    late = tr.t > 8.0
    assert np.max(np.abs(out["h"][late])) < 0.1
    assert np.all(np.abs(out["h"][late]) < 3.0 * out["s"][late] + 0.02)


def _at_rest(est: Estimator, rng: np.random.Generator, n: int,
             gnss_every: int = 0, accel_noise: float = 0.02) -> float:
    """``n`` IMU samples level and still at height 0 (accelerometer noise
    ``accel_noise``; barometer at 50 Hz, σ 0.5 m; GNSS at 300 m AMSL every
    ``gnss_every`` samples); returns the last time."""
    est.attitude(0.0, 0.0, 0.0)
    t = 0.0
    for i in range(1, n + 1):
        t = i * DT
        est.imu(t, 0.0, 0.0, -G0 + rng.normal(0.0, accel_noise))
        if i % 4 == 0:
            est.baro(t, isothermal_pressure(0.0, P0_PA, TEMP_C) + rng.normal(0, 0.5))
        if gnss_every and i % gnss_every == 0:
            est.gnss(t, 300.0 + rng.normal(0.0, 0.3), 1.0)
    return t


def test_gap_reinitialises_from_the_barometer() -> None:
    """A 30 s logging gap while the vehicle climbed 10 m: no dead-reckoned velocity, the
    height continues from the barometer with its σ, and the reset is counted."""
    est = Estimator()
    rng = np.random.default_rng(3)
    t = _at_rest(est, rng, 2000)
    est.filter.v = 0.8  # the last velocity (a climb) must not be dead-reckoned
    t += 30.0
    heights = []
    for i in range(1, 1001):
        ti = t + i * DT
        est.imu(ti, 0.0, 0.0, -G0 + rng.normal(0.0, 0.02))
        if i % 4 == 0:
            est.baro(ti, isothermal_pressure(10.0, P0_PA, TEMP_C) + rng.normal(0, 0.5))
            heights.append(est.height)
    assert est.height_resets == 1
    assert est.last_reset_m == pytest.approx(10.0, abs=0.5)
    assert np.max(np.abs(np.array(heights) - 10.0)) < 1.0
    assert est.height_std < 0.5
    assert est.stats.imu_gaps == 0


def test_after_a_reinitialisation_the_barometer_sets_the_height_not_gnss() -> None:
    """After a long gap the height is unknown until the barometer sets it: a GNSS fix
    that arrives first (its datum and slow error metres off) waits, counted."""
    est = Estimator()
    t = _at_rest(est, np.random.default_rng(5), 4000, gnss_every=40) + 60.0
    est.imu(t, 0.0, 0.0, -G0)  # the IMU is back: re-initialised, the height unknown
    assert est.height_resets == 1 and est.height_std > 50.0
    early = est.stats.gnss_early
    assert not est.gnss(t + 0.01, 303.0, 1.0)  # GNSS says +3 m: it does not set the height
    assert est.stats.gnss_early == early + 1 and est.height_std > 50.0
    est.imu(t + 0.02, 0.0, 0.0, -G0)
    assert est.baro(t + 0.02, isothermal_pressure(0.0, P0_PA, TEMP_C))
    assert abs(est.height) < 1.0 and est.height_std < 1.0
    est.imu(t + 0.2, 0.0, 0.0, -G0)
    assert est.gnss(t + 0.2, 300.0, 1.0)  # once the barometer set it, GNSS is fused again


def test_after_a_reinitialisation_without_a_barometer_gnss_sets_the_height() -> None:
    """A barometer that does not come back within its time-out does not keep the height
    unknown: GNSS may then set it."""
    est = Estimator()
    t = _at_rest(est, np.random.default_rng(6), 4000, gnss_every=40) + 60.0
    est.imu(t, 0.0, 0.0, -G0)
    assert est.height_resets == 1 and est.height_std > 50.0
    for i in range(1, 301):  # 1.5 s of IMU, GNSS at 10 Hz, no barometer
        est.imu(t + i * DT, 0.0, 0.0, -G0)
        if i % 20 == 0:
            est.gnss(t + i * DT, 300.0, 1.0)
    assert est.stats.gnss_early >= 1 and est.height_std < 5.0


def test_short_pause_is_bridged_and_estimate_at_grows_sigma() -> None:
    est = Estimator()
    out = run(est, track(rest(5.0)), seed=2)
    t = est.t
    now = est.estimate()
    ahead = [est.estimate_at(t + d) for d in (0.1, 0.5, 1.0, 2.0)]
    assert est.t == t and est.estimate().height_std_m == now.height_std_m  # unchanged
    sig = [e.height_std_m for e in ahead]
    assert all(b > a for a, b in zip([now.height_std_m, *sig], sig, strict=False))
    # the documented model: at least (σ_pause·τ²/2)
    sp = est.config.filter.pause_accel_std_mps2
    assert sig[-1] >= 0.5 * sp * 2.0**2
    assert ahead[-1].health & Health.IMU_TIMEOUT
    assert not ahead[0].health & Health.IMU_TIMEOUT
    # a 1 s pause is bridged, not a re-initialisation
    est.imu(t + 1.0, 0.0, 0.0, -G0)
    assert est.stats.imu_gaps == 1 and est.height_resets == 0
    assert np.isfinite(out["h"]).all()


# ---------------------------------------------------------------- reference barometer
def _weather(tr: Track, pa_per_hour: float) -> np.ndarray:
    return pa_per_hour / 3600.0 * tr.t


@pytest.mark.slow
def test_reference_removes_weather_ramp() -> None:
    """+190 Pa/h (the paper's experiment 1) on both barometers over 5 min at rest."""
    tr = track(rest(300.0))
    weather = _weather(tr, 190.0)
    est = Estimator()
    out = run(est, tr, seed=6, weather_pa=weather, reference_until=math.inf)
    settled = tr.t > 10.0
    assert np.max(np.abs(out["h"][settled] - tr.h[settled])) < 0.1
    assert est.health & Health.REFERENCE_ACTIVE
    # the correction it removed is the weather's apparent height (~1.3 m over 5 min)
    weather_h = hypsometric_height(P0_PA + weather[-1], P0_PA, TEMP_C)
    assert est.reference_correction == pytest.approx(-weather_h, abs=0.1)
    assert est.reference_correction > 1.0
    # the reference did the work: the weather state took the ~1.3 m, the barometer's own
    # drift state did not have to absorb it
    assert est.weather == pytest.approx(weather_h, abs=0.1)
    assert abs(est.baro_drift) < 0.1
    assert est.baro_bias == pytest.approx(est.weather + est.baro_drift, abs=1e-9)
    assert est.stats.reference_used > 1000


def test_reference_silent_sets_lost_and_stays_finite() -> None:
    tr = track(rest(60.0))
    weather = _weather(tr, 190.0)
    est = Estimator()
    seen = []

    def probe(i: int, t: float, e: Estimator) -> None:
        if i % 100 == 0:
            seen.append((t, e.health))

    out = run(est, tr, seed=7, weather_pa=weather, reference_until=30.0, probe=probe)
    assert any(h & Health.REFERENCE_ACTIVE for t, h in seen if t < 30.0)
    late = [h for t, h in seen if t > 36.0]
    assert late and all(h & Health.REFERENCE_LOST for h in late)
    assert not any(h & Health.REFERENCE_ACTIVE for h in late)
    for k in ("h", "v", "s"):
        assert np.all(np.isfinite(out[k]))
    assert np.max(np.abs(out["h"] - tr.h)) < 0.3
    e = est.estimate()
    assert math.isfinite(e.height_m) and math.isfinite(e.height_std_m)


# ---------------------------------------------------------------- datum, health, API
def test_set_datum_shifts_output() -> None:
    tr = track(rest(5.0))
    est = Estimator()
    run(est, tr, seed=8)
    h0, baro0 = est.height, est.baro_height
    est.set_datum(100.0)
    assert est.height == pytest.approx(100.0, abs=1e-12)
    assert est.baro_height == pytest.approx(baro0 + 100.0 - h0, abs=1e-9)
    assert est.estimate().height_m == pytest.approx(100.0, abs=1e-12)
    # later samples keep the shift: still at rest, still ~100 m
    t_next = tr.t[-1]
    for i in range(1, 400):
        est.imu(t_next + i * DT, 0.0, 0.0, -G0)
        if i % 4 == 0:
            est.baro(t_next + i * DT, P0_PA + 0.3 * math.sin(i))
    assert est.height == pytest.approx(100.0, abs=0.1)


def test_a_datum_set_in_the_start_transient_is_refined_by_later_data() -> None:
    """The live gate sets the datum at its first send, while the filter is still
    settling (a noisy barometer, a speed not yet known, an uncalibrated bias). The datum is
    the filter's estimate of the height *at that instant*, refined by every sample since
    (the fixed-point smoother): at rest the output comes back to the datum, where a
    datum fixed at the instant's estimate kept that estimate's error for the whole flight.
    """
    tr = track(rest(30.0))
    est = Estimator()
    seen: dict[str, float] = {}

    def probe(i: int, t: float, e: Estimator) -> None:
        if "h" not in seen and e.filter is not None and t >= 1.5:
            seen["h"], seen["sd"] = e.filter.h, e.height_std
            e.set_datum(0.0)

    out = run(est, tr, seed=3, bias_z=0.15, baro_noise_m=0.8, probe=probe)
    moved = est.filter.h - seen["h"]  # what the filter's h moved since, at rest
    assert abs(moved) > 0.05  # there was a transient to refine
    late = tr.t > 10.0
    assert np.max(np.abs(out["h"][late])) < 0.3 * abs(moved)
    # the output's σ covers its error at the datum's instant
    assert np.all(np.abs(out["h"][late]) < 3.0 * out["s"][late])


@pytest.mark.parametrize("at", [300, 301])  # at a barometer update, and between two
def test_smoothing_through_a_datum_set_mid_record(at: int) -> None:
    """The library API records for smoothing while the gate sets the datum: the latched
    copy of h (perfectly correlated with it) must not reach the smoother's inverse, and
    the latch is no change of the states smoothed. The smoothed track is the one without
    a datum, shifted by a constant."""
    a = np.concatenate([rest(10.0), np.full(200, 0.5), np.full(200, -0.5), rest(10.0)])
    tr = track(a)
    runs = []
    for latch in (False, True):
        est = Estimator(record=True)

        def probe(i: int, t: float, e: Estimator, latch: bool = latch) -> None:
            if latch and i == at:
                e.set_datum(5.0)

        run(est, tr, seed=3, bias_z=0.15, baro_noise_m=0.3, probe=probe)
        runs.append(est.smooth())
    plain, latched = runs
    assert np.all(np.isfinite(latched["height"])) and np.all(np.isfinite(latched["height_std"]))
    shift = latched["height"] - plain["height"]
    assert np.ptp(shift) < 1e-6  # the extra propagation point: rounding only
    assert float(np.mean(shift)) == pytest.approx(5.0, abs=0.5)
    np.testing.assert_allclose(latched["height_std"], plain["height_std"], atol=1e-6)
    assert np.max(np.abs(plain["height"] - np.interp(plain["t"], tr.t, tr.h))) < 0.05


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e300])
def test_a_datum_that_is_no_height_is_refused(bad: float) -> None:
    est = Estimator()
    run(est, track(rest(2.0)), seed=1)
    h = est.height
    with pytest.raises(ValueError, match="finite height"):
        est.set_datum(bad)
    assert est.height == h and not est.filter.latched


def test_set_datum_before_start() -> None:
    est = Estimator()
    est.set_datum(12.5)
    run(est, track(rest(2.0)), seed=9)
    assert est.height == pytest.approx(12.5, abs=0.1)


def test_health_converged_and_imu_timeout() -> None:
    est = Estimator()
    cfg = est.config.filter
    seen = []

    def probe(i: int, t: float, e: Estimator) -> None:
        seen.append((t, e.health))

    run(est, track(rest(6.0)), seed=10, probe=probe)
    t_init = next(t for t, h in seen if h & Health.INITIALISED)
    before = [h for t, h in seen if t - t_init < cfg.converged_min_time_s - 0.05]
    after = [h for t, h in seen if t - t_init > cfg.converged_min_time_s + 0.05]
    assert before and not any(h & Health.CONVERGED for h in before)
    assert after and all(h & Health.CONVERGED for h in after)
    assert est.health.healthy
    assert not est.health & Health.IMU_TIMEOUT
    late = est.health_at(est.t + 1.0)
    assert late & Health.IMU_TIMEOUT
    assert late & Health.BARO_TIMEOUT
    assert not late.healthy


def test_not_initialised_before_baro() -> None:
    est = Estimator()
    est.attitude(0.0, 0.0, 0.0)
    for i in range(1, 50):
        est.imu(i * DT, 0.0, 0.0, -G0)
    assert est.health == Health.NONE
    assert math.isnan(est.height) and est.height_std == math.inf
    assert est.baro(50 * DT, P0_PA)
    assert est.health & Health.INITIALISED
    assert est.height == 0.0


def test_quaternion_attitude_equals_euler() -> None:
    from fusion.frames import quaternion_from_euler

    tr = track(rest(3.0))
    a, b = Estimator(), Estimator()
    roll, pitch = 0.1, -0.05
    for est in (a, b):
        if est is a:
            est.attitude(0.0, roll, pitch, 0.3)
        else:
            est.attitude_quaternion(0.0, *quaternion_from_euler(roll, pitch, 0.3))
    rng = np.random.default_rng(1)
    # a tilted vehicle at rest: the specific force is −g along the body image of down
    from fusion.frames import rotation_from_euler

    f = np.array(rotation_from_euler(roll, pitch, 0.3)).T @ np.array([0.0, 0.0, -G0])
    for i, t in enumerate(tr.t):
        n = rng.normal(0.0, 0.02, 3)
        p = isothermal_pressure(0.0, P0_PA, 15.0) + rng.normal(0.0, 0.5)
        for est in (a, b):
            est.imu(float(t), *(f + n))
            if i % 4 == 0:
                est.baro(float(t), float(p))
    assert a.height == pytest.approx(b.height, abs=1e-9)
    assert a.accel_up == pytest.approx(b.accel_up, abs=1e-9)
    assert abs(a.accel_up) < 0.1


def test_imu_gap_during_acceleration_reopens_velocity() -> None:
    """No arming information (hand-held, the paper's use): a 1 s IMU dropout while the
    vehicle accelerates from rest to 1 m/s, then a steady climb."""
    a = np.concatenate([rest(10.0), np.full(200, 1.0), rest(8.0)])
    tr = track(a)
    est = Estimator()
    rng = np.random.default_rng(12)
    est.attitude(0.0, 0.0, 0.0)
    first_after = None
    errs = []
    for i in range(len(tr.t)):
        t = float(tr.t[i])
        if 10.0 < t <= 11.0:
            continue  # the IMU stream dropped (the barometer too: nothing arrives)
        est.imu(t, 0.0, 0.0, float(-(G0 + a[i]) + rng.normal(0.0, 0.02)))
        if i % 4 == 0:
            est.baro(t, isothermal_pressure(float(tr.h[i]), P0_PA, TEMP_C) + rng.normal(0, 0.6))
        if first_after is None and t > 11.0:
            first_after = (est.vz - tr.v[i], est.vz_std)
        if t > 14.0:
            errs.append(est.height - tr.h[i])
    assert est.stats.imu_gaps == 1
    dv, sv = first_after
    assert abs(dv) < 3.0 * sv, f"velocity error {dv:.2f} m/s against σ {sv:.3f} m/s"
    assert np.max(np.abs(errs)) < 0.5


def test_bridged_gap_the_barometer_contradicts_reinitialises() -> None:
    """A 1.9 s IMU and barometer dropout (bridged: shorter than ``max_gap_s``) during which
    the vehicle dropped 20 m and stopped. The bridge's constant unknown acceleration does
    not describe that: the first barometer sample after it disagrees by far more than the
    barometer's noise, so height and speed start again from the barometer (one counted
    reset) — not a speed of 2ν/τ through the bridge's h–v correlation, a barometer fault
    and a string of rejections."""
    a = np.concatenate([rest(10.0), rest(2.0), rest(10.0)])
    tr = track(a)
    h_true = np.where(tr.t < 10.0, 0.0, -20.0)
    est = Estimator()
    rng = np.random.default_rng(5)
    est.attitude(0.0, 0.0, 0.0)
    errs, vs = [], []
    for i in range(len(tr.t)):
        t = float(tr.t[i])
        if 10.0 < t <= 11.9:
            continue  # nothing arrives; the vehicle drops 20 m and stops
        est.imu(t, 0.0, 0.0, float(-G0 + rng.normal(0.0, 0.02)))
        if i % BARO_EVERY == 0:
            est.baro(t, isothermal_pressure(float(h_true[i]) + rng.normal(0, 0.1), P0_PA,
                                            TEMP_C))
        if t > 12.5:
            errs.append(est.height - h_true[i])
            vs.append(est.vz)
    assert est.stats.imu_gaps == 1
    assert est.height_resets == 1 and est.stats.baro_resets == 0
    assert est.stats.baro_rejected == 0 and est.stats.baro_faults == 0
    assert est.last_reset_m == pytest.approx(-20.0, abs=0.5)
    assert np.max(np.abs(errs)) < 0.5
    assert np.max(np.abs(vs)) < 0.5


def test_bridged_gap_the_barometer_confirms_is_kept() -> None:
    """The same dropout while the vehicle stays put: the bridge holds, nothing resets."""
    tr = track(rest(22.0))
    est = Estimator()
    rng = np.random.default_rng(6)
    est.attitude(0.0, 0.0, 0.0)
    for i in range(len(tr.t)):
        t = float(tr.t[i])
        if 10.0 < t <= 11.9:
            continue
        est.imu(t, 0.0, 0.0, float(-G0 + rng.normal(0.0, 0.02)))
        if i % BARO_EVERY == 0:
            est.baro(t, isothermal_pressure(rng.normal(0, 0.1), P0_PA, TEMP_C))
    assert est.stats.imu_gaps == 1 and est.height_resets == 0
    assert abs(est.height) < 0.3


# ---------------------------------------------------------------- motion never clamped
def _feed_motion(est: Estimator, t: np.ndarray, h: np.ndarray, a: np.ndarray, *,
                 seed: int, accel_noise: float, baro_noise: float, baro_every: int = 4,
                 armed: bool | None = None, gnss: tuple[np.ndarray, float] | None = None,
                 ref_noise: float | None = None, weather_pa: np.ndarray | None = None):
    """Feed a vertical motion (level vehicle); returns height, σ at every IMU sample."""
    rng = np.random.default_rng(seed)
    n = len(t)
    w = np.zeros(n) if weather_pa is None else weather_pa
    est.attitude(0.0, 0.0, 0.0)
    if armed is not None:
        est.set_armed(0.0, armed)
    out_h, out_s = np.full(n, np.nan), np.full(n, np.nan)
    for i in range(n):
        ti = float(t[i])
        est.imu(ti, 0.0, 0.0, float(-(G0 + a[i]) + rng.normal(0.0, accel_noise)))
        if i % baro_every == 0:
            hb = h[i] + rng.normal(0.0, baro_noise)
            est.baro(ti, float(isothermal_pressure(hb, P0_PA, TEMP_C) + w[i]))
            if ref_noise is not None and i >= 20:
                hr = rng.normal(0.0, ref_noise)
                est.reference(ti, float(isothermal_pressure(hr, 100800.0, TEMP_C) + w[i - 20]))
        if gnss is not None and i % 40 == 0:
            err, sig = gnss
            est.gnss(ti, 500.0 + float(h[i] + err[i]) + rng.normal(0.0, sig), 1.0)
        out_h[i], out_s[i] = est.height, est.height_std
    return out_h, out_s


def _profile(v0: float, seconds: float, *, sweep: float = 0.0, period: float = 8.0):
    """Height starting at 0 with speed v0 (a start in flight), plus a sinusoidal sweep."""
    t = np.arange(1, round(seconds / DT) + 1) * DT
    w = 2.0 * math.pi / period
    h = v0 * t + sweep * np.sin(w * t)
    a = -sweep * w * w * np.sin(w * t)
    return t, h, a


def test_start_in_flight_with_unknown_speed_is_honest() -> None:
    """Started (or restarted) while climbing at 0.9 m/s, armed, on a clean autopilot
    (baro 0.05 m, IMU 0.03 m/s²): no rest is assumed, and the error stays within its σ."""
    t, h, a = _profile(0.9, 20.0)
    est = Estimator()
    out_h, out_s = _feed_motion(est, t, h, a, seed=1, accel_noise=0.03, baro_noise=0.05,
                                armed=True)
    ok = np.isfinite(out_h)
    err = np.abs(out_h[ok] - h[ok])
    assert np.all(err < 3.0 * out_s[ok] + 0.02)
    assert err[t[ok] > 6.0].max() < 0.1
    assert est.stats.zupt_updates == 0
    assert est.vz == pytest.approx(0.9, abs=0.05)


def test_disarmed_but_carried_is_followed() -> None:
    """Disarmed, carried through ±3 m: the height follows, no rest is declared in motion."""
    t, h, a = _profile(0.0, 30.0, sweep=3.0, period=10.0)
    est = Estimator()
    out_h, out_s = _feed_motion(est, t, h, a, seed=2, accel_noise=0.05, baro_noise=0.1,
                                armed=False)
    late = t > 5.0
    assert np.max(np.abs(out_h[late] - h[late])) < 0.3
    assert np.all(np.abs(out_h - h)[np.isfinite(out_h)] < 3.0 * out_s[np.isfinite(out_h)] + 0.05)


def test_low_rate_imu_degrades_to_a_barometer_led_honest_estimate() -> None:
    """IMU and barometer at 2 Hz (a telemetry log): the estimate follows the barometer
    and its σ stays honest."""
    t, h, a = _profile(0.0, 120.0, sweep=2.0, period=20.0)
    keep = np.arange(0, len(t), 100)  # 2 Hz
    est = Estimator()
    out_h, out_s = _feed_motion(est, t[keep], h[keep], a[keep], seed=3, accel_noise=0.05,
                                baro_noise=0.3, baro_every=1)
    ok = np.isfinite(out_h) & (t[keep] > 10.0)
    e = out_h[ok] - h[keep][ok]
    nees = float(np.mean((e / out_s[ok]) ** 2))
    assert np.sqrt(np.mean(e**2)) < 0.5
    assert 0.2 < nees < 3.0


@pytest.mark.parametrize(("every", "armed", "motion_counts"),
                         [(20, False, False), (20, True, True), (1, False, True)])
def test_at_a_low_imu_rate_motion_is_not_taken_for_accelerometer_noise(
        every: int, armed: bool, motion_counts: bool) -> None:
    """At 10 Hz a brisk hand motion (±0.5 m, 2 s period) reads as 0.14 m/s² in the second
    differences — its curvature, not noise. Disarmed, the filter's accelerometer noise
    stays the 0.02 m/s² learned at rest (+1 % of what the motion adds); armed (vibration
    is real noise) or at 200 Hz (where the motion adds nothing) it is what the second
    differences say."""
    t, h, a = _profile(0.0, 60.0, sweep=0.5, period=2.0)
    a = np.where(t > 20.0, a, 0.0)
    h = np.where(t > 20.0, h, 0.0)
    keep = np.arange(0, len(t), every)
    est = Estimator()
    _feed_motion(est, t[keep], h[keep], a[keep], seed=4, accel_noise=0.02,
                 baro_noise=0.1, baro_every=max(1, 4 // every), armed=armed)
    learned = math.sqrt(est._acc_var)  # every second difference, motion included
    if every > 1:
        assert learned > 0.1
    if motion_counts:
        assert est.vibration_std == pytest.approx(learned, rel=1e-9)
    else:
        assert 0.015 < est.vibration_std < 0.05


def test_a_front_nothing_observes_is_learned_at_rest_not_read_as_a_climb() -> None:
    """No reference, no GNSS, disarmed: a front of −0.8 Pa/s (+0.07 m/s of apparent
    climb, faster than calm air's prior) while the vehicle rests 40 s, then a 1 m lift and
    back. With the wider prior of the weather's rate the rest teaches the front and the
    lift is tracked; with the narrow one (the option off) it is not, and σ does not
    say so."""
    t = np.arange(1, round(90.0 / DT) + 1) * DT
    w = 2.0 * math.pi / 10.0
    move = (t > 40.0) & (t < 80.0)
    h = np.where(move, 0.5 * (1.0 - np.cos(w * (t - 40.0))), 0.0)
    a = np.where(move, 0.5 * w * w * np.cos(w * (t - 40.0)), 0.0)
    weather = np.where(t > 5.0, -0.8 * (t - 5.0), 0.0)
    out = {}
    for wide in (0.02, 0.0):
        cfg = EstimatorConfig()
        cfg.filter.unobserved_weather_rate_std_mps = wide
        est = Estimator(cfg)
        oh, os_ = _feed_motion(est, t, h, a, seed=5, accel_noise=0.02, baro_noise=0.1,
                               armed=False, weather_pa=weather)
        ok = np.isfinite(oh) & (t > 40.0)
        e = oh[ok] - h[ok]
        out[wide] = (float(np.sqrt(np.mean(e**2))), float(np.mean((e / os_[ok]) ** 2)),
                     est.stats.weather_prior_widened)
    assert out[0.02][0] < 0.2 and out[0.02][1] < 2.0 and out[0.02][2] == 1
    assert out[0.0][0] > 0.5 and out[0.0][1] > 5.0 and out[0.0][2] == 0


def test_a_reference_that_comes_late_returns_the_weather_to_calm_airs_prior() -> None:
    """A reference first heard 8 s after the start (on probation in a live link): the
    weather's rate was widened at 3 s and goes back to calm air's σ when it comes."""
    cfg = EstimatorConfig()
    narrow = cfg.filter.init_weather_rate_std_mps
    est = Estimator(cfg)
    rng = np.random.default_rng(7)
    est.attitude(0.0, 0.0, 0.0)
    p_ref = isothermal_pressure(0.0, 100800.0, TEMP_C)
    seen = []
    for i in range(1, round(12.0 / DT) + 1):
        t = i * DT
        est.imu(t, 0.0, 0.0, -G0 + rng.normal(0.0, 0.02))
        if i % 4 == 0:
            est.baro(t, isothermal_pressure(rng.normal(0.0, 0.1), P0_PA, TEMP_C))
        if t > 8.0 and i % 20 == 0:
            est.reference(t, p_ref + rng.normal(0.0, 0.5))
        if i % 200 == 0:
            seen.append((t, est.filter.var(WD_) if est.filter is not None else math.nan))
    assert est.stats.weather_prior_widened == 1
    widened = [v for t, v in seen if 4.0 < t < 8.0]
    assert widened and min(widened) > (2.0 * narrow) ** 2
    assert seen[-1][1] <= narrow * narrow * (1.0 + 1e-9)


@pytest.mark.parametrize("case", ["reference", "gnss", "armed", "5 Hz"])
def test_the_weather_keeps_calm_airs_prior_where_something_observes_it(case: str) -> None:
    """A reference or GNSS in the first seconds watches the weather (their noise must not
    get into its rate); armed, or with the IMU at a few Hz, a front cannot be told from a
    climb: the weather's rate keeps the narrow prior."""
    every = 40 if case == "5 Hz" else 1
    t, h, a = _profile(0.0, 10.0)
    keep = np.arange(0, len(t), every)
    err = (np.zeros(len(t)), 0.3) if case == "gnss" else None
    est = Estimator()
    _feed_motion(est, t[keep], h[keep], a[keep], seed=6, accel_noise=0.02, baro_noise=0.1,
                 baro_every=1 if every > 1 else 4, armed=case == "armed",
                 gnss=err, ref_noise=0.1 if case == "reference" else None)
    assert est.stats.weather_prior_widened == 0
    control = Estimator()
    _feed_motion(control, t, h, a, seed=6, accel_noise=0.02, baro_noise=0.1, armed=False)
    assert control.stats.weather_prior_widened == 1


@pytest.mark.slow
def test_gnss_bounds_the_weather_drift_without_a_reference() -> None:
    """Ten minutes hovering (armed: no zero-velocity updates to pin the height), the
    weather drifting −20 m/h: GNSS altitude (0.4 m off, 0.3 m white) keeps the height
    within a metre; without it the drift passes."""
    seconds = 600.0
    t = np.arange(1, round(seconds / DT) + 1) * DT
    h = np.zeros(len(t))
    weather = 240.0 / 3600.0 * t  # +240 Pa/h ≈ −20 m/h
    err = np.full(len(t), 0.4)  # the receiver's slow error
    runs = {}
    for name, gnss in (("gnss", (err, 0.3)), ("none", None)):
        est = Estimator()
        out_h, _ = _feed_motion(est, t, h, h, seed=4, accel_noise=0.03, baro_noise=0.2,
                                gnss=gnss, weather_pa=weather, armed=True)
        runs[name] = (abs(out_h[-1]), est)
    assert runs["none"][0] > 2.0
    assert runs["gnss"][0] < 1.0
    assert runs["gnss"][1].stats.gnss_used > 1000
    assert runs["gnss"][1].health & Health.GNSS_ACTIVE


def test_a_reference_as_noisy_as_the_vehicle_barometer_does_not_make_it_worse() -> None:
    """The paper's set-up: two identical barometers (1 m at 7 Hz), the table experiment's
    motion. With its noise learned the reference helps or stays neutral."""
    t, h, a = _profile(0.0, 60.0, sweep=1.0, period=6.0)
    rms = {}
    for name, ref in (("with", 1.0), ("without", None)):
        est = Estimator()
        out_h, _ = _feed_motion(est, t, h, a, seed=5, accel_noise=0.008, baro_noise=1.0,
                                baro_every=28, ref_noise=ref)
        ok = np.isfinite(out_h) & (t > 10.0)
        rms[name] = float(np.sqrt(np.mean((out_h[ok] - h[ok]) ** 2)))
    assert rms["with"] <= 1.05 * rms["without"]


@pytest.mark.parametrize(("noise", "walk"), [(0.0005, 0.0005), (0.006, 0.17 * 0.006),
                                              (0.05, 0.002)])
def test_bias_random_walk_is_sized_for_the_imu_class(noise: float, walk: float) -> None:
    """A quiet accelerometer's bias is steady too: the random walk follows the learned
    noise (0.17 × σ per √s) within its bounds (0.0005 … 0.002 m/s²/√s)."""
    cfg = EstimatorConfig()
    cfg.filter.adapt_imu_noise = False
    est = Estimator(cfg)
    _at_rest(est, np.random.default_rng(11), 6000, accel_noise=noise)
    assert est.filter is not None
    assert math.sqrt(est.filter.noise.q_bias) == pytest.approx(walk, rel=0.15)



@pytest.mark.parametrize("corrected", [True, False])
def test_a_front_the_reference_observes_is_not_taken_for_a_climb(
        corrected: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The rest detector's climb rate (and creep) see the barometer less the weather the
    reference observes. At rest under a fast front (the pressure falling 1.5 Pa/s: the
    barometers read a 0.12 m/s climb) the climb rate stays near zero and the rest keeps
    its zero-velocity updates; without that correction (the control case) the front
    reads as a climb and no rest is found while it lasts."""
    if not corrected:
        monkeypatch.setattr(Estimator, "_observed_weather", lambda self, t, flt: None)
    t = np.arange(1, round(40.0 / DT) + 1) * DT
    weather = -1.5 * np.clip(t - 10.0, 0.0, None)
    i_settled = round(20.0 / DT)  # the front has blown for 10 s
    est = Estimator()
    fused_at_settled = 0
    rng = np.random.default_rng(4)
    est.attitude(0.0, 0.0, 0.0)
    for i, ti in enumerate(t.tolist()):
        est.imu(ti, 0.0, 0.0, float(-G0 + rng.normal(0.0, 0.01)))
        if i % BARO_EVERY == 0:
            est.baro(ti, float(isothermal_pressure(rng.normal(0.0, 0.05), P0_PA, TEMP_C)
                               + weather[i]))
            if i >= 20:
                hr = rng.normal(0.0, 0.05)
                est.reference(ti, float(isothermal_pressure(hr, 100800.0, TEMP_C)
                                        + weather[i - 20]))
        if i == i_settled:
            fused_at_settled = est.stats.zupt_updates
    fused_under_front = est.stats.zupt_updates - fused_at_settled
    if corrected:
        assert abs(est.rest.climb.rate) < 0.03
        assert fused_under_front > 500
        assert abs(est.height) < 0.1
    else:
        assert est.rest.climb.rate > 0.09
        assert fused_under_front == 0


@pytest.mark.parametrize(("front_pa", "tau_s"), [(120.0, 30.0), (60.0, 20.0)])
def test_a_fast_front_the_reference_sees_is_followed_in_flight(front_pa: float,
                                                               tau_s: float) -> None:
    """Armed, sweeping ±2 m, a front of 2 × ``front_pa`` over a tanh of ``tau_s`` on both
    barometers (0.3 m noise each): the reference's series makes the bank raise the
    weather rate's random walk (fusion.filters.weather_power), and the height follows the
    front; with the configured power held (the control case) the error is about twice.
    In calm air the two are the same filter."""
    t, h, a = _profile(0.0, 180.0, sweep=2.0, period=10.0)
    late = t > 20.0

    def rms(learn: bool, weather: np.ndarray) -> tuple[float, Estimator]:
        cfg = EstimatorConfig()
        cfg.filter.learn_weather_power = learn
        est = Estimator(cfg)
        out_h, _ = _feed_motion(est, t, h, a, seed=5, accel_noise=0.05, baro_noise=0.3,
                                ref_noise=0.3, weather_pa=weather, armed=True)
        return float(np.sqrt(np.mean((out_h[late] - h[late]) ** 2))), est

    front = front_pa * (1.0 + np.tanh((t - 90.0) / tau_s))
    learned, est = rms(True, front)
    held, _ = rms(False, front)
    base = EstimatorConfig().filter.weather_rate_change_mps_per_sqrt_s ** 2
    assert est.weather_power.q_rate > 100.0 * base
    assert est.weather_rate_walk_var == est.filter.noise.q_weather_rate == est.weather_power.q_rate
    assert est.diagnostics_row()[-1] == pytest.approx(math.sqrt(est.weather_power.q_rate))
    assert learned < 0.7 * held
    calm = np.zeros_like(t)
    calm_learned, est = rms(True, calm)
    assert est.weather_power.q_rate == base
    assert calm_learned == rms(False, calm)[0]


def test_a_reference_lost_at_rest_is_no_step_in_the_rest_detectors_heights() -> None:
    """At rest, a front moves the weather the reference observes by ~2 m; then the
    reference falls silent. The rest detector's heights continue from the last observed
    weather instead of stepping back by it: the rest is kept throughout."""
    t = np.arange(1, round(80.0 / DT) + 1) * DT
    weather = -24.0 * np.clip((t - 5.0) / 20.0, 0.0, 1.0)
    est = Estimator()
    rng = np.random.default_rng(1)
    est.attitude(0.0, 0.0, 0.0)
    released_after = []
    for i, ti in enumerate(t.tolist()):
        est.imu(ti, 0.0, 0.0, float(-G0 + rng.normal(0.0, 0.01)))
        if i % BARO_EVERY == 0:
            est.baro(ti, float(isothermal_pressure(rng.normal(0.0, 0.05), P0_PA, TEMP_C)
                               + weather[i]))
            if i >= 20 and ti < 45.0:
                est.reference(ti, float(isothermal_pressure(rng.normal(0.0, 0.05), 100800.0,
                                                            TEMP_C) + weather[i - 20]))
        if ti > 10.0 and not est.rest.at_rest(ti):
            released_after.append(ti)
    assert est.weather > 1.5  # the front was taken as weather ...
    assert not est.health & Health.REFERENCE_ACTIVE  # ... and the reference is gone
    assert released_after == []
    assert abs(est.height) < 0.05
