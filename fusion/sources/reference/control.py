"""When and how to use the reference barometer.

* Time: samples arrive over a radio on the ground station's own clock. The driver maps
  their *arrival* onto the vehicle clock; here the configured latency is removed
  (``t − latency_s``) and samples out of order are skipped and counted. The weather filter
  is smooth, so the correction is evaluated at each vehicle-baro sample's own time.
* Dropouts: the correction is held (extrapolated along its trend, uncertainty growing by
  ``hold_growth_m_per_sqrt_s``) — state LOST after ``timeout_s``; after ``max_hold_s`` the
  reference is DROPPED: the correction freezes and the filter's baro-drift state takes
  over (its noise switches to the no-reference level).
* Regained: the first correction after a loss may differ from the held one by what the
  weather did meanwhile; the estimator moves that difference into the baro-drift state so
  that the height does not step.
"""

from __future__ import annotations

import math

from fusion.atmosphere import hypsometric_scale
from fusion.config import ReferenceConfig
from fusion.sources.reference.fusion import WeatherTrend, apparent_height, trend_process_noise


class ReferenceState:
    NONE = "none"  # never heard
    ACTIVE = "active"
    LOST = "lost"  # stale, held
    DROPPED = "dropped"  # stale too long: not used


class ReferenceControl:
    __slots__ = (
        "_frozen",
        "_interval",
        "_p0",
        "_scale",
        "cfg",
        "last_t",
        "n_invalid",
        "n_out_of_order",
        "n_used",
        "temperature_c",
        "trend",
    )

    def __init__(self, cfg: ReferenceConfig) -> None:
        self.cfg = cfg
        self.trend: WeatherTrend | None = None
        self._p0 = math.nan
        self._scale = hypsometric_scale(15.0)
        self._interval = 0.1
        self._frozen: tuple[float, float] | None = None
        self.last_t = -math.inf
        self.temperature_c: float | None = None
        self.n_used = 0
        self.n_invalid = 0
        self.n_out_of_order = 0

    def add(self, t_arrival: float, pressure_pa: float, temperature_c: float | None) -> bool:
        """Take one reference sample (time on the vehicle clock, at arrival)."""
        if not (10000.0 < pressure_pa < 120000.0 and -1e12 < t_arrival < 1e12):
            self.n_invalid += 1
            return False
        t = t_arrival - self.cfg.latency_s
        if t <= self.last_t:
            self.n_out_of_order += 1
            return False
        if temperature_c is not None and math.isfinite(temperature_c):
            self.temperature_c = temperature_c
        if self.trend is None:
            self._p0 = pressure_pa
            if self.temperature_c is not None:
                self._scale = hypsometric_scale(self.temperature_c)
            sigma = max(self.cfg.noise_m, 1e-3)
            q = trend_process_noise(sigma, self._interval, self.cfg.lowpass_tau_s)
            self.trend = WeatherTrend(t, 0.0, sigma * sigma, q)
        else:
            dt = t - self.last_t
            if dt < 5.0:
                self._interval += 0.05 * (dt - self._interval)
                self.trend.q = trend_process_noise(
                    max(self.cfg.noise_m, 1e-3), self._interval, self.cfg.lowpass_tau_s
                )
            self.trend.update(t, apparent_height(pressure_pa, self._p0, self._scale))
        self.last_t = t
        self._frozen = None
        self.n_used += 1
        return True

    def state(self, t: float) -> str:
        if self.trend is None:
            return ReferenceState.NONE
        age = t - self.last_t
        if age <= self.cfg.timeout_s:
            return ReferenceState.ACTIVE
        if age <= self.cfg.max_hold_s:
            return ReferenceState.LOST
        return ReferenceState.DROPPED

    def correction(self, t: float, scale_m: float) -> tuple[float, float]:
        """(c, var c): weather's apparent height at vehicle time t, in metres at the
        vehicle's height scale ``scale_m``; (0, 0) before the first sample."""
        if self.trend is None:
            return 0.0, 0.0
        ratio = scale_m / self._scale
        age = t - self.last_t
        cfg = self.cfg
        if age > cfg.max_hold_s:
            if self._frozen is None:
                self._frozen = self.trend.predicted(self.last_t + cfg.max_hold_s)
            c, var = self._frozen
        else:
            c, var = self.trend.predicted(max(t, self.last_t))
            if age > cfg.timeout_s:
                var += cfg.hold_growth_m_per_sqrt_s**2 * (age - cfg.timeout_s)
        return c * ratio, var * ratio * ratio
