"""The exact reference: the fast filters against ``filterpy.kalman.KalmanFilter``.

``HeightFilter`` moves only its mean at the IMU rate and propagates the covariance lazily,
in closed form, over the accumulated interval. Because its discretisation is exact this
must equal filterpy run with ``height_matrices(dt)`` at every IMU step, to rounding (1e-9),
on random sequences: tiny steps, gaps of seconds, every measurement row the sources build
(barometer with its scale and downwash terms, reference, GNSS, zero velocity), noise
changes at update points, injected variance and re-initialised states. The same for
``PaperFilter``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from fusion.estimator import Estimator
from fusion.evaluation import run_default
from fusion.filters.height import (
    BX_,
    BY_,
    BZ_,
    C_,
    D_,
    DD_,
    GA_,
    GE_,
    H_,
    K_,
    L_,
    LAZY_STATES,
    N_STATES,
    R_,
    V_,
    W_,
    WD_,
    HeightFilter,
    HeightNoise,
    Row,
    control_matrix,
    height_matrices,
    process_noise,
    transition,
)
from fusion.filters.height_dense import DenseHeightFilter
from fusion.filters.paper import PAPER_ACCEL_STD, PAPER_BARO_STD, PaperFilter, paper_matrices
from fusion.sim import SCENARIOS
from fusion.sources.baro.fusion import baro_row
from fusion.sources.gnss.fusion import gnss_row
from fusion.sources.reference.fusion import reference_row
from fusion.sources.zero_velocity.fusion import zupt_row

TOL = 1e-9

# the fast filter (all states carried, or the lazy ones joining on first use) and its
# dense reference form: each must equal filterpy
MAKERS = {
    "fast": HeightFilter,
    "fast-lazy": lambda noise, x0=None, p0_diag=None: HeightFilter(
        noise, x0=x0, p0_diag=p0_diag, inactive=LAZY_STATES),
    "dense": DenseHeightFilter,
}


def _close(a: np.ndarray, b: np.ndarray, what: str) -> None:
    """1e-9 relative, or absolute on the scale of the compared quantity."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.abs(b).max()))
    np.testing.assert_allclose(a, b, rtol=TOL, atol=TOL * scale, err_msg=what)


def _random_noise(rng: np.random.Generator) -> HeightNoise:
    return HeightNoise(
        q_accel=10 ** rng.uniform(-6, -1),
        q_bias=10 ** rng.uniform(-8, -4),
        q_drift=10 ** rng.uniform(-5, -2),
        q_drift_rate=10 ** rng.uniform(-9, -6),
        q_weather=10 ** rng.uniform(-5, -3),
        q_weather_rate=10 ** rng.uniform(-9, -7),
        q_scale=10 ** rng.uniform(-11, -9),
        q_thrust=10 ** rng.uniform(-7, -5),
        q_reference=10 ** rng.uniform(-7, -5),
        gnss_var=rng.uniform(0.1, 4.0),
        gnss_tau=math.inf if rng.uniform() < 0.3 else rng.uniform(20.0, 600.0),
    )


def _random_dt(rng: np.random.Generator) -> float:
    u = rng.uniform()
    if u < 0.03:
        return rng.uniform(0.5, 4.0)  # gap of seconds
    if u < 0.10:
        return 10 ** rng.uniform(-7, -4)  # tiny
    return rng.uniform(0.003, 0.012)  # ~200 Hz with jitter


def _random_p0(rng: np.random.Generator) -> np.ndarray:
    p0 = 10 ** rng.uniform(-4, 0, N_STATES)
    # a scale error of at most ~10 % (σ 1 would let the barometer read −h, and a row at a
    # kilometre's height then compares two roundings of a near-singular product)
    p0[K_] = 10 ** rng.uniform(-6, -2)
    return p0


def _kf(x0: np.ndarray, p0: np.ndarray) -> KalmanFilter:
    kf = KalmanFilter(dim_x=N_STATES, dim_z=1, dim_u=1)
    kf.x = np.array(x0, float).reshape(N_STATES, 1)
    kf.P = np.diag(np.array(p0, float))
    return kf


def _kf_predict(kf: KalmanFilter, dt: float, a: float, noise: HeightNoise) -> None:
    f, b, q = height_matrices(dt, noise)
    kf.predict(u=np.array([[a]]), B=b, F=f, Q=q)


