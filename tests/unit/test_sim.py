"""Simulator: physical consistency, error sources, timing, determinism (fusion.sim)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.atmosphere import G0, hypsometric_scale, normal_gravity
from fusion.sim import (
    MULTICOPTER,
    PAPER,
    SCENARIOS,
    Dataset,
    ErrorSources,
    multicopter_flight,
    paper_exp1,
    paper_exp2,
    static,
)
from fusion.sim import sensors as sn

SHORT_FLIGHT_S = 90.0


def _make(name: str, seed: int = 1, errors: ErrorSources | None = None) -> Dataset:
    if name == "multicopter":
        return multicopter_flight(seed, errors, duration_s=SHORT_FLIGHT_S)
    return SCENARIOS[name](seed, errors)


@pytest.fixture(scope="module")
def ideal() -> dict[str, Dataset]:
    return {n: _make(n, 1, ErrorSources.none()) for n in SCENARIOS}


@pytest.fixture(scope="module")
def full() -> dict[str, Dataset]:
    return {n: _make(n, 1) for n in SCENARIOS}


def _vertical_from_imu(ds: Dataset, gravity: float) -> np.ndarray:
    """Eq. 1 through the *true* attitude, via fusion.frames' convention (vectorised)."""
    att = ds.truth_attitude
    r = sn.rotation_body_to_ned(att[:, 0], att[:, 1], att[:, 2])
    return sn.vertical_accel_up(r, ds.imu[:, 1:4], gravity)


def _trapezoid(t: np.ndarray, y: np.ndarray, y0: float) -> np.ndarray:
    return np.concatenate([[y0], y0 + np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])


# ------------------------------------------------------------------ consistency


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_double_integration_reproduces_truth(ideal, name):
    ds = ideal[name]
    a_up = _vertical_from_imu(ds, G0)  # wrong_g off: the true g is g0
    t = ds.t
    v = _trapezoid(t, a_up, ds.truth[0, 2])
    h = _trapezoid(t, v, ds.truth[0, 1])
    assert np.max(np.abs(h - ds.truth[:, 1])) < 0.005
    assert np.max(np.abs(v - ds.truth[:, 2])) < 0.002
    # the motion is not trivial
    assert np.ptp(ds.truth[:, 1]) > 1.5


@pytest.mark.slow
def test_full_flight_double_integration_is_millimetric():
    ds = multicopter_flight(2, ErrorSources.none(), duration_s=1200.0)
    v = _trapezoid(ds.t, _vertical_from_imu(ds, G0), 0.0)
    h = _trapezoid(ds.t, v, 0.0)
    assert ds.imu.shape[0] == 240_000
    assert np.max(np.abs(h - ds.truth[:, 1])) < 0.005


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_oracle_accel_is_truth_plus_projected_noise(name):
    quiet = _make(name, 3, ErrorSources().without("accel_noise", "vibration"))
    truth_a = quiet.extras["truth_accel_up"]
    # every deterministic error (bias(t), gain, g, attitude) is removed exactly
    np.testing.assert_allclose(quiet.oracle_accel_up, truth_a, atol=1e-9)
    noisy = _make(name, 3)
    resid = noisy.oracle_accel_up - truth_a
    grade = MULTICOPTER if name == "multicopter" else PAPER
    if name != "multicopter":  # white noise only: its vertical projection has the same σ
        assert resid.std() == pytest.approx(grade.accel_noise_std_mps2, rel=0.05)
    else:
        assert resid.std() > grade.accel_noise_std_mps2  # vibration when flying
    assert abs(resid.mean()) < 0.01


def test_truth_accel_matches_truth_velocity(full):
    for ds in full.values():
        v = _trapezoid(ds.t, ds.extras["truth_accel_up"], ds.truth[0, 2])
        assert np.max(np.abs(v - ds.truth[:, 2])) < 1e-3


