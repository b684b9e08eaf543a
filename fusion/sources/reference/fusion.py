"""Weather model of the reference barometer: a level-and-trend Kalman filter.

The reference sits still, so its apparent height ``y = s·ln(P_ref,0 / P_ref)`` is weather
alone (s: hypsometric scale at a nominal temperature). Weather moves on time scales of
minutes, so y is low-passed with a local linear trend model::

    state [c, ċ],  c' = ċ,  ċ' = w,  w white with PSD q;   y = c + n,  n ~ N(0, r)

whose steady-state bandwidth is ω = (q / r_c)^{1/4} (r_c = r·Δt the measurement PSD). We
pick q from the requested time constant τ = 1/ω: q = r_c / τ⁴. Unlike a first-order
low-pass, this follows a steady pressure drift (the paper's +190 Pa/h) without lag.
"""

from __future__ import annotations

import math


class WeatherTrend:
    """Level + trend filter in metres of apparent reference height (plain floats)."""

    __slots__ = ("c", "cd", "p00", "p01", "p11", "q", "r", "t")

    def __init__(self, t: float, y: float, r: float, q: float) -> None:
        self.t = t
        self.c, self.cd = y, 0.0
        self.r, self.q = r, q
        self.p00, self.p01, self.p11 = r, 0.0, (0.01) ** 2  # trend prior: 1 cm/s

    def predicted(self, t: float) -> tuple[float, float]:
        """(c, var c) at time t ≥ self.t, without changing the state."""
        dt = max(0.0, t - self.t)
        q = self.q
        c = self.c + self.cd * dt
        var = self.p00 + 2.0 * dt * self.p01 + dt * dt * self.p11 + q * dt**3 / 3.0
        return c, var

    def update(self, t: float, y: float) -> float:
        """Predict to t and fuse y; returns the innovation."""
        dt = max(0.0, t - self.t)
        q = self.q
        p00 = self.p00 + 2.0 * dt * self.p01 + dt * dt * self.p11 + q * dt**3 / 3.0
        p01 = self.p01 + dt * self.p11 + q * dt * dt / 2.0
        p11 = self.p11 + q * dt
        c = self.c + self.cd * dt
        s = p00 + self.r
        k0, k1 = p00 / s, p01 / s
        nu = y - c
        self.c = c + k0 * nu
        self.cd += k1 * nu
        self.p00 = p00 - k0 * p00
        self.p01 = p01 - k0 * p01
        self.p11 = p11 - k1 * p01
        self.t = t
        return nu


def trend_process_noise(noise_m: float, interval_s: float, tau_s: float) -> float:
    """q for a level-trend filter with time constant ``tau_s`` (see module docstring)."""
    rc = noise_m * noise_m * max(interval_s, 1e-3)
    return rc / tau_s**4


def apparent_height(pressure_pa: float, p0_pa: float, scale_m: float) -> float:
    """s·ln(P₀/P): the reference's apparent height change (weather) in metres."""
    return scale_m * math.log(p0_pa / pressure_pa)