def _measurement(rng: np.random.Generator, flt: HeightFilter) -> tuple[Row, float, float]:
    """A random row of one of the sources, at the fast filter's state, with its noise."""
    u = rng.uniform()
    age = rng.uniform(0.0, 0.3)
    if u < 0.4:
        hvec, pred = baro_row(flt, age, rng.normal(0.0, 0.2))
        r = rng.uniform(0.05, 2.0) ** 2
    elif u < 0.6:
        hvec, pred = reference_row(flt, age)
        r = rng.uniform(0.05, 1.0) ** 2
    elif u < 0.75:
        hvec, pred = gnss_row(flt, age)
        r = rng.uniform(0.1, 1.0) ** 2
    else:
        hvec, pred = zupt_row(flt)
        r = rng.uniform(0.005, 0.05) ** 2
    return hvec, pred, r


def _run_height_sequence(seed: int, kind: str = "fast", n_steps: int = 1500) -> int:
    """Drive HeightFilter and filterpy with one random sequence; returns #updates checked.
    filterpy gets the fast filter's (EKF) row, so both fuse the same linearisation."""
    rng = np.random.default_rng(seed)
    noise = _random_noise(rng)
    x0 = rng.normal(0.0, 0.5, N_STATES)
    p0 = _random_p0(rng)
    flt = MAKERS[kind](noise, x0=x0, p0_diag=p0)
    kf = _kf(x0, p0)
    n_upd = 0
    for _ in range(n_steps):
        dt = _random_dt(rng)
        a = rng.normal(0.0, 2.0)
        _kf_predict(kf, dt, a, noise)
        flt.predict(dt, a)
        u = rng.uniform()
        if u < 0.12:
            row, pred, r = _measurement(rng, flt)
            hvec = row.dense()
            # the fast filter's prediction is the same linear function of the state
            np.testing.assert_allclose(pred, float(hvec @ kf.x.ravel()) + (
                pred - float(hvec @ flt.state())), rtol=1e-9, atol=1e-9)
            z = pred + rng.normal(0.0, 1.0) * np.sqrt(r) * rng.uniform(0.5, 4.0)
            # to rounding on the scale of the row's terms (a barometer row at a height of
            # a kilometre makes H P Hᵀ a difference of large products)
            scale = float(np.abs(hvec) @ np.abs(kf.P) @ np.abs(hvec)) + r
            xscale = max(1.0, float(np.abs(hvec) @ np.abs(kf.x.ravel())))
            kf.update(np.array([[z - (pred - float(hvec @ flt.state()))]]),
                      R=np.array([[r]]), H=hvec.reshape(1, N_STATES))
            inn = flt.innovate(row, pred, z, r)
            assert inn.s == pytest.approx(float(kf.S[0, 0]), abs=TOL * scale)
            assert inn.nu == pytest.approx(float(kf.y[0, 0]), rel=TOL, abs=TOL * xscale)
            assert flt.fuse(inn)
            n_upd += 1
            _close(flt.state(), kf.x.ravel(), f"state after update {n_upd}, seed {seed}")
            _close(flt.covariance(), kf.P, f"covariance after update {n_upd}, seed {seed}")
            if rng.uniform() < 0.3:  # noise may change at update points only
                noise = _random_noise(rng)
                flt.set_noise(noise)
        elif u < 0.14:  # variance injection (tilt) or a re-initialised state (gap, datum)
            i = int(rng.integers(0, N_STATES))
            flt.flush()
            if rng.uniform() < 0.5:
                v = rng.uniform(0.0, 1.0)
                flt.add_variance(i, v)
                kf.P[i, i] += v
            else:
                m, v = rng.normal(0.0, 2.0), rng.uniform(0.1, 10.0)
                if i == K_:  # a scale error, not one of metres (see _random_p0)
                    m, v = 0.01 * m, 1e-4 * v
                flt.reset_state(i, m, v)
                kf.x[i, 0] = m
                kf.P[i, :] = 0.0
                kf.P[:, i] = 0.0
                kf.P[i, i] = v
            _close(flt.covariance(), kf.P, f"covariance after injection, seed {seed}")
        elif u < 0.15:  # the output's datum set: l becomes a copy of h
            flt.latch_height()
            kf.x[L_, 0] = kf.x[H_, 0]
            kf.P[L_, :] = kf.P[H_, :]
            kf.P[:, L_] = kf.P[:, H_]
            kf.P[L_, L_] = kf.P[H_, H_]
            assert flt.relative_height_var() == pytest.approx(0.0, abs=TOL * kf.P[0, 0])
            _close(flt.state(), kf.x.ravel(), f"state after a latch, seed {seed}")
            _close(flt.covariance(), kf.P, f"covariance after a latch, seed {seed}")
        else:
            # between updates: the closed-form variances and the lazily propagated state
            assert flt.height_var() == pytest.approx(kf.P[0, 0], rel=TOL, abs=TOL)
            assert flt.velocity_var() == pytest.approx(kf.P[1, 1], rel=TOL, abs=TOL)
            if flt.latched:
                rel = kf.P[H_, H_] + kf.P[L_, L_] - 2.0 * kf.P[H_, L_]
                scale = kf.P[H_, H_] + kf.P[L_, L_]
                assert flt.relative_height_var() == pytest.approx(rel, abs=TOL * scale)
                assert flt.output_height_var() == pytest.approx(max(rel, kf.P[0, 0]),
                                                                abs=TOL * scale)
                # ahead (the gate's prediction through a pause): propagated with filterpy's
                ahead = rng.uniform(0.01, 1.0)
                f, _, q = height_matrices(ahead, noise)
                pa = f @ kf.P @ f.T + q
                rel = pa[H_, H_] + pa[L_, L_] - 2.0 * pa[H_, L_]
                scale = pa[H_, H_] + pa[L_, L_]
                assert flt.relative_height_var(ahead) == pytest.approx(rel, abs=TOL * scale)
            if u > 0.97:
                _close(flt.state(), kf.x.ravel(), f"state between updates, seed {seed}")
                _close(flt.covariance(), kf.P, f"covariance between updates, seed {seed}")
    return n_upd


