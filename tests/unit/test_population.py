"""The randomised population (fusion.sim.population), what the recording does to it
(fusion.sim.recording), the oracle (fusion.sim.oracle) and the benchmark runner
(fusion.benchmark)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion import benchmark as bm
from fusion import evaluation as ev
from fusion.sim import population as pop
from fusion.sim import recording
from fusion.sim.oracle import OracleFilter, baro_variance, oracle_baro_height, run_oracle
from fusion.sim.scenarios import static
from fusion.sim.simulate import ErrorSources
from fusion.sim.trajectory import ConstantVelocity, MotionBuilder

DRAW = [pop.draw(f, s) for f, s in pop.population(200)]


# ------------------------------------------------------------------ generator
def test_members_are_deterministic() -> None:
    assert pop.draw("staircase", 7) == pop.draw("staircase", 7)
    assert pop.draw("staircase", 7) != pop.draw("staircase", 8)
    a, b = pop.member("table", 3).dataset, pop.member("table", 3).dataset
    for k in ("imu", "attitude", "baro", "truth"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert (a.reference is None) == (b.reference is None)


def test_population_covers_families_and_special_cases() -> None:
    assert {p.family for p in DRAW} == set(pop.FAMILIES)
    cases = {p.case for p in DRAW}
    assert set(pop.SPECIAL_CASES) <= cases
    for fam in pop.FAMILIES:
        assert {p.case for p in DRAW if p.family == fam} == set(pop.CASES[fam])
    # both with and without a reference, GNSS, calibration, in every family
    for fam in pop.FAMILIES:
        ps = [p for p in DRAW if p.family == fam]
        assert {p.reference for p in ps} == {True, False}
        assert {p.calibrated for p in ps} == {True, False}
        assert any(p.gnss is not None for p in ps)


def _within(x: float, key: str) -> bool:
    lo, hi = pop.RANGES[key]
    return lo - 1e-12 <= x <= hi + 1e-12


def test_parameters_within_their_ranges() -> None:
    for p in DRAW:
        assert _within(p.baro_noise_m, "baro_noise_m")
        assert _within(p.baro_resolution_m, "baro_resolution_m")
        assert _within(p.baro_die_offset_c, "die_offset_k")
        assert _within(p.reference_die_offset_c, "die_offset_k")
        assert _within(p.reference_noise_m / p.baro_noise_m, "reference_noise_ratio")
        assert _within(p.reference_loss_prob, "reference_loss_prob")
        assert _within(p.accel_noise_mps2, "accel_noise_mps2")
        assert _within(p.vibration_rms_mps2, "vibration_rms_mps2")
        isa = 15.0 - 0.0065 * p.altitude_m
        assert _within(p.air_temperature_c - isa, "air_temperature_offset_k")
        if p.case == "low_rate":
            assert _within(p.imu_rate_hz, "low_rate_hz")
            assert p.baro_rate_hz <= p.imu_rate_hz + 1e-12
        else:
            assert 25.0 <= p.imu_rate_hz <= 200.0
            assert _within(p.baro_rate_hz, "baro_rate_hz")
        if p.case == "gap":
            assert _within(p.special["gap_s"], "gap_s")
        if p.family != "multicopter":
            assert p.vibration_rms_mps2 == 0.0 and p.prop_wash_m == 0.0
    gaps = [p.special["gap_s"] for p in DRAW if p.case == "gap"]
    assert min(gaps) < 10.0 and max(gaps) > 100.0  # log-uniform over 1–600 s
    noise = [p.baro_noise_m for p in DRAW]
    assert min(noise) < 0.1 and max(noise) > 0.8


def test_simulated_members_carry_their_parameters() -> None:
    for fam, seed in (("multicopter", 0), ("table", 1), ("staircase", 2)):
        m = pop.member(fam, seed)
        ds, p = m.dataset, m.params
        assert np.all(np.abs(ds.meta["accel_bias_mps2"]) <= 0.3)
        assert np.all(np.abs(np.array(ds.meta["accel_gain"]) - 1.0) <= 0.01)
        # the barometers report their die temperature, warmer than the air
        assert np.all(ds.baro[:, 2] >= p.air_temperature_c + p.baro_die_offset_c - 0.01)
        if ds.reference is not None:
            assert np.median(ds.reference[:, 2]) == pytest.approx(
                p.air_temperature_c + p.reference_die_offset_c, abs=0.2)
        assert np.all(np.diff(ds.t) > 0)


def test_special_cases_do_what_they_say() -> None:
    gap = next(p for p in DRAW if p.case == "gap" and p.special["gap_s"] > 20)
    ds = pop.build(gap)
    (g0, g1), = ds.meta["gaps"]
    assert g1 - g0 == pytest.approx(gap.special["gap_s"])
    for arr in (ds.imu, ds.baro, ds.attitude):
        assert not np.any((arr[:, 0] >= g0) & (arr[:, 0] < g1))
    moving = pop.build(next(p for p in DRAW if p.case == "moving_start"
                            and p.family == "multicopter"))
    assert abs(moving.truth[0, 2]) > 0.3  # started while climbing
    assert moving.armed[0, 1] == 1  # and armed
    climb = pop.build(next(p for p in DRAW if p.case == "slow_climb"
                           and p.family == "staircase"))
    vz, az = climb.truth[:, 2], climb.extras["truth_accel_up"]
    steady = (np.abs(vz) > 0.05) & (np.abs(az) < 1e-6)
    assert steady.sum() > 100  # a steady climb: moving, no acceleration
    low = pop.build(next(p for p in DRAW if p.case == "low_rate"))
    assert np.median(np.diff(low.t)) >= 1.0 / 20.0 - 1e-9
    carried = pop.build(next(p for p in DRAW if p.case == "carried_disarmed"))
    t_arm = carried.meta["arm_time_s"]
    before = carried.t < t_arm
    assert np.ptp(carried.truth[before, 1]) > 0.5  # moved while disarmed


def test_parse_member() -> None:
    assert pop.parse_member("table:12") == ("table", 12)
    for bad in ("table", "boat:1", "table:x", "table:-1"):
        with pytest.raises(ValueError):
            pop.parse_member(bad)


def test_constant_velocity_is_consistent() -> None:
    cv = ConstantVelocity(0.7, 2.0, 12.0, ramp=1.5)
    t = np.linspace(0.0, 14.0, 140_001)
    x, v, a = cv.evaluate(t)
    np.testing.assert_allclose(np.gradient(x, t), v, atol=1e-6)
    np.testing.assert_allclose(np.gradient(v, t), a, atol=1e-5)
    assert x[-1] == pytest.approx(cv.displacement)
    assert v[(t > 4) & (t < 10)] == pytest.approx(0.7)
    b = MotionBuilder()
    b.rest(1.0).cruise(10.0, 1.0, up=0.5)
    assert b.value("up") == pytest.approx(4.5)
    b.move(2.0, up=1.0)
    assert b.build().kinematics(np.array([20.0])).height[0] == pytest.approx(1.0)


def test_recording_cuts_every_stream() -> None:
    ds = static(seed=0, duration_s=30.0)
    cut = recording.drop_interval(ds, 10.0, 20.0)
    assert len(cut.imu) == len(cut.truth) == len(cut.oracle_accel_up)
    assert len(cut.baro) == len(cut.oracle_baro_height) == len(cut.extras["baro_noise_m"])
    assert cut.meta["gaps"] == [[10.0, 20.0]]
    assert cut.rest_intervals == [(0.0, 10.0), (20.0, 30.0)]
    late = recording.start_at(ds, 5.0)
    assert late.t[0] >= 5.0 and late.armed[0, 0] == 5.0
    lost = recording.lose_reference(ds, np.random.default_rng(0), 0.5, [(0.0, 10.0)])
    assert len(lost.reference) < 0.4 * len(ds.reference)
    assert not np.any(lost.reference[:, 0] < 10.0)


# ------------------------------------------------------------------ oracle
def test_oracle_barometer_is_the_truth_plus_what_no_sensor_observes() -> None:
    ds = pop.member("multicopter", 0).dataset
    x = ds.extras
    expect = (x["truth_height_baro"] + x["baro_noise_m"] + x["baro_quant_m"]
              + x["baro_thermal_m"] + x["baro_prop_wash_m"] + x["baro_ground_effect_m"])
    np.testing.assert_allclose(oracle_baro_height(ds), expect, atol=1e-6)


def test_oracle_at_rest_is_the_running_mean_of_the_barometer() -> None:
    """Closed form: at rest (v ≡ 0, no offsets) the height is the mean of the barometer
    samples so far and its variance R/n."""
    ds = static(seed=3, duration_s=20.0, errors=ErrorSources.only("baro_noise"))
    h, s = run_oracle(ds)
    z = oracle_baro_height(ds)
    tb = ds.baro[:, 0]
    n = np.searchsorted(tb, ds.t, side="right")
    started = n > 0
    assert not np.isfinite(h[~started]).any()  # causal: nothing before the first sample
    n = n[started]
    mean = np.cumsum(z)[n - 1] / n
    np.testing.assert_allclose(h[started], mean, atol=1e-8)
    np.testing.assert_allclose(s[started], np.sqrt(baro_variance(ds) / n), rtol=1e-6)


def _kf_reference(steps, x0, p0):
    """A plain numpy Kalman filter of the oracle's 4-state model (reference form)."""
    x, p = np.array(x0, float), np.diag(p0).astype(float)
    out = []
    for kind, args in steps:
        if kind == "predict":
            dt, abar, q, qd, phi, gm_var = args
            f = np.eye(4)
            f[0, 1] = dt
            f[2, 2] = phi
            x = f @ x + np.array([0.5 * abar * dt * dt, abar * dt, 0.0, 0.0])
            qm = np.zeros((4, 4))
            qm[:2, :2] = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
            qm[2, 2] = gm_var * (1 - phi * phi)
            qm[3, 3] = qd * dt
            p = f @ p @ f.T + qm
        else:
            hv, z, r = args
            hv = np.array(hv, float)
            s = hv @ p @ hv + r
            k = p @ hv / s
            x = x + k * (z - hv @ x)
            p = p - np.outer(k, k) * s
        out.append((x.copy(), p.copy()))
    return out


