"""The weather's power, learned from the reference barometer by a bank of filters.

The height filter models the weather as a level with a rate (an integrated random walk,
:mod:`fusion.filters.height`): its rate changes with a random walk of σ_ẇ per √s. A fixed
σ_ẇ cannot serve both calm air (a few hPa an hour: a tight σ_ẇ lets a reference as noisy as
the vehicle's barometer smooth its noise away) and a squall line (±300 Pa within minutes:
the tight σ_ẇ calls it impossible, and the filter puts the front into the height, the
barometer's drift or the GNSS datum instead). The reference barometer sees the weather
alone, so its own series says which σ_ẇ holds (multiple-model adaptive estimation,
Magill 1965; Maybeck, *Stochastic Models, Estimation and Control* vol. 2, §10.8):

* one small Kalman filter per candidate σ_ẇ,ₖ on the reference's apparent height
  ``y = w + r + n`` — a level (its random walk: the weather's and the reference offset's)
  with a rate (σ_ẇ,ₖ), ``n`` the reference's learned white noise;
* each filter's log-likelihood of the reference's innovations,
  ``ℓₖ ← φ·ℓₖ − ½(ln 2πSₖ + νₖ²/Sₖ)``, forgetting with ``φ = e^{−Δt/τ}`` so that the
  bank follows the weather as it changes (``τ`` = :data:`FORGET_S`);
* the posterior ``pₖ ∝ πₖ·e^{ℓₖ}`` (prior πₖ favours the calm default); the height
  filter uses the σ_ẇ² of the most probable candidate — the configured one until the
  reference's own series makes another more probable.

A sample the reference's control refused is not fed; a re-learnt reference offset (a
step) restarts the filters' states and keeps what they learned.
"""

from __future__ import annotations

import math

FORGET_S = 120.0
"""Time constant of the bank's forgetting (s): a front lasts minutes."""

RATE_STEPS = (1.0, 5.0, 25.0, 125.0)
"""The candidates, multiples of the configured σ_ẇ (3e-5 m/s/√s by default: up to
3.75e-3, a rate change of 0.04 m/s in two minutes)."""

BURN_IN_S = 10.0
"""After a (re)start the filters first learn the level and the rate (from a wide prior,
:data:`RATE_PRIOR_STD_MPS`): their likelihoods count only after this long, so that the
bank compares how the weather's rate *changes*, not how far it was from zero."""

RATE_PRIOR_STD_MPS = 0.1
"""The bank's prior σ of the weather's rate at a (re)start (0.1 m/s ≈ 4 hPa/min)."""

PRIOR = (0.55, 0.2, 0.15, 0.1)
"""Prior weights of the candidates: calm air is the common case."""


class WeatherPowerBank:
    """σ_ẇ² learned from the reference's apparent heights (module docstring)."""

    __slots__ = ("_ll", "_log_prior", "_p", "_q", "_q_level", "_t", "_t0", "_x", "q_rate")

    def __init__(self, rate_std: float, level_var_per_s: float) -> None:
        base = rate_std * rate_std
        self._q = [base * k * k for k in RATE_STEPS]
        self._log_prior = [math.log(p) for p in PRIOR]
        self._q_level = level_var_per_s
        self._ll = [0.0] * len(self._q)
        self._x: list[list[float]] = []
        self._p: list[list[float]] = []
        self._t = self._t0 = math.nan
        self.q_rate = base
        self.restart()

    def restart(self) -> None:
        """Forget the states (a step of the reference's offset), keep the likelihoods."""
        self._x = [[math.nan, 0.0] for _ in self._q]
        self._p = [[0.0, 0.0, 0.0] for _ in self._q]  # P00, P01, P11
        self._t = math.nan

    def _scores(self) -> list[float]:
        """The candidates' log posterior, up to a constant."""
        return [lp + ll for lp, ll in zip(self._log_prior, self._ll, strict=True)]

    def weights(self) -> list[float]:
        """The candidates' posterior weights."""
        score = self._scores()
        top = max(score)
        e = [math.exp(v - top) for v in score]
        total = sum(e)
        return [v / total for v in e]

    def update(self, t: float, y: float, noise_var: float) -> float:
        """One reference height ``y`` (m) at ``t`` with the reference's white-noise
        variance. Returns σ_ẇ²."""
        if not (math.isfinite(t) and -1e6 < y < 1e6 and noise_var > 0.0):
            return self.q_rate
        dt = t - self._t
        if not dt > 0.0:  # the first sample (NaN), or one out of order
            if math.isnan(self._t):
                for x, p in zip(self._x, self._p, strict=True):
                    x[0], x[1] = y, 0.0
                    p[0], p[1], p[2] = noise_var, 0.0, RATE_PRIOR_STD_MPS**2
                self._t = self._t0 = t
            return self.q_rate
        self._t = t
        learning = t - self._t0 >= BURN_IN_S
        forget = math.exp(-dt / FORGET_S)
        ql = self._q_level * dt
        d2, d3 = dt * dt / 2.0, dt * dt * dt / 3.0
        for k, q in enumerate(self._q):
            x, p = self._x[k], self._p[k]
            # predict: level += rate·dt; P ← F P Fᵀ + Q
            p00 = p[0] + 2.0 * dt * p[1] + dt * dt * p[2] + ql + q * d3
            p01 = p[1] + dt * p[2] + q * d2
            p11 = p[2] + q * dt
            lvl = x[0] + dt * x[1]
            s = p00 + noise_var
            nu = y - lvl
            if learning:
                self._ll[k] = forget * self._ll[k] - 0.5 * (math.log(2.0 * math.pi * s)
                                                            + nu * nu / s)
            k0, k1 = p00 / s, p01 / s
            x[0] = lvl + k0 * nu
            x[1] += k1 * nu
            p[0] = p00 - k0 * p00
            p[1] = p01 - k0 * p01
            p[2] = p11 - k1 * p01
        score = self._scores()
        self.q_rate = self._q[score.index(max(score))]
        return self.q_rate