@pytest.mark.parametrize("kind", list(MAKERS))
@pytest.mark.parametrize("seed", range(6))
def test_height_filter_matches_filterpy(seed: int, kind: str) -> None:
    n_upd = _run_height_sequence(seed, kind)
    assert n_upd > 50


@pytest.mark.parametrize("kind", list(MAKERS))
def test_the_datum_state_is_the_fixed_point_smoother(kind: str) -> None:
    """l, latched at step L and refined since, is the RTS smoother's h at step L
    (filterpy's, run over the same sequence without any latch): mean and variance. And
    Var(h − l) is the smoother's own cross term at the end."""
    rng = np.random.default_rng(5)
    noise = _random_noise(rng)
    x0 = rng.normal(0.0, 0.5, N_STATES)
    x0[L_] = 0.0
    p0 = _random_p0(rng)
    flt = MAKERS[kind](noise, x0=x0, p0_diag=p0)
    kf = _kf(x0, p0)
    n, at = 600, 150
    xs, ps, fs, qs = [], [], [], []
    for k in range(n):
        dt = rng.uniform(0.003, 0.012)
        f, _, q = height_matrices(dt, noise)
        kf.predict(F=f, Q=q)  # no input: filterpy's smoother leaves the input out
        flt.predict(dt, 0.0)
        if k % 5 == 0:
            row, pred, r = _measurement(rng, flt)
            z = pred + rng.normal(0.0, math.sqrt(r))
            off = pred - float(row.dense() @ flt.state())
            kf.update(np.array([[z - off]]), R=np.array([[r]]), H=row.dense().reshape(1, -1))
            assert flt.fuse(flt.innovate(row, pred, z, r))
        if k == at:
            flt.latch_height()
        xs.append(kf.x.copy())
        ps.append(kf.P.copy())
        fs.append(f)
        qs.append(q)
    xs_s, ps_s, _, _ = kf.rts_smoother(np.array(xs), np.array(ps), np.array(fs), np.array(qs))
    p_end = flt.covariance()
    assert flt.state()[L_] == pytest.approx(float(xs_s[at][H_, 0]), rel=1e-7, abs=1e-7)
    assert p_end[L_, L_] == pytest.approx(float(ps_s[at][H_, H_]), rel=1e-7)
    # the smoothing helped: l is better known than h was when it was latched
    assert p_end[L_, L_] < ps[at][H_, H_]


