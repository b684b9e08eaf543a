"""The paper's closed form for the IMU-only height error.

Without the barometer, white accelerometer noise of σ per sample at interval T integrates
twice into a height error with standard deviation ``σ·t^{3/2}·√(T/3)`` (a random walk in
velocity with PSD σ²T). Checked on the HeightFilter's own mean propagation over many seeds
(vectorised), and against the filter's height variance with ``q_accel = σ²T``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.filters.height import N_STATES, HeightFilter, HeightNoise

SIGMA = 0.05  # m/s² per sample
T = 0.005  # s (200 Hz)
SEEDS = 400
CHECK_TIMES = (1.0, 2.5, 5.0, 10.0)


def _closed_form(t: float) -> float:
    return SIGMA * t**1.5 * math.sqrt(T / 3.0)


def _double_integrate(a: np.ndarray, dt: float) -> np.ndarray:
    """HeightFilter.predict's mean update with zero bias, vectorised over seeds (columns):
    h += (v + a·dt/2)·dt; v += a·dt. Returns h after every step (rows)."""
    h = np.zeros(a.shape[1])
    v = np.zeros(a.shape[1])
    out = np.empty_like(a)
    for k in range(a.shape[0]):
        h += (v + 0.5 * a[k] * dt) * dt
        v += a[k] * dt
        out[k] = h
    return out


def test_vectorised_integrator_is_the_filter_mean() -> None:
    rng = np.random.default_rng(1)
    a = rng.normal(0.0, SIGMA, (300, 1))
    flt = HeightFilter(HeightNoise(q_accel=SIGMA**2 * T, q_bias=0.0, q_drift=0.0))
    hs = []
    for ak in a[:, 0]:
        flt.predict(T, float(ak))
        hs.append(flt.h)
    np.testing.assert_allclose(_double_integrate(a, T)[:, 0], hs, rtol=1e-12, atol=1e-15)


def test_height_error_grows_as_t_to_three_halves() -> None:
    rng = np.random.default_rng(20080101)
    n = round(max(CHECK_TIMES) / T)
    a = rng.normal(0.0, SIGMA, (n, SEEDS))
    h = _double_integrate(a, T)
    for t in CHECK_TIMES:
        k = round(t / T) - 1
        rms = float(np.sqrt(np.mean(h[k] ** 2)))
        assert rms == pytest.approx(_closed_form(t), rel=0.10), t
    # the exponent: log-log slope between 1 s and 10 s close to 3/2
    r1 = np.sqrt(np.mean(h[round(1.0 / T) - 1] ** 2))
    r10 = np.sqrt(np.mean(h[round(10.0 / T) - 1] ** 2))
    assert math.log10(r10 / r1) == pytest.approx(1.5, abs=0.1)


def test_exact_discrete_variance() -> None:
    """Σ_k (T²(N − k + ½))² σ² = σ²T⁴(N³/3 − N/12): the closed form to O(1/N²)."""
    for n in (10, 200, 2000):
        j = np.arange(1, n + 1)
        var = SIGMA**2 * T**4 * np.sum((j - 0.5) ** 2)
        assert var == pytest.approx(SIGMA**2 * T**4 * (n**3 / 3 - n / 12), rel=1e-12)
        assert math.sqrt(var) == pytest.approx(_closed_form(n * T), rel=1.0 / n**2)


@pytest.mark.parametrize("t", CHECK_TIMES)
def test_filter_height_variance_matches_closed_form(t: float) -> None:
    noise = HeightNoise(q_accel=SIGMA**2 * T, q_bias=0.0, q_drift=0.0)
    flt = HeightFilter(noise, p0_diag=[0.0] * N_STATES)
    for _ in range(round(t / T)):
        flt.predict(T, 0.0)
    assert flt.height_var() == pytest.approx(SIGMA**2 * T * t**3 / 3.0, rel=1e-9)
    assert math.sqrt(flt.height_var()) == pytest.approx(_closed_form(t), rel=1e-9)
    assert flt.velocity_var() == pytest.approx(SIGMA**2 * T * t, rel=1e-9)
    flt.flush()  # the propagated covariance says the same
    assert flt.p[0, 0] == pytest.approx(SIGMA**2 * T * t**3 / 3.0, rel=1e-9)
