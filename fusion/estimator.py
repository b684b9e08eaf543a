"""The default height estimator: per-source samples in, estimates out.

The estimator owns the default :class:`~fusion.filters.height.HeightFilter` and the
measurement sources (barometer, reference barometer, zero velocity). Per IMU sample (the
hot path, plain floats):

1. calibrate the specific force, ``f = (y − b) / k`` (:mod:`fusion.imu_model`);
2. vertical acceleration, the paper's eq. 1 (:func:`fusion.frames.vertical_accel_up`);
3. vibration: ``σ²_vib ≈ E[(a_k − 2a_{k−1} + a_{k−2})²] / 6`` (second differences remove
   the motion), and the inclination error's share ``σ_θ²·E[|f_h|²]`` (the paper: attitude
   error enters linearly only under horizontal acceleration),
   which sets the accelerometer noise of the next covariance propagation;
4. rest detection → zero-velocity updates; propagate the mean.

Barometer samples become heights (hypsometric with the best temperature known, or the
paper's eq. 5), minus the reference's weather correction when a reference is heard, and
are gated, down-weighted or fused by :mod:`fusion.sources.baro.control`.

Time: every ``t`` is on the vehicle clock. Non-finite values, backward or repeated
timestamps and implausible pressures are skipped and counted in :attr:`stats`. The driver
owns the vehicle clock (reboots, jumps) and hands over one continuous time.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from fusion.atmosphere import G0, hypsometric_scale, isa_temperature_c, local_gravity
from fusion.config import EstimatorConfig
from fusion.filters.height import HeightFilter, HeightNoise
from fusion.frames import down_row_from_euler, down_row_from_quaternion
from fusion.samples import Estimate, Health
from fusion.smoother import EpochRecorder, smooth_track
from fusion.sources.baro.control import BaroControl, Decision, TemperatureChoice
from fusion.sources.baro.fusion import (
    baro_hvec,
    huber_noise,
    normalised_innovation,
    pressure_height,
)
from fusion.sources.reference.control import ReferenceControl, ReferenceState
from fusion.sources.reference.fusion import WeatherTrend, trend_process_noise
from fusion.sources.zero_velocity.control import RestDetector
from fusion.sources.zero_velocity.fusion import ZUPT_HVEC, zupt_noise

_INITIALISED = int(Health.INITIALISED)
_CONVERGED = int(Health.CONVERGED)
_IMU_TIMEOUT = int(Health.IMU_TIMEOUT)
_BARO_TIMEOUT = int(Health.BARO_TIMEOUT)
_BARO_REJECTING = int(Health.BARO_REJECTING)
_BARO_REJECTED_TOO_LONG = int(Health.BARO_REJECTED_TOO_LONG)
_REFERENCE_ACTIVE = int(Health.REFERENCE_ACTIVE)
_REFERENCE_LOST = int(Health.REFERENCE_LOST)
_AT_REST = int(Health.AT_REST)
_GROUND_EFFECT = int(Health.GROUND_EFFECT)
_BARO_RESET = int(Health.BARO_RESET)

_ACC_LIMIT = 2000.0  # m/s²: beyond any MEMS range; also rejects NaN/inf by comparison
_GYRO_LIMIT = 100.0  # rad/s
_HUBER_K = 3.0
_ZUPT_GATE2 = 9.0  # 3σ χ² gate on the zero-velocity innovation ...
_ZUPT_MIN_SPEED = 0.05  # m/s: ... that rejects only a real speed
_BARO_RATE_TAU_S = 2.0  # time constant of the barometer's climb-rate estimate
_BARO_RATE_TOL = 0.05  # m/s: a climb rate the rest test tolerates beyond 3σ
_MIN_NOISE = 1e-3  # m: configured noises below this are taken as this (no zero variances)


@dataclass(slots=True)
class EstimatorStats:
    imu_used: int = 0
    imu_nonfinite: int = 0
    imu_backwards: int = 0
    imu_no_attitude: int = 0
    imu_gaps: int = 0
    attitude_used: int = 0
    attitude_invalid: int = 0
    baro_used: int = 0
    baro_rejected: int = 0
    baro_downweighted: int = 0
    baro_invalid: int = 0
    baro_stuck: int = 0
    baro_early: int = 0
    baro_resets: int = 0
    reference_used: int = 0
    reference_invalid: int = 0
    reference_out_of_order: int = 0
    reference_regained: int = 0
    zupt_updates: int = 0
    zupt_rejected: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class Estimator:
    """The default height estimator (see the module docstring)."""

    def __init__(self, config: EstimatorConfig | None = None, record: bool = False) -> None:
        self.config = cfg = config or EstimatorConfig()
        cal = cfg.calibration
        if cal is not None:
            self.gravity = cal.gravity
            self._bias = cal.bias
            self._gain_inv = tuple(1.0 / k for k in cal.gain)
            self.calibration_source = cal.source
        else:
            self.gravity = local_gravity(cfg.site.latitude_deg, cfg.site.altitude_m)
            self._bias = (0.0, 0.0, 0.0)
            self._gain_inv = (1.0, 1.0, 1.0)
            self.calibration_source = "none (raw accelerometer)"
        self.gravity_source = (
            "calibration"
            if cal is not None
            else ("WGS-84 at site" if self.gravity != G0 else "standard 9.80665")
        )
        fc0 = cfg.filter
        self._bias_std0 = (
            fc0.accel_bias_calibrated_std_mps2 if cal is not None else fc0.accel_bias_init_std_mps2
        )
        self.stats = EstimatorStats()
        self.baro_ctl = BaroControl(cfg.baro)
        self.ref_ctl = ReferenceControl(cfg.reference)
        self.rest = RestDetector(cfg.zero_velocity)
        self.temperature = TemperatureChoice()
        if cfg.site.air_temperature_c is not None:
            self.temperature.offer(cfg.site.air_temperature_c, 2, "configured air temperature")
        self.filter: HeightFilter | None = None
        self._recorder = EpochRecorder() if record else None
        self._rec_t: list[float] = []
        self._rec_h: list[float] = []
        self._rec_v: list[float] = []
        # time and attitude
        self.t = -math.inf
        self._t_init = math.nan
        self._row: tuple[float, float, float] | None = None
        self._tilt_acc = 0.0  # Σ |Δ down row (x, y)|² since the last propagation
        self._last_imu_t = -math.inf
        # vibration
        self._a_prev = math.nan
        self._a_prev2 = math.nan
        self._fh2 = 0.0
        self._vib_var = 0.0
        self._vib_alpha = 0.0
        self._imu_dt = 0.005
        # barometer
        self._p0 = math.nan
        self._baro_h = math.nan
        self._ref_corr = 0.0
        self._innovation = 0.0
        self._ref_state = ReferenceState.NONE
        self._ground_h = 0.0
        self._armed: bool | None = None
        self._datum = 0.0
        self._reset_flag_until = -math.inf
        self._accel_up = 0.0
        self._baro_trend: WeatherTrend | None = None
        self._converged_latch = False

    # ================================================================ inputs
    def attitude(self, t: float, roll: float, pitch: float, yaw: float = 0.0) -> bool:
        if not (-7.0 < roll < 7.0 and -7.0 < pitch < 7.0):
            self.stats.attitude_invalid += 1
            return False
        self._set_row(down_row_from_euler(roll, pitch))
        return True

    def attitude_quaternion(self, t: float, w: float, x: float, y: float, z: float) -> bool:
        try:
            row = down_row_from_quaternion(w, x, y, z)
        except ValueError:
            self.stats.attitude_invalid += 1
            return False
        if not all(math.isfinite(v) for v in row):
            self.stats.attitude_invalid += 1
            return False
        self._set_row(row)
        return True

    def _set_row(self, row: tuple[float, float, float]) -> None:
        old = self._row
        if old is not None:
            dx, dy = row[0] - old[0], row[1] - old[1]
            self._tilt_acc += dx * dx + dy * dy
        self._row = row
        self.stats.attitude_used += 1

    def set_armed(self, t: float, armed: bool) -> None:
        if armed and not self._armed and self.filter is not None:
            self._ground_h = self.filter.h  # take-off height: the ground-effect zone
        self._armed = armed
        self.rest.set_armed(armed)

    def set_datum(self, height_m: float) -> None:
        """Shift our zero so that the current height reads ``height_m``."""
        if self.filter is None:
            self._datum = height_m
        else:
            self._datum = height_m - self.filter.h

    # ---------------------------------------------------------------- IMU: the hot path
    def imu(
        self,
        t: float,
        ax: float,
        ay: float,
        az: float,
        gx: float = 0.0,
        gy: float = 0.0,
        gz: float = 0.0,
    ) -> bool:
        L = _ACC_LIMIT
        if not (
            -L < ax < L
            and -L < ay < L
            and -L < az < L
            and -_GYRO_LIMIT < gx < _GYRO_LIMIT
            and -_GYRO_LIMIT < gy < _GYRO_LIMIT
            and -_GYRO_LIMIT < gz < _GYRO_LIMIT
            and -1e12 < t < 1e12
        ):
            self.stats.imu_nonfinite += 1
            return False
        dt = t - self.t
        if dt <= 0.0:
            self.stats.imu_backwards += 1
            return False
        row = self._row
        if row is None:
            self.stats.imu_no_attitude += 1
            self.t = t
            return False
        b, k = self._bias, self._gain_inv
        fx, fy, fz = (ax - b[0]) * k[0], (ay - b[1]) * k[1], (az - b[2]) * k[2]
        g = self.gravity
        f_down = row[0] * fx + row[1] * fy + row[2] * fz
        a_up = -(f_down + g)
        self._accel_up = a_up
        self.t = t
        self._last_imu_t = t
        self.stats.imu_used += 1
        # vibration: second differences cancel the (smooth) motion, keep the noise
        a1, a2 = self._a_prev, self._a_prev2
        self._a_prev2 = a1
        self._a_prev = a_up
        alpha = self._vib_alpha
        if a2 == a2:  # not NaN
            d = a_up - 2.0 * a1 + a2
            self._vib_var += alpha * (d * d / 6.0 - self._vib_var)
        # horizontal specific force: an inclination error θ leaks θ·|f_h| into a_up
        self._fh2 += alpha * (fx * fx + fy * fy + fz * fz - f_down * f_down - self._fh2)
        flt = self.filter
        if flt is None:
            self._imu_dt = min(max(dt, 1e-4), 0.05)
            self._vib_alpha = min(1.0, self._imu_dt / self.config.filter.vibration_tau_s)
            return True
        rec = self._recorder
        if rec is not None and rec.open:
            rec.posterior(flt)
        if dt > self.config.filter.max_imu_gap_s:
            # a gap: coast without the (unknown) acceleration, and open the uncertainty by
            # what an acceleration up to gap_accel_mps2 could have done meanwhile
            self.stats.imu_gaps += 1
            flt.predict(dt, flt.ba)
            self._inject(1, (self.config.filter.gap_accel_mps2 * dt) ** 2)
            self._inject(0, (0.5 * self.config.filter.gap_accel_mps2 * dt * dt) ** 2)
            self.rest.still_since = math.inf
        else:
            self._imu_dt += 0.01 * (dt - self._imu_dt)
            flt.predict(dt, a_up)
        # rest detection
        pb = flt.p[10]
        if self.rest.sample(
            t, a_up - flt.ba, gx * gx + gy * gy + gz * gz, math.sqrt(pb) if pb > 0.0 else 0.0
        ):
            self._propagate_noise()
            r = zupt_noise(self.config.zero_velocity.noise_mps)
            nu, hph = flt.innovation(ZUPT_HVEC, 0.0)
            if nu * nu > _ZUPT_GATE2 * (hph + r) and abs(nu) > _ZUPT_MIN_SPEED:
                # still, but the filter sees it moving (a steady climb): not at rest. A few
                # cm/s of disagreement is the filter's own velocity error: fused.
                self.stats.zupt_rejected += 1
                self.rest.still_since = math.inf
            else:
                flt.update(ZUPT_HVEC, 0.0, r)
                self.stats.zupt_updates += 1
        if rec is not None:
            self._rec_t.append(t)
            self._rec_h.append(flt.h)
            self._rec_v.append(flt.v)
            rec.sample(flt)
        return True

    def _inject(self, index: int, var: float) -> None:
        """Extra uncertainty on one state (a reset, a gap), also for the smoother."""
        flt = self.filter
        assert flt is not None
        if flt._tau > 0.0:
            self._propagate_noise()  # the injection belongs to a closed interval's prior
        flt.add_variance(index, var)
        if self._recorder is not None:
            self._recorder.injected(index, var)

    # ---------------------------------------------------------------- noise
    def _noise(self) -> HeightNoise:
        fc = self.config.filter
        sa2 = fc.accel_noise_mps2**2 + fc.tilt_error_std_rad**2 * self._fh2
        if fc.adapt_vibration:
            sa2 += fc.vibration_scale * self._vib_var
        ref_on = self._ref_state in (ReferenceState.ACTIVE, ReferenceState.LOST)
        return HeightNoise(
            q_accel=sa2 * self._imu_dt,
            q_bias=fc.accel_bias_instability_mps2**2,
            q_baro=(
                fc.baro_drift_with_reference_m_per_sqrt_s if ref_on else fc.baro_drift_m_per_sqrt_s
            )
            ** 2,
            baro_bias_tau=fc.baro_bias_tau_s,
        )

    def _propagate_noise(self) -> None:
        """Propagate the covariance so far with the noise that held over it, then set the
        noise for the next interval (it may change only at these points)."""
        flt = self.filter
        assert flt is not None
        tau = flt._tau
        flt.flush()
        if self._tilt_acc > 0.0:
            # the vertical share of the body-frame bias changes as the vehicle tilts
            sb = self._bias_std0
            flt.add_variance(2, min(self._tilt_acc, 0.5) * sb * sb)
            self._tilt_acc = 0.0
        if self._recorder is not None and tau > 0.0:
            self._recorder.prior(flt, tau)
        flt.noise = self._noise()

    # ---------------------------------------------------------------- barometer
    def baro(self, t: float, pressure_pa: float, temperature_c: float | None = None) -> bool:
        ctl = self.baro_ctl
        if not ctl.valid(pressure_pa) or not -1e12 < t < 1e12:
            self.stats.baro_invalid += 1
            return False
        if ctl.check_stuck(t, pressure_pa):
            self.stats.baro_stuck += 1
            return False
        if self.filter is None:
            return self._initialise(t, pressure_pa, temperature_c)
        delay = self.t - (t - self.config.baro.delay_s)
        if not -0.5 < delay < 2.0:
            self.stats.baro_early += 1
            return False
        self._ref_update_state(t)
        scale_t = self.temperature.value_c
        formula = self.config.baro.formula
        h_baro = pressure_height(pressure_pa, self._p0, scale_t, formula)
        self._baro_h = h_baro
        corr, corr_var = (0.0, 0.0)
        if self._ref_state != ReferenceState.NONE:
            corr, corr_var = self.ref_ctl.correction(t, hypsometric_scale(scale_t))
        self._ref_corr = corr
        z = h_baro - corr
        self._update_baro_rate(t, z)
        flt = self.filter
        self._propagate_noise()
        in_ge = (
            bool(self._armed) and (flt.h - self._ground_h) < self.config.baro.ground_effect_height_m
        )
        r, gate = ctl.noise_and_gate(in_ge)
        r += corr_var
        hvec = baro_hvec(max(delay, 0.0))
        nu, hph = flt.innovation(hvec, z)
        self._innovation = nu
        nis = normalised_innovation(nu, hph, r)
        decision = ctl.decide(t, nu, nis, gate)
        if decision == Decision.REJECT:
            self.stats.baro_rejected += 1
            return False
        if decision == Decision.RESET:
            # a lasting step: open the height up to it, then fuse
            self.stats.baro_resets += 1
            self._inject(0, ctl.last_step**2)
            self._reset_flag_until = t + 5.0
        elif nis > _HUBER_K:
            self.stats.baro_downweighted += 1
            r = huber_noise(r, nis, _HUBER_K)
        flt.update(hvec, z, r)
        self.stats.baro_used += 1
        return True

    def _update_baro_rate(self, t: float, z: float) -> None:
        """The barometer's own climb rate (level-trend over ~2 s) tells the rest detector
        whether a still accelerometer means rest or a steady climb."""
        sigma = max(self.config.baro.noise_m, _MIN_NOISE)
        bt = self._baro_trend
        if bt is None or t - bt.t > 5.0:
            q = trend_process_noise(sigma, 0.02, _BARO_RATE_TAU_S)
            self._baro_trend = WeatherTrend(t, z, sigma * sigma, q)
            self.rest.baro_still = True
            return
        bt.q = trend_process_noise(sigma, max(t - bt.t, 1e-3), _BARO_RATE_TAU_S)
        bt.update(t, z)
        self.rest.baro_still = abs(bt.cd) < 3.0 * math.sqrt(bt.p11) + _BARO_RATE_TOL

    def _initialise(self, t: float, pressure_pa: float, _temperature_c: float | None) -> bool:
        if self._row is None or self.t == -math.inf:
            self.stats.baro_early += 1
            return False
        fc = self.config.filter
        self.temperature.offer(
            isa_temperature_c(pressure_pa), 1, "standard atmosphere at the pressure altitude"
        )
        self._p0 = pressure_pa
        self._baro_h = 0.0
        self._ref_update_state(t)
        self.filter = HeightFilter(
            self._noise(),
            x0=(0.0, 0.0, 0.0, 0.0),
            # the datum is the vehicle's height now: h₀ = 0 (σ init_height_std_m); the first
            # reading's noise is an offset of the barometer, so it goes into b_p
            p0_diag=(
                fc.init_height_std_m**2,
                fc.init_vz_std_mps**2,
                self._bias_std0**2,
                self.config.baro.noise_m**2 + fc.init_baro_bias_std_m**2,
            ),
        )
        self._t_init = t
        self.baro_ctl.last_fused_t = t
        return True

    # ---------------------------------------------------------------- reference
    def reference(self, t: float, pressure_pa: float, temperature_c: float | None = None) -> bool:
        if not self.config.reference.enabled:
            return False
        ctl = self.ref_ctl
        before = ctl.state(t - self.config.reference.latency_s)
        held = None
        if before in (ReferenceState.LOST, ReferenceState.DROPPED) and self.filter is not None:
            held = ctl.correction(t, hypsometric_scale(self.temperature.value_c))[0]
        ok = ctl.add(t, pressure_pa, temperature_c)
        self.stats.reference_used = ctl.n_used
        self.stats.reference_invalid = ctl.n_invalid
        self.stats.reference_out_of_order = ctl.n_out_of_order
        if not ok:
            return False
        if temperature_c is not None:
            self.temperature.offer(temperature_c, 3, "reference barometer (air)")
        if held is not None and self.filter is not None:
            new = ctl.correction(t, hypsometric_scale(self.temperature.value_c))[0]
            self._propagate_noise()
            self.filter.bb -= new - held  # the weather of the outage moves into b_p
            self.stats.reference_regained += 1
        return True

    def _ref_update_state(self, t: float) -> None:
        self._ref_state = self.ref_ctl.state(t)

    # ================================================================ outputs
    @property
    def height(self) -> float:
        return self.filter.h + self._datum if self.filter is not None else math.nan

    @property
    def vz(self) -> float:
        return self.filter.v if self.filter is not None else math.nan

    @property
    def height_std(self) -> float:
        return (
            math.sqrt(max(self.filter.height_var(), 0.0)) if self.filter is not None else math.inf
        )

    @property
    def vz_std(self) -> float:
        return (
            math.sqrt(max(self.filter.velocity_var(), 0.0)) if self.filter is not None else math.inf
        )

    @property
    def accel_bias(self) -> float:
        return self.filter.ba if self.filter is not None else 0.0

    @property
    def baro_bias(self) -> float:
        return self.filter.bb if self.filter is not None else 0.0

    @property
    def baro_height(self) -> float:
        return self._baro_h + self._datum

    @property
    def reference_correction(self) -> float:
        """What the reference removed from the barometric height (m, added to it)."""
        return -self._ref_corr

    @property
    def innovation(self) -> float:
        """The last barometer innovation (m): measured minus predicted."""
        return self._innovation

    @property
    def accel_up(self) -> float:
        return self._accel_up

    @property
    def vibration_std(self) -> float:
        return math.sqrt(self._vib_var)

    @property
    def health(self) -> Health:
        return self.health_at(self.t)

    def health_at(self, t: float) -> Health:
        """Health flags as of vehicle time t (t later than the newest sample shows
        time-outs). Built as a plain int and wrapped once: IntFlag arithmetic is slow."""
        flt = self.filter
        if flt is None:
            return Health.NONE
        h = _INITIALISED
        fc = self.config.filter
        if t - self._last_imu_t > fc.imu_timeout_s:
            h |= _IMU_TIMEOUT
        ctl = self.baro_ctl
        if ctl.timed_out(t) or ctl.stuck:
            h |= _BARO_TIMEOUT
        if ctl.rejecting_since is not None:
            h |= _BARO_REJECTING
            if ctl.rejected_too_long(t):
                h |= _BARO_REJECTED_TOO_LONG
        state = self.ref_ctl.state(t)
        if state == ReferenceState.ACTIVE:
            h |= _REFERENCE_ACTIVE
        elif state != ReferenceState.NONE:
            h |= _REFERENCE_LOST
        if self.rest.at_rest(t):
            h |= _AT_REST
        if self._armed and (flt.h - self._ground_h) < self.config.baro.ground_effect_height_m:
            h |= _GROUND_EFFECT
        if t < self._reset_flag_until:
            h |= _BARO_RESET
        if self._converged(t):
            h |= _CONVERGED
        return Health(h)

    def _converged(self, t: float) -> bool:
        """Converged once σ fell below ``converged_height_std_m`` after the minimum time;
        latched, so that the slow, honest growth of σ without a reference does not silence
        the output — lost only when σ exceeds ``converged_lost_std_m`` (divergence)."""
        fc = self.config.filter
        std = self.height_std
        if self._converged_latch:
            if std > fc.converged_lost_std_m:
                self._converged_latch = False
        elif t - self._t_init >= fc.converged_min_time_s and std < fc.converged_height_std_m:
            self._converged_latch = True
        return self._converged_latch

    def estimate(self) -> Estimate:
        return Estimate(
            t=self.t,
            height_m=self.height,
            vz_mps=self.vz,
            height_std_m=self.height_std,
            vz_std_mps=self.vz_std,
            accel_bias_mps2=self.accel_bias,
            baro_bias_m=self.baro_bias,
            health=self.health,
            baro_height_m=self.baro_height,
            reference_correction_m=self.reference_correction,
            innovation_m=self._innovation,
        )

    def info(self) -> dict[str, str]:
        """Which calibration, gravity and temperature the estimator uses (for summaries)."""
        return {
            "calibration": self.calibration_source,
            "gravity": f"{self.gravity:.5f} m/s² ({self.gravity_source})",
            "temperature": f"{self.temperature.value_c:.1f} °C ({self.temperature.source})",
            "baro_formula": self.config.baro.formula,
            "reference": self.ref_ctl.state(self.t),
        }

    def smooth(self) -> dict[str, np.ndarray]:
        """RTS-smoothed track at every IMU sample fed (needs ``record=True``)."""
        if self._recorder is None:
            raise RuntimeError("Estimator(record=True) is needed for smoothing")
        if self.filter is None:
            return {k: np.empty(0) for k in ("t", "height", "vz", "height_std")}
        self._propagate_noise()  # close the last interval
        sm = smooth_track(self._recorder, self.filter)
        return {
            "t": np.array(self._rec_t),
            "height": np.array(self._rec_h) + sm["corr_h"] + self._datum,
            "vz": np.array(self._rec_v) + sm["corr_v"],
            "height_std": sm["height_std"],
        }