@pytest.mark.parametrize("kind", list(MAKERS))
def test_height_filter_with_a_changing_attitude_matches_filterpy(kind: str) -> None:
    """The bias share ρ·b follows the attitude at every IMU step: the lazily accumulated
    attitude integrals give filterpy's per-step product of Φ(ρ_k) exactly (no bias random
    walk here: its small share of Q uses the interval's mean attitude)."""
    rng = np.random.default_rng(21)
    noise = _random_noise(rng)._replace(q_bias=0.0)
    x0 = rng.normal(0.0, 0.3, N_STATES)
    p0 = _random_p0(rng)
    flt = MAKERS[kind](noise, x0=x0, p0_diag=p0)
    kf = _kf(x0, p0)
    for k in range(800):
        dt = _random_dt(rng)
        a = rng.normal(0.0, 2.0)
        rl, pt = rng.normal(0.0, 0.3, 2)
        row = (-math.sin(pt), math.sin(rl) * math.cos(pt), math.cos(rl) * math.cos(pt))
        f, b, q = height_matrices(dt, noise, row)
        kf.predict(u=np.array([[a]]), B=b, F=f, Q=q)
        flt.predict(dt, a, row)
        if k % 7 == 0:
            row, pred = baro_row(flt, 0.02)
            hvec = row.dense()
            off = pred - float(hvec @ flt.state())
            z = pred + rng.normal(0.0, 0.5)
            kf.update(np.array([[z - off]]), R=np.array([[0.25]]),
                      H=hvec.reshape(1, N_STATES))
            assert flt.fuse(flt.innovate(row, pred, z, 0.25))
            _close(flt.state(), kf.x.ravel(), f"state after update {k}")
            _close(flt.covariance(), kf.P, f"covariance after update {k}")
        else:
            assert flt.height_var() == pytest.approx(kf.P[0, 0], rel=TOL, abs=TOL)
            assert flt.velocity_var() == pytest.approx(kf.P[1, 1], rel=TOL, abs=TOL)


def test_horizontal_bias_enters_with_the_tilt() -> None:
    """A vehicle resting level sees only b_z; resting tilted by 20° about x adds b_y's
    share, so zero-velocity updates at two attitudes tell the components apart."""
    noise = HeightNoise(q_accel=1e-4, q_bias=0.0, q_drift=0.0)
    p0 = np.full(N_STATES, 1e-6)
    p0[[BX_, BY_, BZ_]] = 0.25
    flt = HeightFilter(noise, p0_diag=p0)
    true_b = np.array([0.0, 0.3, -0.2])  # up-equivalent bias in the body
    tilt = math.radians(20.0)
    for row in ((0.0, 0.0, 1.0), (0.0, math.sin(tilt), math.cos(tilt))):
        for _ in range(2000):
            # the sensor at rest reads the bias's share as acceleration
            flt.predict(0.005, float(np.dot(row, true_b)), row)
            hvec, pred = zupt_row(flt)
            flt.fuse(flt.innovate(hvec, pred, 0.0, 1e-6))
    assert flt.bz == pytest.approx(-0.2, abs=0.01)
    assert flt.by == pytest.approx(0.3, abs=0.02)
    assert flt.ba == pytest.approx(float(np.dot(flt.row, true_b)), abs=1e-3)


def test_height_filter_long_gap_then_update() -> None:
    """A single 30 s coast (no IMU) and then an update: one closed-form propagation."""
    rng = np.random.default_rng(9)
    noise = _random_noise(rng)
    x0 = rng.normal(0.0, 0.5, N_STATES)
    p0 = _random_p0(rng)
    flt = HeightFilter(noise, x0=x0, p0_diag=p0)
    kf = _kf(x0, p0)
    for dt in (30.0, 1e-6, 0.005):
        _kf_predict(kf, dt, 0.1, noise)
        flt.predict(dt, 0.1)
    _close(flt.state(), kf.x.ravel(), "state after gap")
    _close(flt.covariance(), kf.P, "covariance after gap")
    row, pred = baro_row(flt, 0.1, 0.05)
    hvec = row.dense()
    z = pred + 1.0
    off = pred - float(hvec @ flt.state())
    kf.update(np.array([[z - off]]), R=np.array([[0.25]]), H=hvec.reshape(1, N_STATES))
    assert flt.fuse(flt.innovate(row, pred, z, 0.25))
    _close(flt.state(), kf.x.ravel(), "state after update")
    _close(flt.covariance(), kf.P, "covariance after update")