def test_vectorised_rotation_matches_frames():
    from fusion import frames

    rng = np.random.default_rng(0)
    ang = rng.uniform(-1.2, 1.2, (20, 3))
    r = sn.rotation_body_to_ned(ang[:, 0], ang[:, 1], ang[:, 2])
    f = rng.normal(0, 5, (20, 3))
    up = sn.vertical_accel_up(r, f, 9.81)
    for i, (roll, pitch, yaw) in enumerate(ang):
        np.testing.assert_allclose(r[i], frames.rotation_from_euler(roll, pitch, yaw), atol=1e-12)
        dr = frames.down_row_from_euler(roll, pitch)
        assert up[i] == pytest.approx(frames.vertical_accel_up(dr, *f[i], 9.81), abs=1e-12)


# ------------------------------------------------------------------ at rest, gravity


@pytest.mark.parametrize("grade", [PAPER, MULTICOPTER], ids=["paper", "multicopter"])
def test_rest_accel_norm_is_site_gravity(grade):
    ds = static(4, 60.0, ErrorSources.only("accel_noise", "wrong_g"), grade)
    g_site = normal_gravity(ds.meta["latitude_deg"], ds.meta["altitude_m"])
    assert ds.meta["gravity_mps2"] == pytest.approx(g_site)
    norm = np.linalg.norm(ds.imu[:, 1:4], axis=1)
    sigma = grade.accel_noise_std_mps2
    assert abs(norm.mean() - g_site) < 5 * sigma / math.sqrt(norm.size) + 1e-4
    assert abs(g_site - G0) > 0.005  # the site's g is not standard gravity
    # with all errors: the norm is g within bias + gain error
    ds_all = static(4, 60.0, None, grade)
    bound = np.linalg.norm(ds_all.meta["accel_bias_mps2"]) + 0.01 * g_site
    assert abs(np.linalg.norm(ds_all.imu[:, 1:4], axis=1).mean() - g_site) < bound


def test_gyro_reads_body_rate():
    ds = paper_exp2(5, ErrorSources.none())
    rest = ds.rest_mask()
    assert rest.sum() > 4 * 10 * 200
    assert np.max(np.abs(ds.imu[rest, 4:7])) < 1e-9
    # a 180° turn on the landing: the integrated yaw rate of a near-upright body ≈ π
    # (two turns up, two down: 4π overall, up to the sway's contribution)
    yaw_total = np.sum(0.5 * (ds.imu[1:, 6] + ds.imu[:-1, 6]) * np.diff(ds.t))
    assert yaw_total == pytest.approx(3 * math.pi, abs=0.05)


# ------------------------------------------------------------------ barometer


def test_baro_follows_isothermal_atmosphere(ideal):
    ds = ideal["paper_exp2"]
    t_b, p = ds.baro[:, 0], ds.baro[:, 1]
    h_true = ds.extras["truth_height_baro"]
    np.testing.assert_allclose(ds.truth_height_at(t_b), h_true, atol=1e-4)
    scale = hypsometric_scale(ds.meta["air_temperature_c"])
    np.testing.assert_allclose(scale * np.log(ds.meta["p_start_pa"] / p), h_true, atol=2e-3)
    # dP/dh = −P/H ≈ −ρg: about −12 Pa/m at 25 °C and 40 m
    top = h_true > 3.4
    dp_dh = (p[top].mean() - p[h_true.__abs__() < 1e-6].mean()) / 3.42
    assert dp_dh == pytest.approx(-ds.meta["p_start_pa"] / scale, rel=0.01)
    np.testing.assert_allclose(ds.oracle_baro_height, h_true, atol=1e-9)


def test_baro_noise_and_resolution():
    ds = paper_exp1(6)
    resid = ds.oracle_baro_height - ds.extras["truth_height_baro"]
    q = PAPER.baro_resolution_m
    expect = math.sqrt(PAPER.baro_noise_std_m**2 + q**2 / 12)
    assert resid.std() == pytest.approx(expect, rel=0.12)
    steps = np.diff(np.unique(ds.baro[:, 1]))
    step_pa = ds.meta["baro_resolution_pa"]
    assert step_pa == pytest.approx(q * ds.meta["p_start_pa"] / ds.meta["scale_height_m"])
    np.testing.assert_allclose(steps / step_pa, np.round(steps / step_pa), atol=1e-6)


