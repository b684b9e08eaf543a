"""When to fuse the vehicle barometer: validity, stuck values, the delay window, its learned
noise, ground effect, the gate with Huber weighting, faults, and time-outs.

* **Delay window**: a sample describes the height ``delay_s`` before its time stamp; one
  more than 2 s older than the filter, or 0.5 s newer, is refused (counted as early).
* **Noise** is learned online (:mod:`fusion.noise`): second differences of the barometric
  height minus the IMU's dead-reckoned height (the motion removed), and of the height alone
  (better when the IMU is slow); the smaller of the two, the configured ``noise_m`` the
  prior, kept within ``[min_noise_m, max_noise_m]``.
* **Ground effect and prop wash**: while armed within ``ground_effect_height_m`` of the
  take-off height, the rotor downwash raises the static pressure under the vehicle; PX4
  (``EKF2_GND_EFF_DZ``) and ArduPilot (``EK3_GND_EFF_DZ``) widen the barometer's noise and
  gate there. So do we.
* **Gate**: a sample whose test ratio ν²/(gate²·S) exceeds 1 is rejected; between
  ``huber_sigma`` and the gate it is down-weighted.
* **Faults**: a spike is rejected and forgotten. A *lasting step* the IMU did not see
  (rejections for ``fault_after_s`` that agree with each other) is a barometer FAULT: the
  barometer is held, the height goes on with the IMU and a growing σ, unhealthy after
  ``reject_timeout_s`` or once σ exceeds ``fault_max_std_m``, and the step is never taken
  into the height — unless the evidence says the IMU is the one that is wrong: the
  accelerometer clipped or vibrated beyond its range, or the disagreement *grew* into the
  gate (its first rejected innovation less than twice the gate: the IMU path drifting,
  not a barometer jumping). Then the
  barometer is right and the height is reset to it (a RESET the estimator counts and
  exposes). A fault clears when the barometer comes back: its innovation inside the gate
  *and* farther from the step than the gate (no mere widening of σ lets the step in).
"""

from __future__ import annotations

import math
from enum import IntEnum

from fusion.config import BaroConfig
from fusion.filters.height import Innovation
from fusion.noise import NoiseEstimate, SecondDifferences
from fusion.sources.baro.fusion import huber_noise
from fusion.sources.gate import RejectionStreak
from fusion.sources.status import AidSourceStatus

MAX_AGE_S = 2.0  # a sample older than this (after its delay) is too late to fuse
MAX_EARLY_S = 0.5  # a sample newer than the filter by more than this is refused


class Decision(IntEnum):
    FUSE = 0
    REJECT = 1
    RESET = 2  # the IMU is wrong: the height is reset to the barometer


class BaroState(IntEnum):
    OK = 0
    REJECTING = 1
    FAULT = 2


