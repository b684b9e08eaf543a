"""fusion.filters.weather_power: the weather's power learned from the reference's series."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from fusion.filters import weather_power as wp
from fusion.filters.weather_power import RATE_STEPS, WeatherPowerBank

BASE = 3e-5  # the configured σ of the weather rate's random walk (m/s/√s)
LEVEL_Q = 0.02**2 + 0.002**2
DT = 0.1  # a 10 Hz reference


def _feed(bank: WeatherPowerBank, t: np.ndarray, y: np.ndarray, noise_m: float) -> np.ndarray:
    return np.array([bank.update(float(ti), float(yi), noise_m**2)
                     for ti, yi in zip(t, y, strict=True)])


def test_each_candidate_is_a_kalman_filter_and_its_likelihood_filterpys(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Without forgetting and burn-in, each candidate's state, covariance and summed
    log-likelihood equal filterpy's KalmanFilter with the same F, Q and R."""
    monkeypatch.setattr(wp, "FORGET_S", math.inf)
    monkeypatch.setattr(wp, "BURN_IN_S", 0.0)
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.05, 0.3, 200))  # irregular: losses, jitter
    y = 0.02 * t + rng.normal(0.0, 0.3, t.size)
    bank = WeatherPowerBank(BASE, LEVEL_Q)
    _feed(bank, t, y, 0.3)
    for k, step in enumerate(RATE_STEPS):
        q = (BASE * step) ** 2
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.x = np.array([[y[0]], [0.0]])
        kf.P = np.diag([0.09, wp.RATE_PRIOR_STD_MPS**2])
        kf.H = np.array([[1.0, 0.0]])
        kf.R = np.array([[0.09]])
        ll = 0.0
        for i in range(1, t.size):
            dt = t[i] - t[i - 1]
            kf.F = np.array([[1.0, dt], [0.0, 1.0]])
            kf.Q = (LEVEL_Q * np.array([[dt, 0.0], [0.0, 0.0]])
                    + q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]))
            kf.predict()
            kf.update(np.array([[y[i]]]))
            ll += kf.log_likelihood
        np.testing.assert_allclose(bank._x[k], kf.x.ravel(), rtol=1e-9, atol=1e-12)
        p = bank._p[k]
        np.testing.assert_allclose([p[0], p[1], p[2]], [kf.P[0, 0], kf.P[0, 1], kf.P[1, 1]],
                                   rtol=1e-9, atol=1e-15)
        assert bank._ll[k] == pytest.approx(ll, rel=1e-9)


def test_calm_weather_and_a_steady_ramp_keep_the_configured_power() -> None:
    """A slow random walk of the rate at the configured power, and a fast but steady
    weather ramp (0.07 m/s, ~3000 Pa/h: a rate, not a change of rate): the configured
    σ_ẇ throughout."""
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 600.0, DT)
    calm = np.cumsum(np.cumsum(rng.normal(0.0, BASE * math.sqrt(DT), t.size))) * DT
    ramp = 0.07 * t
    for w in (calm, ramp):
        q = _feed(WeatherPowerBank(BASE, LEVEL_Q), t, w + rng.normal(0.0, 0.5, t.size), 0.5)
        assert np.all(q == pytest.approx(BASE**2))


def test_a_front_raises_the_power_while_it_blows() -> None:
    """±12.5 m of apparent height (a 300 Pa squall line) over a tanh of 60 s, on a
    reference of 0.5 m noise: the strongest candidate within the front's first minute."""
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 600.0, DT)
    w = 12.5 * (1.0 + np.tanh((t - 300.0) / 60.0))
    q = _feed(WeatherPowerBank(BASE, LEVEL_Q), t, w + rng.normal(0.0, 0.5, t.size), 0.5)
    assert np.all(q[t < 120.0] == pytest.approx(BASE**2))  # tanh(−3): 3 cm so far
    top = (BASE * RATE_STEPS[-1]) ** 2
    assert np.all(q[(t > 300.0) & (t < 360.0)] == pytest.approx(top))


def test_hostile_samples_change_nothing_and_a_restart_keeps_what_was_learned() -> None:
    bank = WeatherPowerBank(BASE, LEVEL_Q)
    t = np.arange(0.0, 200.0, DT)
    w = 12.5 * (1.0 + np.tanh((t - 100.0) / 30.0))
    _feed(bank, t, w, 0.3)
    q, weights = bank.q_rate, bank.weights()
    for args in ((math.nan, 1.0, 0.1), (300.0, math.inf, 0.1), (300.0, 1.0, 0.0),
                 (300.0, 1.0, -1.0), (10.0, 1.0, 0.1), (float(t[-1]), 1.0, 0.1)):
        assert bank.update(*args) == q
        assert bank.weights() == weights
    bank.restart()
    assert bank.q_rate == q and bank.weights() == weights
    assert bank.update(500.0, 0.0, 0.1) == q  # the first sample after it starts the states