def _check_semigroup(noise: HeightNoise, t1: float, t2: float) -> None:
    f1, f2, f12 = (transition(t, noise.gnss_tau) for t in (t1, t2, t1 + t2))
    _close(f2 @ f1, f12, "Φ")
    q12 = f2 @ process_noise(t1, noise) @ f2.T + process_noise(t2, noise)
    _close(q12, process_noise(t1 + t2, noise), "Q")
    # B integrates the input: B(τ₁+τ₂) = Φ(τ₂)B(τ₁) + B(τ₂) for a constant input
    b12 = f2 @ control_matrix(t1) + control_matrix(t2)
    _close(b12, control_matrix(t1 + t2), "B")


@pytest.mark.parametrize("gnss_tau", [120.0, math.inf])
def test_discretisation_is_a_semigroup(gnss_tau: float) -> None:
    """Φ(τ₁+τ₂) = Φ(τ₂)Φ(τ₁) and Q(τ₁+τ₂) = Φ(τ₂)Q(τ₁)Φ(τ₂)ᵀ + Q(τ₂): why lazy is exact."""
    noise = HeightNoise(q_accel=2e-3, q_bias=1e-5, q_drift=2e-3, q_drift_rate=1e-7,
                        q_weather=1e-4, q_weather_rate=1e-8, q_scale=1e-10, q_thrust=1e-6,
                        q_reference=1e-6, gnss_var=2.0, gnss_tau=gnss_tau)
    for t1, t2 in [(0.005, 0.005), (0.3, 2.7), (1e-6, 5.0)]:
        _check_semigroup(noise, t1, t2)


@pytest.mark.parametrize("gnss_tau", [50.0, 1e9])
def test_process_noise_matches_numerical_van_loan(gnss_tau: float) -> None:
    """Q(τ) = ∫₀^τ Φ(s) Qc Φ(s)ᵀ ds, by quadrature of the continuous model."""
    noise = HeightNoise(q_accel=3e-3, q_bias=2e-5, q_drift=4e-3, q_drift_rate=3e-6,
                        q_weather=2e-4, q_weather_rate=5e-6, q_scale=1e-8, q_thrust=1e-5,
                        q_reference=2e-5, gnss_var=1.5, gnss_tau=gnss_tau)
    tau = 1.7
    qc = np.zeros((N_STATES, N_STATES))
    for i, q in ((V_, noise.q_accel), (BX_, noise.q_bias), (BY_, noise.q_bias),
                 (BZ_, noise.q_bias), (D_, noise.q_drift), (DD_, noise.q_drift_rate),
                 (W_, noise.q_weather), (WD_, noise.q_weather_rate), (K_, noise.q_scale),
                 (C_, noise.q_thrust), (R_, noise.q_reference),
                 (GE_, 2.0 * noise.gnss_var / gnss_tau)):
        qc[i, i] = q
    s = np.linspace(0.0, tau, 4001)
    vals = np.array([transition(x, gnss_tau) @ qc @ transition(x, gnss_tau).T for x in s])
    w = np.full(s.shape, s[1] - s[0])  # trapezoid weights
    w[0] = w[-1] = 0.5 * (s[1] - s[0])
    q_num = np.einsum("n,nij->ij", w, vals)
    np.testing.assert_allclose(process_noise(tau, noise), q_num, rtol=1e-6, atol=1e-12)


def test_height_filter_between_updates_does_not_flush() -> None:
    noise = HeightNoise(q_accel=1e-3, q_bias=1e-6, q_drift=1e-3)
    flt = HeightFilter(noise)
    p_before = flt.p.copy()
    for _ in range(10):
        flt.predict(0.005, 0.3)
    np.testing.assert_array_equal(flt.p, p_before)  # the covariance is propagated lazily
    assert flt.height_var() > p_before[0, 0]
    flt.flush()
    assert flt.p[0, 0] == pytest.approx(flt.height_var(), rel=1e-15)


def test_innovation_is_computed_once_and_fused_as_returned() -> None:
    noise = HeightNoise(q_accel=1e-3, q_bias=1e-6, q_drift=1e-3)
    flt = HeightFilter(noise, x0=[0.5, 0.1] + [0.0] * (N_STATES - 2))
    for _ in range(40):
        flt.predict(0.005, 0.2)
    row, pred = baro_row(flt, 0.05)
    inn = flt.innovate(row, pred, 1.0, 0.3)
    hvec = row.dense()
    assert inn.hph == pytest.approx(float(hvec @ flt.p @ hvec), rel=1e-14)
    assert inn.nu == pytest.approx(1.0 - pred, rel=1e-14)
    assert inn.test_ratio(5.0) == pytest.approx(inn.nu**2 / (25.0 * inn.s))
    heavier = inn.with_noise(1.2)
    assert heavier.s == pytest.approx(inn.hph + 1.2) and heavier.nu == inn.nu
    assert flt.fuse(inn)