class BaroControl:
    """Per-sample decisions for the barometer (no filter math)."""

    __slots__ = ("_last_change_t", "_last_value", "cfg", "downweighted", "fault_step",
                 "gradual", "last_sample_t", "n_resets", "noise_imu", "noise_raw",
                 "reset_reason", "state", "status", "streak", "stuck")

    def __init__(self, cfg: BaroConfig) -> None:
        self.cfg = cfg
        self.status = AidSourceStatus()
        self.state = BaroState.OK
        self.streak = RejectionStreak()
        self.fault_step = 0.0  # the step behind the current fault (m)
        self.gradual = False  # the current rejections grew out of the gate (IMU drift)
        self.reset_reason = ""
        self.n_resets = 0
        self.last_sample_t = -math.inf
        self._last_value = math.nan
        self._last_change_t = -math.inf
        self.stuck = False
        self.downweighted = False
        lo, hi = cfg.min_noise_m, cfg.max_noise_m
        prior = min(max(cfg.noise_m, lo), hi)
        self.noise_imu = SecondDifferences(
            NoiseEstimate(prior, cfg.noise_tau_s, lo=lo, hi=hi), max_span_s=2.0)
        self.noise_raw = SecondDifferences(
            NoiseEstimate(prior, cfg.noise_tau_s, lo=lo, hi=hi), max_span_s=2.0)

    # ---------------------------------------------------------------- validity
    def valid(self, t: float, pressure_pa: float) -> bool:
        c = self.cfg
        return c.min_pressure_pa < pressure_pa < c.max_pressure_pa and -1e12 < t < 1e12

    def check_stuck(self, t: float, pressure_pa: float) -> bool:
        """True while the reading has not changed for ``stuck_after_s`` of consecutive
        samples: a pause of the stream longer than that starts the count again — the same
        value before and after a logging gap is not a stuck sensor."""
        if t - self.last_sample_t > self.cfg.stuck_after_s:
            self._last_change_t = t
            self.stuck = False
        if pressure_pa != self._last_value:
            self._last_value = pressure_pa
            self._last_change_t = t
            self.stuck = False
        elif t - self._last_change_t >= self.cfg.stuck_after_s:
            self.stuck = True
        self.last_sample_t = t
        return self.stuck

    def age(self, t_filter: float, t: float) -> float | None:
        """How much older than the filter's time the sample's height is (s); None when it
        is outside the delay window."""
        age = t_filter - (t - self.cfg.delay_s)
        if not -MAX_EARLY_S < age < MAX_AGE_S:
            return None
        return max(age, 0.0)

    # ---------------------------------------------------------------- noise
    def learn(self, t: float, z: float, z_minus_imu: float) -> None:
        """Feed the noise estimators with one sample's height (and minus the IMU's)."""
        if not self.cfg.learn_noise:
            return
        self.noise_imu.add(t, z_minus_imu)
        self.noise_raw.add(t, z)

    def reset_learning(self) -> None:
        """A discontinuity (gap, reset): the next second differences start afresh."""
        self.noise_imu.reset()
        self.noise_raw.reset()

    @property
    def noise_var(self) -> float:
        """The barometer's white-noise variance (m²) as learned so far."""
        if not self.cfg.learn_noise:
            c = self.cfg
            return min(max(c.noise_m, c.min_noise_m), c.max_noise_m) ** 2
        return min(self.noise_imu.est.var, self.noise_raw.est.var)

    def noise_and_gate(self, in_ground_effect: bool) -> tuple[float, float]:
        """(R, gate σ) for the current conditions."""
        c = self.cfg
        r = self.noise_var
        if in_ground_effect:
            return r + c.ground_effect_noise_m**2, c.ground_effect_gate_sigma
        return r, c.gate_sigma

    # ---------------------------------------------------------------- the gate
    def decide(self, t: float, z: float, inn: Innovation, gate: float,
               imu_suspect: bool) -> tuple[Decision, Innovation]:
        """Gate one sample and run the fault logic; returns the decision and the innovation
        to fuse (down-weighted when Huber says so)."""
        st = self.status
        passes = st.record(t, z, inn.r, inn.nu, inn.s, gate)
        self.downweighted = False
        if passes and self.state == BaroState.FAULT:
            # back only when nearer the estimate than the step, by more than the gate
            passes = abs(inn.nu - self.fault_step) > gate * math.sqrt(inn.s)
            st.innovation_rejected = not passes
        if passes:
            self.state = BaroState.OK
            self.streak.clear()
            nis = abs(inn.nu) / math.sqrt(inn.s)
            huber = self.cfg.huber_sigma
            if nis > huber:
                self.downweighted = True
                inn = inn.with_noise(huber_noise(inn.r, nis, huber))
                st.observation_variance = inn.r
            return Decision.FUSE, inn
        st.mark_rejected()
        if self.state == BaroState.OK:
            self.state = BaroState.REJECTING
            self.streak.clear()
            # a disagreement that grew into the gate (its first rejection just outside it)
            # is the IMU path drifting; a step jumps far past it
            self.gradual = abs(inn.nu) < 2.0 * gate * math.sqrt(inn.s)
        self.streak.add(t, inn.nu)
        lasting = (self.streak.duration(t) >= self.cfg.fault_after_s
                   and self.streak.consistent())
        if self.state == BaroState.REJECTING and lasting:
            self.fault_step = self.streak.median()
            self.state = BaroState.FAULT
            if self.gradual:
                self.reset_reason = "the IMU path drifted from the barometer"
                return self._reset(inn)
        if self.state == BaroState.FAULT and imu_suspect:
            self.reset_reason = "the IMU clipped or vibrated beyond its range"
            return self._reset(inn)
        return Decision.REJECT, inn

    def _reset(self, inn: Innovation) -> tuple[Decision, Innovation]:
        """The IMU is the one that is wrong: the barometer's step is real."""
        self.state = BaroState.OK
        self.streak.clear()
        self.n_resets += 1
        return Decision.RESET, inn

    def fused(self, t: float) -> None:
        self.status.mark_fused(t)

    # ---------------------------------------------------------------- health
    @property
    def rejecting_since(self) -> float | None:
        return self.streak.since if self.state != BaroState.OK else None

    def rejected_too_long(self, t: float, height_std: float) -> bool:
        if self.state == BaroState.OK:
            return False
        if self.state == BaroState.FAULT and height_std > self.cfg.fault_max_std_m:
            return True
        return self.streak.duration(t) >= self.cfg.reject_timeout_s

    def timed_out(self, t: float) -> bool:
        """No barometer sample at all for ``timeout_s``."""
        return t - self.last_sample_t > self.cfg.timeout_s