def test_oracle_filter_matches_the_matrix_form() -> None:
    rng = np.random.default_rng(1)
    gm_std, tau = 0.8, 50.0
    flt = OracleFilter(0.3, 0.04, 0.5, 0.01, gm_std, tau)
    steps = []
    for _ in range(200):
        dt = float(rng.uniform(0.005, 0.05))
        abar, q, qd = float(rng.normal(0, 1)), float(rng.uniform(0, 1e-3)), float(
            rng.uniform(0, 1e-3))
        steps.append(("predict", (dt, abar, q, qd, math.exp(-dt / tau), gm_std**2)))
        flt.predict(dt, abar, q, qd)
        if rng.random() < 0.3:
            hv = (1.0, -float(rng.uniform(0, 0.05)), float(rng.integers(0, 2)), 1.0)
            z, r = float(rng.normal(0, 1)), float(rng.uniform(0.01, 1.0))
            steps.append(("update", (hv, z, r)))
            flt.update(*hv, z, r)
    x, p = _kf_reference(steps, (0.3, 0.5, 0.0, 0.0), (0.04, 0.01, gm_std**2, 0.0))[-1]
    np.testing.assert_allclose([flt.h, flt.v, flt.eps, flt.d], x, atol=1e-9)
    np.testing.assert_allclose([flt.p00, flt.p01, flt.p02, flt.p03, flt.p11, flt.p12,
                                flt.p13, flt.p22, flt.p23, flt.p33],
                               [p[0, 0], p[0, 1], p[0, 2], p[0, 3], p[1, 1], p[1, 2],
                                p[1, 3], p[2, 2], p[2, 3], p[3, 3]], atol=1e-9)