@pytest.mark.parametrize("kind", list(MAKERS))
def test_clamp_keeps_a_state_within_its_limit_and_the_covariance(kind: str) -> None:
    noise = HeightNoise(q_accel=1e-3, q_bias=1e-6, q_drift=1e-3)
    x0 = [0.0] * N_STATES
    x0[K_] = -0.26  # the scale error k: 26 %, far beyond any air
    flt = MAKERS[kind](noise, x0=x0)
    flt.flush()
    p_before = flt.covariance().copy()
    assert flt.clamp_mean(K_, 0.15)
    assert flt.mean(K_) == pytest.approx(-0.15, abs=1e-15)
    np.testing.assert_array_equal(flt.covariance(), p_before)
    assert not flt.clamp_mean(K_, 0.15)  # within: nothing changes
    assert flt.mean(K_) == pytest.approx(-0.15, abs=1e-15)


def test_update_keeps_the_covariance_positive_and_symmetric() -> None:
    """Joseph form: a precise measurement of a state re-initialised with a huge variance
    (the first sample after a gap) leaves P symmetric and positive semi-definite to the
    rounding of the variance it started from."""
    noise = HeightNoise(q_accel=1e-3, q_bias=1e-6, q_drift=1e-3)
    p0 = np.full(N_STATES, 1e-4)
    flt = HeightFilter(noise, p0_diag=p0)
    flt.reset_state(H_, 0.0, 1e4)
    flt.reset_state(GA_, 0.0, 1e4)
    for i in range(200):
        flt.predict(0.005, 0.0)
        hvec, pred = baro_row(flt, 0.0) if i % 2 else gnss_row(flt, 0.0)
        assert flt.fuse(flt.innovate(hvec, pred, 1.0, 1e-4))
        p = flt.p
        assert np.array_equal(p, p.T)
        assert np.all(np.diag(p) > 0.0)
        assert np.min(np.linalg.eigvalsh(p)) > -1e-14 * 1e4


def test_fuse_refuses_a_non_positive_variance() -> None:
    flt = HeightFilter(HeightNoise(q_accel=1e-3, q_bias=1e-6, q_drift=1e-3))
    hvec, pred = baro_row(flt, 0.0)
    p = flt.p.copy()
    x = flt.state()
    assert not flt.fuse(flt.innovate(hvec, pred, 1.0, -10.0))
    assert not flt.fuse(flt.innovate(hvec, pred, math.nan, 0.1))
    np.testing.assert_array_equal(flt.p, p)
    np.testing.assert_array_equal(flt.state(), x)


def test_rows_measure_the_right_states() -> None:
    """The barometer sees (1+k)h + d + w + c·u, the reference w + r, GNSS h + a + e."""
    x0 = np.zeros(N_STATES)
    x0[H_], x0[V_], x0[K_], x0[W_], x0[C_] = 10.0, 1.0, 0.05, 2.0, 0.2
    x0[R_], x0[GA_], x0[GE_] = 3.0, 500.0, 0.5
    flt = HeightFilter(HeightNoise(q_accel=0.0, q_bias=0.0, q_drift=0.0), x0=x0)
    _, zb = baro_row(flt, 0.0, 0.5)
    assert zb == pytest.approx(1.05 * 10.0 + 2.0 + 0.2 * 0.5)
    _, zr = reference_row(flt, 0.0)
    assert zr == pytest.approx(2.0 + 3.0)
    _, zg = gnss_row(flt, 0.2)
    assert zg == pytest.approx(10.0 - 0.2 + 500.0 + 0.5)


