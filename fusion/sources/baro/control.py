"""When to fuse the barometer: validity, stuck values, gating with a fault counter and
re-acquisition, ground effect, time-outs, and which temperature scales the height.

Re-acquisition: a *spike* is rejected and forgotten; a *lasting step* (rejections for
``reacquire_after_s`` whose innovations agree with each other) is a real change the filter
must follow, so the controller asks for a reset: the estimator then opens the height
variance by the step and fuses normally (flag BARO_RESET).

Ground effect and prop wash: while armed within ``ground_effect_height_m`` of the take-off
height, the rotor downwash raises the static pressure under the vehicle (the barometer
reads low by up to ~0.5 m); PX4 (``EKF2_GND_EFF_DZ``) and ArduPilot (``EK3_GND_EFF_DZ``)
widen the barometer's noise and gate there. So do we.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fusion.config import BaroConfig


class Decision:
    FUSE = 0
    REJECT = 1
    RESET = 2


@dataclass(slots=True)
class TemperatureChoice:
    """The air temperature that scales barometric height, and where it came from."""

    value_c: float = 15.0
    source: str = "ISA 15 °C (no temperature known)"
    rank: int = 0  # 3 reference, 2 configured, 1 standard atmosphere at the pressure, 0 ISA

    def offer(self, value_c: float | None, rank: int, source: str) -> None:
        if value_c is None or not math.isfinite(value_c) or not -60.0 < value_c < 70.0:
            return
        if rank > self.rank:
            self.value_c, self.rank, self.source = value_c, rank, source
        elif rank == self.rank and rank == 3:
            # the reference's air temperature: follow it slowly (weather time scale)
            self.value_c += 0.001 * (value_c - self.value_c)


class BaroControl:
    """Per-sample decisions for the barometer. Pure bookkeeping, no filter math."""

    __slots__ = (
        "_last_change_t",
        "_last_value",
        "_streak",
        "_streak_start",
        "cfg",
        "last_fused_t",
        "last_sample_t",
        "last_step",
        "rejecting_since",
        "stuck",
    )

    def __init__(self, cfg: BaroConfig) -> None:
        self.cfg = cfg
        self.last_fused_t = -math.inf
        self.last_sample_t = -math.inf
        self.rejecting_since: float | None = None
        self._streak: list[float] = []
        self._streak_start = 0.0
        self._last_value = math.nan
        self._last_change_t = -math.inf
        self.stuck = False
        self.last_step = 0.0  # size of the step behind the last RESET (m)

    def valid(self, pressure_pa: float) -> bool:
        c = self.cfg
        return c.min_pressure_pa < pressure_pa < c.max_pressure_pa  # False for NaN too

    def check_stuck(self, t: float, pressure_pa: float) -> bool:
        """True while the reading has not changed for ``stuck_after_s``."""
        if pressure_pa != self._last_value:
            self._last_value = pressure_pa
            self._last_change_t = t
            self.stuck = False
        elif t - self._last_change_t >= self.cfg.stuck_after_s:
            self.stuck = True
        self.last_sample_t = t
        return self.stuck

    def noise_and_gate(self, in_ground_effect: bool) -> tuple[float, float]:
        """(R, gate σ) for the current conditions."""
        c = self.cfg
        r = max(c.noise_m, 1e-3) ** 2
        if in_ground_effect:
            return r + c.ground_effect_noise_m**2, c.ground_effect_gate_sigma
        return r, c.gate_sigma

    def decide(self, t: float, nu: float, nis: float, gate: float) -> int:
        """Gate one sample; track the rejection streak; ask for a reset on a lasting step."""
        if nis <= gate:
            self.rejecting_since = None
            self._streak.clear()
            self.last_fused_t = t
            return Decision.FUSE
        if self.rejecting_since is None:
            self.rejecting_since = t
            self._streak.clear()
        self._streak.append(nu)
        if t - self.rejecting_since >= self.cfg.reacquire_after_s and self._consistent():
            self.last_step = self._median()
            self.rejecting_since = None
            self._streak.clear()
            self.last_fused_t = t
            return Decision.RESET
        return Decision.REJECT

    def _consistent(self) -> bool:
        """Innovations of the streak agree: same sign and spread small against the mean."""
        s = self._streak
        if len(s) < 5:
            return False
        mean = sum(s) / len(s)
        if any((v > 0) != (mean > 0) for v in s):
            return False
        var = sum((v - mean) ** 2 for v in s) / (len(s) - 1)
        return math.sqrt(var) < 0.5 * abs(mean)

    def _median(self) -> float:
        """Median innovation of the current streak (the size of the step)."""
        s = sorted(self._streak)
        return s[len(s) // 2] if s else 0.0

    def rejected_too_long(self, t: float) -> bool:
        return (
            self.rejecting_since is not None
            and t - self.rejecting_since >= self.cfg.reject_timeout_s
        )

    def timed_out(self, t: float) -> bool:
        """No barometer sample at all for ``timeout_s``."""
        return t - self.last_sample_t > self.cfg.timeout_s
