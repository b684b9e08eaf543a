"""The exact reference: the fast filters against ``filterpy.kalman.KalmanFilter``.

``HeightFilter`` moves only its mean at the IMU rate and propagates the covariance lazily,
in closed form, over the accumulated interval. Because its discretisation is exact this
must equal filterpy run with ``height_matrices(dt)`` at every IMU step, to rounding (1e-9),
on random sequences: tiny steps, gaps of seconds, baro (delayed) and ZUPT updates, noise
changes at update points and injected variance. The same for ``PaperFilter``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from fusion.filters.height import (
    HeightFilter,
    HeightNoise,
    control_matrix,
    height_matrices,
    process_noise,
    transition,
)
from fusion.filters.paper import PAPER_ACCEL_STD, PAPER_BARO_STD, PaperFilter, paper_matrices

TOL = 1e-9


def _close(a: np.ndarray, b: np.ndarray, what: str) -> None:
    """1e-9 relative, or absolute on the scale of the compared quantity."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(1.0, float(np.abs(b).max()))
    np.testing.assert_allclose(a, b, rtol=TOL, atol=TOL * scale, err_msg=what)


def _random_noise(rng: np.random.Generator) -> HeightNoise:
    return HeightNoise(
        q_accel=10 ** rng.uniform(-6, -1),
        q_bias=10 ** rng.uniform(-8, -4),
        q_baro=10 ** rng.uniform(-5, -2),
        baro_bias_tau=math.inf if rng.uniform() < 0.5 else rng.uniform(20.0, 600.0),
    )


def _random_dt(rng: np.random.Generator) -> float:
    u = rng.uniform()
    if u < 0.03:
        return rng.uniform(0.5, 4.0)  # gap of seconds
    if u < 0.10:
        return 10 ** rng.uniform(-7, -4)  # tiny
    return rng.uniform(0.003, 0.012)  # ~200 Hz with jitter


def _kf_height(x0, p0, noise) -> KalmanFilter:
    kf = KalmanFilter(dim_x=4, dim_z=1, dim_u=1)
    kf.x = np.array(x0, float).reshape(4, 1)
    kf.P = np.diag(np.array(p0, float))
    return kf


def _run_height_sequence(seed: int, n_steps: int = 1500) -> int:
    """Drive HeightFilter and filterpy with one random sequence; returns #updates checked."""
    rng = np.random.default_rng(seed)
    noise = _random_noise(rng)
    x0 = (rng.normal(0, 1), rng.normal(0, 0.3), rng.normal(0, 0.2), rng.normal(0, 0.5))
    p0 = (rng.uniform(0.01, 1), rng.uniform(0.01, 0.2), rng.uniform(0.01, 0.3), 0.04)
    flt = HeightFilter(noise, x0=x0, p0_diag=p0)
    kf = _kf_height(x0, p0, noise)
    n_upd = 0
    for _ in range(n_steps):
        dt = _random_dt(rng)
        a = rng.normal(0.0, 2.0)
        f, b, q = height_matrices(dt, noise)
        kf.predict(u=np.array([[a]]), B=b, F=f, Q=q)
        flt.predict(dt, a)
        u = rng.uniform()
        if u < 0.08:  # barometer, Δ seconds old
            hvec = (1.0, -rng.uniform(0.0, 0.3), 0.0, 1.0)
            r = rng.uniform(0.05, 2.0) ** 2
        elif u < 0.14:  # zero velocity
            hvec = (0.0, 1.0, 0.0, 0.0)
            r = rng.uniform(0.005, 0.05) ** 2
        elif u < 0.16:  # variance injection (reset / tilt)
            i = int(rng.integers(0, 4))
            v = rng.uniform(0.0, 1.0)
            flt.add_variance(i, v)
            kf.P[i, i] += v
            continue
        else:
            # between updates: the closed-form variances and the lazily propagated state
            assert flt.height_var() == pytest.approx(kf.P[0, 0], rel=TOL, abs=TOL)
            assert flt.velocity_var() == pytest.approx(kf.P[1, 1], rel=TOL, abs=TOL)
            if u > 0.97:
                _close(flt.state(), kf.x.ravel(), f"state between updates, seed {seed}")
                _close(flt.covariance(), kf.P, f"covariance between updates, seed {seed}")
            continue
        hrow = np.array([hvec])
        z = float((hrow @ kf.x)[0, 0]) + rng.normal(0.0, 1.0) * np.sqrt(r) * rng.uniform(0.5, 4.0)
        kf.update(np.array([[z]]), R=np.array([[r]]), H=hrow)
        flt.update(hvec, z, r)
        n_upd += 1
        _close(flt.state(), kf.x.ravel(), f"state after update {n_upd}, seed {seed}")
        _close(flt.covariance(), kf.P, f"covariance after update {n_upd}, seed {seed}")
        if rng.uniform() < 0.3:  # noise may change at update points only
            noise = _random_noise(rng)
            flt.set_noise(noise)
    return n_upd


