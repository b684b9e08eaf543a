"""Rest detection: when zero-velocity updates may be fused.

The test runs on the bias-corrected vertical acceleration ``e = a_up − b̂_a`` and the gyro:

* instantaneous: ``|e| < accel_tol + 3σ(b̂_a)`` and ``|ω| < gyro_tol`` (catches the onset
  of motion at once);
* over a window (exponential, time constant ``min_duration_s / 2``): the mean of e within
  ``0.3·accel_tol + 3σ(b̂_a)`` and its standard deviation below ``accel_tol / 2`` (a gentle
  steady acceleration — an elevator — passes the norm test but not this one once the bias
  is known);
* the barometer's climb rate (a level-and-trend filter over ~2 s) consistent with zero: an
  accelerometer cannot tell rest from a steady climb, the barometer can;
* all for ``min_duration_s``.

The tolerances widen with the bias uncertainty, so a large unknown bias (0.3 m/s² is common
on hobby autopilots) does not keep the first rest from being detected, and they tighten
as the zero-velocity updates themselves teach the filter the bias. While disarmed (known
from the autopilot) the vehicle stands on the ground: tolerances three times wider. While
armed the motors run: never at rest. With no arming information (a hand-held sensor, the
paper's experiments) only the still test applies.
"""

from __future__ import annotations

import math

from fusion.config import ZeroVelocityConfig


class RestDetector:
    __slots__ = (
        "_alpha",
        "_gyro_tol2",
        "_mean",
        "_t_prev",
        "_tol",
        "_var",
        "armed",
        "baro_still",
        "cfg",
        "last_zupt_t",
        "still_since",
    )

    def __init__(self, cfg: ZeroVelocityConfig) -> None:
        self.cfg = cfg
        self.armed: bool | None = None
        self.still_since = math.inf
        self.last_zupt_t = -math.inf
        self._tol = cfg.accel_tol_mps2
        self._gyro_tol2 = cfg.gyro_tol_rps**2
        self._mean = 0.0
        self._var = 0.0
        self._t_prev = -math.inf
        self._alpha = 0.02
        self.baro_still = True  # the barometer's climb rate is consistent with rest

    def set_armed(self, armed: bool) -> None:
        self.armed = armed
        widen = 3.0 if (armed is False and self.cfg.disarmed_is_rest) else 1.0
        self._tol = self.cfg.accel_tol_mps2 * widen
        self._gyro_tol2 = (self.cfg.gyro_tol_rps * widen) ** 2
        if armed:
            self.still_since = math.inf

    def sample(self, t: float, e: float, gyro_norm2: float, bias_std: float) -> bool:
        """Feed one IMU sample (e: bias-corrected vertical acceleration); True when a
        zero-velocity update is due now."""
        dt = t - self._t_prev
        self._t_prev = t
        if 0.0 < dt < 0.1:
            self._alpha = min(1.0, 2.0 * dt / self.cfg.min_duration_s)
        a = self._alpha
        d = e - self._mean
        self._mean += a * d
        self._var += a * (d * d - self._var)
        if self.armed or not self.cfg.enabled:
            return False
        tol = self._tol
        widen = 3.0 * bias_std
        if (
            self.baro_still
            and -tol - widen < e < tol + widen
            and gyro_norm2 < self._gyro_tol2
            and abs(self._mean) < 0.3 * tol + widen
            and self._var < 0.25 * tol * tol
        ):
            if self.still_since == math.inf:
                self.still_since = t
            if t - self.still_since >= self.cfg.min_duration_s and (
                t - self.last_zupt_t >= self.cfg.interval_s
            ):
                self.last_zupt_t = t
                return True
            return False
        self.still_since = math.inf
        return False

    def at_rest(self, t: float) -> bool:
        return t - self.still_since >= self.cfg.min_duration_s