@pytest.mark.parametrize("rate", [190.0, -93.0])
def test_weather_drift_rate(rate):
    ds = static(7, 300.0, ErrorSources.only("weather"), PAPER, weather_pa_per_h=rate)
    slope = np.polyfit(ds.baro[:, 0], ds.baro[:, 1], 1)[0]
    assert slope * 3600.0 == pytest.approx(rate, rel=1e-6)
    ref = ds.reference
    slope_ref = np.polyfit(ds.extras["reference_measure_t"], ref[:, 1], 1)[0]
    assert slope_ref * 3600.0 == pytest.approx(rate, rel=1e-6)


def test_paper_weather_rates(full):
    assert full["paper_exp1"].meta["weather_pa_per_h"] == 190.0
    assert full["paper_exp2"].meta["weather_pa_per_h"] == -93.0
    ds = paper_exp1(1, ErrorSources.only("weather"))
    w = ds.extras["baro_weather_m"]
    # +190 Pa/h over the experiment: the barometric height sinks (pressure rises)
    expected = -ds.meta["scale_height_m"] * np.log1p(190.0 * ds.baro[:, 0] / 3600.0
                                                      / ds.meta["p_start_pa"])
    np.testing.assert_allclose(w, expected, atol=1e-9)


def test_weather_front_is_smooth_and_sized():
    ds = multicopter_flight(1, ErrorSources.only("weather"), duration_s=600.0,
                            reference_height_m=0.0)
    p0 = ds.meta["p_start_pa"]
    w_pa = p0 * (np.exp(-ds.extras["baro_weather_m"] / ds.meta["scale_height_m"]) - 1.0)
    assert w_pa[0] == pytest.approx(0.0, abs=1e-3)
    total = w_pa[-1] - w_pa[0]
    drift = 60.0 * 600.0 / 3600.0
    assert total == pytest.approx(-200.0 * 0.98 + drift, abs=10.0)
    assert np.max(np.abs(np.diff(w_pa) / np.diff(ds.baro[:, 0]))) < 1.0  # ≤ 1 Pa/s


def test_onboard_baro_temperature_is_not_air(full):
    ds = full["multicopter"]
    air = ds.meta["air_temperature_c"]
    die = ds.baro[:, 2]
    assert np.all(die > air + 3)
    t_arm = ds.meta["arm_time_s"]
    before = die[ds.baro[:, 0] < t_arm]
    assert np.ptp(before) < 0.02
    assert die[ds.baro[:, 0] > ds.meta["disarm_time_s"] - 1].min() > before.max() + 1.0
    np.testing.assert_allclose(ds.reference[:, 2], air, atol=0.3)


@pytest.mark.slow
def test_multicopter_baro_error_sizes():
    ds = multicopter_flight(8, duration_s=1200.0)
    ex = ds.extras
    t_b = ds.baro[:, 0]
    thermal = np.abs(ex["baro_thermal_m"])
    assert 0.4 < thermal.max() <= 1.0
    assert np.all(thermal[t_b < ds.meta["arm_time_s"]] == 0.0)
    ten_min = (t_b > ds.meta["arm_time_s"] + 590) & (t_b < ds.meta["arm_time_s"] + 610)
    assert thermal[ten_min].mean() > 0.8 * thermal.max()  # an exponential, mostly done
    wash = ex["baro_prop_wash_m"]
    flying = ex["thrust_ratio"][::4][: t_b.size] > 0.5  # IMU at 4× the baro rate
    assert 0.1 < np.median(wash[flying]) < 0.3
    ge = ex["baro_ground_effect_m"]
    h = ds.truth_height_at(t_b)
    assert -0.6 < ge.min() < -0.3
    assert np.all(np.abs(ge[h > 1.5]) < 0.02)
    vib = np.array(ds.meta["vibration_rms_mps2"])
    assert np.all((vib > 0.2) & (vib < 1.0))