@pytest.mark.parametrize("seed", range(6))
def test_height_filter_matches_filterpy(seed: int) -> None:
    n_upd = _run_height_sequence(seed)
    assert n_upd > 50


def test_height_filter_long_gap_then_update() -> None:
    """A single 30 s coast (no IMU) and then an update: one closed-form propagation."""
    noise = HeightNoise(q_accel=1e-3, q_bias=4e-6, q_baro=1e-3, baro_bias_tau=300.0)
    flt = HeightFilter(noise, x0=(1.0, 0.2, 0.05, 0.3))
    kf = _kf_height((1.0, 0.2, 0.05, 0.3), (0.25, 0.09, 0.25, 0.04), noise)
    for dt in (30.0, 1e-6, 0.005):
        f, b, q = height_matrices(dt, noise)
        kf.predict(u=np.array([[0.1]]), B=b, F=f, Q=q)
        flt.predict(dt, 0.1)
    _close(flt.state(), kf.x.ravel(), "state after gap")
    _close(flt.covariance(), kf.P, "covariance after gap")
    hvec = (1.0, -0.1, 0.0, 1.0)
    kf.update(np.array([[2.0]]), R=np.array([[0.25]]), H=np.array([hvec]))
    flt.update(hvec, 2.0, 0.25)
    _close(flt.state(), kf.x.ravel(), "state after update")
    _close(flt.covariance(), kf.P, "covariance after update")


def _check_semigroup(noise: HeightNoise, t1: float, t2: float) -> None:
    f1, f2, f12 = (transition(t, noise.baro_bias_tau) for t in (t1, t2, t1 + t2))
    _close(f2 @ f1, f12, "Φ")
    q12 = f2 @ process_noise(t1, noise) @ f2.T + process_noise(t2, noise)
    _close(q12, process_noise(t1 + t2, noise), "Q")
    # B integrates the input: B(τ₁+τ₂) = Φ(τ₂)B(τ₁) + B(τ₂) for a constant input
    b12 = f2 @ control_matrix(t1) + control_matrix(t2)
    _close(b12, control_matrix(t1 + t2), "B")


@pytest.mark.parametrize("baro_tau", [120.0, math.inf])
def test_discretisation_is_a_semigroup(baro_tau: float) -> None:
    """Φ(τ₁+τ₂) = Φ(τ₂)Φ(τ₁) and Q(τ₁+τ₂) = Φ(τ₂)Q(τ₁)Φ(τ₂)ᵀ + Q(τ₂): why lazy is exact."""
    noise = HeightNoise(q_accel=2e-3, q_bias=1e-5, q_baro=2e-3, baro_bias_tau=baro_tau)
    for t1, t2 in [(0.005, 0.005), (0.3, 2.7), (1e-6, 5.0)]:
        _check_semigroup(noise, t1, t2)


@pytest.mark.parametrize("baro_tau", [50.0, math.inf])
def test_process_noise_matches_numerical_van_loan(baro_tau: float) -> None:
    """Q(τ) = ∫₀^τ Φ(s) Qc Φ(s)ᵀ ds, by quadrature of the continuous model."""
    noise = HeightNoise(q_accel=3e-3, q_bias=2e-5, q_baro=4e-3, baro_bias_tau=baro_tau)
    tau = 1.7
    qc = np.diag([0.0, noise.q_accel, noise.q_bias, noise.q_baro])
    s = np.linspace(0.0, tau, 4001)
    vals = np.array([transition(x, baro_tau) @ qc @ transition(x, baro_tau).T for x in s])
    w = np.full(s.shape, s[1] - s[0])  # trapezoid weights
    w[0] = w[-1] = 0.5 * (s[1] - s[0])
    q_num = np.einsum("n,nij->ij", w, vals)
    np.testing.assert_allclose(process_noise(tau, noise), q_num, rtol=1e-6, atol=1e-12)


def test_height_filter_between_updates_does_not_flush() -> None:
    noise = HeightNoise(q_accel=1e-3, q_bias=1e-6, q_baro=1e-3)
    flt = HeightFilter(noise)
    p_before = list(flt.p)
    for _ in range(10):
        flt.predict(0.005, 0.3)
    assert flt.p == p_before  # the covariance is propagated lazily
    assert flt.height_var() > p_before[0]
    flt.flush()
    assert flt.p[0] == pytest.approx(flt.height_var(), rel=1e-15)


def test_innovation_matches_update() -> None:
    noise = HeightNoise(q_accel=1e-3, q_bias=1e-6, q_baro=1e-3)
    flt = HeightFilter(noise, x0=(0.5, 0.1, 0.0, 0.2))
    for _ in range(40):
        flt.predict(0.005, 0.2)
    hvec = (1.0, -0.05, 0.0, 1.0)
    nu, hph = flt.innovation(hvec, 1.0)
    p = np.array(flt.p).reshape(4, 4)
    h = np.array(hvec)
    assert hph == pytest.approx(h @ p @ h, rel=1e-14)
    assert flt.update(hvec, 1.0, 0.3) == pytest.approx(nu, rel=1e-14)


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