# ---------------------------------------------------------------- the paper's filter
@pytest.mark.parametrize("seed", range(4))
def test_paper_filter_matches_filterpy(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    accel_std = PAPER_ACCEL_STD * rng.uniform(0.5, 20.0)
    baro_std = PAPER_BARO_STD * rng.uniform(0.2, 2.0)
    h0 = rng.normal(0.0, 1.0)
    p0 = (rng.uniform(0.1, 2.0), rng.uniform(0.001, 0.1))
    flt = PaperFilter(accel_std, baro_std, h0=h0, p0=p0)
    kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    kf.x = np.array([[h0], [0.0]])
    kf.P = np.diag(p0)
    kf.H = np.array([[1.0, 0.0]])
    kf.R = np.array([[baro_std**2]])
    n_upd = 0
    for _ in range(2000):
        dt = _random_dt(rng)
        a = rng.normal(0.0, 1.0)
        f, b, q = paper_matrices(dt, accel_std)
        kf.predict(u=np.array([[a]]), B=b, F=f, Q=q)
        flt.predict(dt, a)
        if rng.uniform() < 0.1:
            z = float(kf.x[0, 0]) + rng.normal(0.0, baro_std)
            kf.update(np.array([[z]]))
            flt.update(z)
            n_upd += 1
        _close([flt.h, flt.v], kf.x.ravel(), f"paper state, seed {seed}")
        p = np.array([[flt.p00, flt.p01], [flt.p01, flt.p11]])
        _close(p, kf.P, f"paper covariance, seed {seed}")
    assert n_upd > 100
    assert flt.height_std == pytest.approx(np.sqrt(kf.P[0, 0]), rel=TOL)


def test_paper_filter_published_defaults() -> None:
    flt = PaperFilter()
    assert flt.q == pytest.approx(0.008**2)
    assert flt.r == pytest.approx(1.0)
    _, _, q = paper_matrices(0.01)
    np.testing.assert_allclose(q, 0.008**2 * np.array([[2.5e-9, 5e-7], [5e-7, 1e-4]]))


# ---------------------------------------------------------------- fast against dense, whole runs
class _DenseEstimator(Estimator):
    filter_class = DenseHeightFilter  # type: ignore[assignment]


@pytest.mark.parametrize(("name", "kw"), [
    ("multicopter", {"duration_s": 90.0}),  # motors, reference, downwash, ground effect
    ("paper_exp2", {}),  # the staircase: rests, zero-velocity updates, scale learned
])
def test_fast_filter_equals_the_dense_form_through_the_estimator(name: str, kw: dict) -> None:
    """The estimator run on a simulated flight with the fast filter and with the dense
    reference form: the same heights, σ and final state to 1e-9."""
    ds = SCENARIOS[name](seed=3, **kw)
    fast, est_f = run_default(ds)
    dense, est_d = run_default(ds, estimator_type=_DenseEstimator)
    assert isinstance(est_d.filter, DenseHeightFilter)
    assert isinstance(est_f.filter, HeightFilter)
    ok = np.isfinite(dense.height)
    assert ok.sum() > 0.9 * ok.size
    np.testing.assert_array_equal(np.isfinite(fast.height), ok)
    _close(fast.height[ok], dense.height[ok], "height")
    assert fast.std is not None and dense.std is not None
    _close(fast.std[ok], dense.std[ok], "height σ")
    _close(est_f.filter.state(), est_d.filter.state(), "final state")
    _close(est_f.filter.covariance(), est_d.filter.covariance(), "final covariance")
    assert est_f.stats == est_d.stats


@pytest.mark.parametrize("kind", list(MAKERS))
def test_a_broken_covariance_gives_an_infinite_innovation_variance_refused(kind: str) -> None:
    """H P Hᵀ < 0 (a covariance rounding broke: seen after a corrupt log's 600-year clock
    jump) is no variance to take a square root of: S is ∞, the sample worth nothing, the
    update refused and nothing changed."""
    noise = HeightNoise(q_accel=1e-3, q_bias=1e-6, q_drift=1e-3)
    flt = MAKERS[kind](noise)
    q = np.zeros((N_STATES, N_STATES))
    q[H_, D_] = q[D_, H_] = -10.0  # P_hh + P_dd + 2 P_hd < 0 on the barometer's row
    flt.add_covariance(q)
    row, pred = baro_row(flt, 0.0)
    inn = flt.innovate(row, pred, pred + 0.5, 0.1)
    assert inn.s == math.inf and inn.test_ratio(5.0) == 0.0
    before = flt.state().copy()
    assert not flt.fuse(inn)
    np.testing.assert_array_equal(flt.state(), before)
    ok = flt.innovate(zupt_row(flt)[0], flt.v, 0.0, 1e-4)  # a row the damage misses
    assert math.isfinite(ok.s) and ok.s > 0