# ------------------------------------------------------------------ reference barometer


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_reference_arrival_times(full, name):
    ds = full[name]
    arrival = ds.reference[:, 0]
    measured = ds.extras["reference_measure_t"]
    assert np.all(np.diff(arrival) > 0)
    lag = arrival - measured
    assert lag.min() >= 0.05 - 1e-12
    assert lag.max() <= 0.15 + 1e-12
    assert 0.08 < lag.mean() < 0.12
    assert len(arrival) == pytest.approx(10.0 * ds.duration, rel=0.03)


def test_reference_noise_and_height():
    ds = static(9, 300.0, ErrorSources.only("baro_noise"), PAPER, reference_height_m=-1.1)
    h_ref = ds.meta["scale_height_m"] * np.log(ds.meta["p_start_pa"] / ds.reference[:, 1])
    assert h_ref.mean() == pytest.approx(-1.1, abs=0.05)
    assert h_ref.std() == pytest.approx(PAPER.reference_noise_std_m, rel=0.1)
    assert static(9, 10.0, reference_height_m=None).reference is None


# ------------------------------------------------------------------ attitude


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_ahrs_inclination_error_bounded(name):
    ds = _make(name, 10)
    exact = _make(name, 10, ErrorSources().without("inclination"))
    err = np.degrees(ds.attitude[:, 1:3] - exact.attitude[:, 1:3])
    bound = ds.meta["ahrs_tilt_error_max_deg"]
    assert bound <= 1.0
    assert np.max(np.abs(err)) < bound
    assert np.max(np.abs(err)) > 0.1 * bound
    np.testing.assert_array_equal(ds.imu, exact.imu)


def test_attitude_rates(full):
    assert np.median(np.diff(full["multicopter"].attitude[:, 0])) == pytest.approx(0.01)
    assert np.median(np.diff(full["paper_exp1"].attitude[:, 0])) == pytest.approx(0.005)


def test_multicopter_tilt_follows_horizontal_acceleration():
    # the vehicle tilts against the site's true g: only that source on
    ds = multicopter_flight(1, ErrorSources.only("wrong_g"), duration_s=300.0)
    att = ds.truth_attitude
    tilt = np.degrees(np.arccos(np.cos(att[:, 0]) * np.cos(att[:, 1])))
    assert 10.0 < tilt.max() < 25.0
    # body z along the specific force: the accelerometer sees no lateral force (up to the
    # free-air change of g with height, ~3e-6 /s² per m, that the attitude ignores)
    f = ds.imu[:, 1:4]
    np.testing.assert_allclose(f[:, :2], 0.0, atol=2e-4)
    assert np.abs(f[:, 2]).min() > 5.0


# ------------------------------------------------------------------ scenarios


def test_staircase_top_is_3_42(ideal):
    ds = ideal["paper_exp2"]
    tops = ds.meta["top_rest_intervals"]
    assert len(tops) == 2
    for a, b in tops:
        assert b - a >= 10.0
        m = ds.rest_mask(a, b)
        np.testing.assert_allclose(ds.truth[m, 1], 3.42, atol=1e-9)
    rests = ds.rest_intervals
    assert rests[0][0] == 0.0 and rests[0][1] >= 10.0
    assert rests[-1][1] - rests[-1][0] >= 10.0
    np.testing.assert_allclose(ds.truth[ds.rest_mask(rests[-1][0], rests[-1][1]), 1], 0.0,
                               atol=1e-9)


def test_exp1_profile(ideal):
    ds = ideal["paper_exp1"]
    h = ds.truth[:, 1]
    assert 60.0 <= ds.duration <= 90.0
    assert h.min() == pytest.approx(-1.0) and h.max() == pytest.approx(0.9)
    assert ds.meta["floor_height_m"] == -1.10
    m = ds.meta["marks"]
    rapid = (ds.t >= m["rapid_start"]) & (ds.t <= m["rapid_end"])
    assert m["rapid_end"] - m["rapid_start"] == pytest.approx(8.0)
    assert np.ptp(h[rapid]) == pytest.approx(1.0)
    assert np.degrees(np.abs(ds.truth_attitude[:, :2]).max()) == pytest.approx(10.0)
    first, last = ds.rest_intervals[0], ds.rest_intervals[-1]
    assert first[1] >= 10.0 and last[1] - last[0] >= 10.0