SMALL = [("table", 0), ("staircase", 0), ("multicopter", 0), ("table", 3),
         ("staircase", 2), ("multicopter", 4), ("table", 4), ("multicopter", 5)]


def test_oracle_beats_paper_filter_and_default() -> None:
    for fam, seed in SMALL[:6]:
        m = pop.member(fam, seed)
        r = bm.evaluate_member(m.dataset, m.params)
        assert r.rms_oracle < r.rms_paper, r.name
        # a bound in the barometer's frame; against the true height a filter with GNSS
        # (or whose errors cancel the offsets) can come out below it (fusion/sim/oracle.py)
        assert r.rms_oracle_baro_frame <= 1.05 * r.rms_default_baro_frame, r.name


# ------------------------------------------------------------------ runner
def test_small_population_run_is_finite_and_reported() -> None:
    results = bm.run_population(SMALL, processes=1, progress=False)
    assert [(r.family, r.seed) for r in results] == SMALL
    for r in results:
        assert not r.error, r.error
        assert r.nonfinite_rows == 0, r.name
        for v in (r.rms_default, r.rms_paper, r.rms_oracle, r.nees):
            assert math.isfinite(v) and v >= 0.0, r.name
        assert math.isfinite(r.rms_noref) == r.has_reference
        assert (r.case == "gap") == math.isfinite(r.after_gap_m)
        assert r.rms_oracle_baro_frame <= 1.05 * r.rms_default_baro_frame, r.name
    text = bm.report(results, worst=3)
    for fam in pop.FAMILIES:
        assert f"| {fam} | " in text
    assert "| all | 8 |" in text
    assert "--member FAMILY:SEED" in text