@pytest.mark.slow
def test_multicopter_profile():
    ds = multicopter_flight(1, ErrorSources.none(), duration_s=1200.0)
    h = ds.truth[:, 1]
    assert ds.duration == pytest.approx(1200.0, abs=0.01)
    assert h.max() == pytest.approx(30.0) and h.min() == pytest.approx(0.0, abs=1e-9)
    arm = ds.armed
    assert arm[0].tolist() == [0.0, 0.0] and arm[1, 1] == 1 and arm[2, 1] == 0
    assert 15.0 <= arm[1, 0] <= 20.0 and 10.0 <= 1200.0 - arm[2, 0] <= 20.0
    airborne = h > 0.5
    assert np.ptp(ds.t[airborne]) > 1000.0
    assert np.abs(ds.truth[:, 2]).max() > 2.0  # the fast oscillation / climbs


def test_short_flight_has_the_phases(full):
    ds = full["multicopter"]
    assert ds.duration == pytest.approx(SHORT_FLIGHT_S, abs=0.01)
    assert ds.armed.shape == (3, 2)
    assert ds.truth[:, 1].max() >= 9.0
    assert np.all(ds.truth[ds.t < ds.armed[1, 0], 1] == 0.0)


# ------------------------------------------------------------------ switches, determinism


_AFFECTS = {
    "inclination": {"attitude"},
    "accel_bias": {"imu"},
    "gain": {"imu"},
    "wrong_g": {"imu"},
    "accel_noise": {"imu", "oracle_accel_up"},
    "vibration": {"imu", "oracle_accel_up"},
    "bias_instability": {"imu"},
    "baro_noise": {"baro", "reference", "oracle_baro_height"},
    "weather": {"baro", "reference"},
    "prop_wash": {"baro"},
    "thermal_drift": {"baro"},
}
_STREAMS = ("imu", "attitude", "baro", "reference", "oracle_accel_up", "oracle_baro_height")
_EXTRA_OF = {
    "baro_noise": ("baro_noise_m", "baro_quant_m"),
    "weather": ("baro_weather_m",),
    "prop_wash": ("baro_prop_wash_m", "baro_ground_effect_m"),
    "thermal_drift": ("baro_thermal_m",),
}


def test_error_switches_cover_all_sources():
    assert set(_AFFECTS) == set(ErrorSources.names())


@pytest.mark.parametrize("source", list(_AFFECTS))
def test_each_switch_removes_only_its_effect(full, source):
    on = full["multicopter"]
    off = multicopter_flight(1, ErrorSources().without(source), duration_s=SHORT_FLIGHT_S)
    assert off.meta["errors"][source] is False
    for s in _STREAMS:
        a, b = getattr(on, s), getattr(off, s)
        msg = f"{source} changes {s}"
        if s in _AFFECTS[source]:
            assert not np.array_equal(a, b), f"{source} does not change {s}"
        elif s == "oracle_accel_up":
            # bias, g and attitude are removed exactly; the noise is divided by the gain
            np.testing.assert_allclose(a, b, atol=0.02 * np.abs(a - on.extras["truth_accel_up"])
                                       .max(), err_msg=msg)
        elif s == "oracle_baro_height":
            # it carries the quantisation error of the actual reading (±½ step each)
            np.testing.assert_allclose(a, b, atol=MULTICOPTER.baro_resolution_m + 1e-9,
                                       err_msg=msg)
        else:
            np.testing.assert_array_equal(a, b, err_msg=msg)
    for key in _EXTRA_OF.get(source, ()):
        assert np.any(on.extras[key] != 0.0)
        np.testing.assert_array_equal(off.extras[key], 0.0)
    if source == "bias_instability":
        assert np.ptp(off.extras["accel_bias"], axis=0).max() == 0.0
        assert np.ptp(on.extras["accel_bias"], axis=0).max() > 0.0
    if source == "wrong_g":
        assert off.meta["gravity_mps2"] == G0