def test_member_window_of_a_moving_start() -> None:
    ds = pop.build(next(p for p in DRAW if p.case == "moving_start"))
    a, b = bm.member_window(ds)
    assert a == ds.t[0] and b == pytest.approx(a + bm.WINDOW_S)
    still = pop.member("table", 0).dataset
    a, b = bm.member_window(still)
    assert b == pytest.approx(still.rest_intervals[0][1])


def test_after_gap_error_is_zero_for_the_barometer_itself() -> None:
    ds = pop.build(next(p for p in DRAW if p.case == "gap"))
    zb = bm.barometric_height(ds, with_reference=True)
    track = ev.Track(ds.t, np.interp(ds.t, ds.baro[:, 0], zb))
    a, b = bm.member_window(ds)
    w = (ds.t >= a) & (ds.t <= b)
    datum = abs(float(np.mean(track.height[w] - ds.truth[w, 1])))  # the track's datum error
    worst, unknown = bm.after_gap_error(ds, track, (a, b))
    assert worst == pytest.approx(datum, abs=1e-9) and unknown == 0


def test_after_gap_rows_that_say_unknown_are_counted_not_measured() -> None:
    ds = pop.build(next(p for p in DRAW if p.case == "gap"))
    zb = bm.barometric_height(ds, with_reference=True)
    h = np.interp(ds.t, ds.baro[:, 0], zb)
    std = np.full_like(h, 0.1)
    after = np.nonzero(ds.t >= ds.meta["gaps"][0][1])[0][:3]
    h[after] += 40.0  # the IMU back before the barometer: the height is not known ...
    std[after] = 100.0  # ... and the row says so
    a, b = bm.member_window(ds)
    w = (ds.t >= a) & (ds.t <= b)
    datum = abs(float(np.mean(h[w] - ds.truth[w, 1])))
    worst, unknown = bm.after_gap_error(ds, ev.Track(ds.t, h, std), (a, b))
    assert worst == pytest.approx(datum, abs=1e-9) and unknown == 3
    std[after] = 1.0  # a row that claims a height is measured
    worst, _ = bm.after_gap_error(ds, ev.Track(ds.t, h, std), (a, b))
    assert worst > 39.0


def test_gap_moves_are_physically_possible() -> None:
    for fam in pop.FAMILIES:
        peak = pop.GAP_PEAK_SPEED_MPS[fam]
        for p in DRAW:
            if p.family != fam or p.case != "gap":
                continue
            ds = pop.build(p)
            g0, g1 = ds.meta["gaps"][0]
            script = pop.build_script(p)
            vz = script.traj.kinematics(np.linspace(g0, g1, 2000)).vz_up
            assert np.abs(vz).max() <= peak * 1.01, p.name


def test_cli_member(capsys: pytest.CaptureFixture[str]) -> None:
    assert bm.main(["--member", "table:0", "--processes", "1", "--quiet-progress"]) == 0
    out = capsys.readouterr().out
    assert "table:0" in out and "oracle" in out
    with pytest.raises(SystemExit):
        bm.main(["--member", "boat:0"])


def test_a_failing_member_is_reported_not_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*_a, **_k):
        raise RuntimeError("broken member")

    monkeypatch.setattr(bm, "member", boom)
    r = bm.run_member(("table", 0))
    assert "broken member" in r.error
    assert "failed" in bm.report([r])


@pytest.mark.parametrize("seed, share", [(21, 0.25), (41, 1.0)])
def test_a_slow_climb_offered_rests_is_not_clamped(seed: int, share: float) -> None:
    """Slow climbs and descents (6–8 cm/s), invisible to the accelerometer, offered a rest
    every half second after one was refused. table:21: taken once the filter's speed had
    drifted under 5 cm/s with its bias error — the climb clamped, the stop read as a
    climb (0.478 m RMS, NEES 35, PaperFilter 0.438 m); with the hold after a refusal
    (fusion/sources/zero_velocity/control.py) 0.044 m, NEES 0.25. table:41: a 5.2 cm/s
    speed at 2.9σ passed the 3σ gate (0.314 m; PaperFilter 0.198 m); with the hold's 2σ
    gate 0.185 m."""
    r = bm.run_member(("table", seed))
    assert r.error == ""
    assert r.rms_default < share * r.rms_paper