def test_no_errors_means_ideal_sensors(ideal):
    for ds in ideal.values():
        assert ds.meta["accel_bias_mps2"] == [0.0, 0.0, 0.0]
        assert ds.meta["accel_gain"] == [1.0, 1.0, 1.0]
        np.testing.assert_allclose(ds.oracle_accel_up, ds.extras["truth_accel_up"], atol=1e-9)


def test_deterministic_given_seed(full):
    again = _make("paper_exp2", 1)
    ref = full["paper_exp2"]
    for s in (*_STREAMS, "truth", "armed"):
        np.testing.assert_array_equal(getattr(again, s), getattr(ref, s))
    assert again.meta == ref.meta
    other = _make("paper_exp2", 2)
    assert not np.array_equal(other.imu, ref.imu)
    np.testing.assert_array_equal(other.truth[:, 1:], ref.truth[:, 1:])  # same motion


def test_grade_parameters_in_meta(full):
    for name, ds in full.items():
        grade = MULTICOPTER if name == "multicopter" else PAPER
        m = ds.meta
        assert m["grade"] == grade.name
        assert m["accel_noise_std_mps2"] == grade.accel_noise_std_mps2
        assert m["baro_noise_std_m"] == grade.baro_noise_std_m
        assert m["baro_resolution_m"] == grade.baro_resolution_m
        assert m["imu_rate_hz"] == 200.0
        assert m["baro_rate_hz"] == grade.baro_rate_hz
        lo, hi = grade.accel_bias_range_mps2
        assert all(lo <= abs(b) <= hi for b in m["accel_bias_mps2"])
        glo, ghi = grade.accel_gain_error_range
        assert all(glo <= abs(k - 1) <= ghi for k in m["accel_gain"])
        assert np.median(np.diff(ds.baro[:, 0])) == pytest.approx(1 / grade.baro_rate_hz, rel=1e-3)


def test_npz_round_trip(full, tmp_path):
    ds = full["multicopter"]
    path = tmp_path / "flight.npz"
    ds.to_npz(path)
    back = Dataset.from_npz(path)
    assert back.name == ds.name and back.meta == ds.meta
    for s in (*_STREAMS, "truth", "truth_attitude", "armed"):
        np.testing.assert_array_equal(getattr(back, s), getattr(ds, s))
    assert set(back.extras) == set(ds.extras)
    no_ref = static(1, 5.0, reference_height_m=None)
    no_ref.to_npz(tmp_path / "s.npz")
    assert Dataset.from_npz(tmp_path / "s.npz").reference is None


def test_dataset_shapes(full):
    for ds in full.values():
        n = ds.imu.shape[0]
        assert ds.imu.shape == (n, 7) and ds.truth.shape == (n, 3)
        assert ds.truth_attitude.shape == (n, 3) and ds.oracle_accel_up.shape == (n,)
        assert ds.attitude.shape[1] == 4 and ds.baro.shape[1] == 3
        assert ds.oracle_baro_height.shape == (ds.baro.shape[0],)
        assert ds.armed[0, 0] == 0.0
        assert ds.imu[0, 0] < 0.01
        assert np.all(np.diff(ds.imu[:, 0]) > 0) and np.all(np.diff(ds.baro[:, 0]) > 0)
        assert np.all(np.isfinite(ds.imu)) and np.all(np.isfinite(ds.baro))
        np.testing.assert_array_equal(ds.truth[:, 0], ds.imu[:, 0])


def test_bad_arguments_raise():
    with pytest.raises(ValueError):
        static(0, 0.0)
    with pytest.raises(ValueError):
        multicopter_flight(0, duration_s=30.0)
    with pytest.raises(ValueError):
        ErrorSources().without("not_a_source")
