"""The default height estimator: per-source samples in, estimates out.

It owns the :class:`~fusion.filters.height.HeightFilter` (height, speed, accelerometer
bias, the barometer's drift, the weather and its rate, the barometric scale error, the
reference's offset, GNSS datum and slow error) and orchestrates the sources; every
decision about a sample is its source's control (:mod:`fusion.sources`), every number the
source's status record.

Input contract (one method per source; plain floats, SI units, heights up):

=============================================  ============================================
``imu(t, ax, ay, az, gx=0, gy=0, gz=0)``        specific force (m/s², body FRD; at rest,
                                                level: (0, 0, −g)) and rate (rad/s)
``attitude(t, roll, pitch, yaw=0)``             ZYX Euler angles of body FRD w.r.t. NED (rad)
``attitude_quaternion(t, w, x, y, z)``          the same as a quaternion (body → NED)
``baro(t, p_pa, temp_c=None)``                  the vehicle's static pressure (Pa); its
                                                temperature is a die's and never used
``reference(t, p_pa, temp_c=None)``             a stationary ground barometer, ``t`` its
                                                *arrival* on the vehicle clock (the
                                                configured latency is removed here)
``gnss(t, alt_amsl_m, vacc_m=None)``            GNSS altitude (m) and its vertical accuracy
                                                (1σ, m; None: not reported)
``set_armed(t, armed)``                         the autopilot's arming state
``set_datum(h)``                                shift our zero so the height now reads h
=============================================  ============================================

Every ``t`` is seconds on the vehicle's clock, *made continuous by the driver*: the
driver is the one authority on reboots and clock jumps. Each method returns True when the
sample was used; a sample that is not finite, out of range, out of order (older than the
newest IMU sample, for the IMU) or outside its source's time window is skipped and counted
in :attr:`Estimator.stats` — never an exception.

Per IMU sample (the hot path, plain floats):

1. calibrate the specific force, ``f = (y − b) / k`` (:mod:`fusion.imu_model`);
2. vertical acceleration, the paper's eq. 1 (:func:`fusion.frames.vertical_accel_up`);
3. its noise, learned: ``σ_a² ≈ E[(a_k − 2a_{k−1} + a_{k−2})²] / 6`` (second differences
   remove the motion; vibration included; the configured noise its prior), plus the
   inclination error's share ``σ_θ²·E[|f_h|²]`` (attitude error enters linearly only under
   horizontal acceleration);
4. gaps: a pause up to ``max_imu_gap_s`` is an ordinary step; up to ``max_gap_s`` it is
   bridged with an unknown acceleration of σ ``gap_accel_mps2``; a longer one (or a jump
   of the clock) re-initialises height and speed — the next barometer sample sets the
   height, with its σ (counted in :attr:`height_resets`, the step in :attr:`last_reset_m`);
5. rest detection → zero-velocity updates; propagate the mean.

Outputs: :meth:`estimate` (now), :meth:`estimate_at` (predicted to a later time, the
filter unchanged), :attr:`health` / :meth:`health_at`, :meth:`status` (each source's
PX4-style status record), :meth:`diagnostics_row` with :data:`DIAGNOSTIC_COLUMNS` (CSV
diagnostics), :meth:`info` (calibration, gravity, barometric scale and their sources).

``estimate_at(t)`` predicts through an input pause: the mean with the last speed and no
acceleration, ``h(t) = ĥ + v̂·τ`` (τ = t − the newest sample), and the variance as the
filter would propagate it plus an unknown constant acceleration of σ
``pause_accel_std_mps2`` over the pause::

    σ_h²(t) = σ_h,filter²(τ) + (σ_pause·τ²/2)²,   σ_v²(t) = σ_v,filter²(τ) + (σ_pause·τ)²
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np

from fusion.atmosphere import G0, local_gravity
from fusion.attitude_check import AttitudeCheck
from fusion.config import EstimatorConfig
from fusion.filters.height import (
    BX_,
    BY_,
    BZ_,
    C_,
    D_,
    DD_,
    GA_,
    GE_,
    H_,
    K_,
    L_,
    LAZY_STATES,
    LEVEL,
    N_STATES,
    R_,
    V_,
    W_,
    WD_,
    HeightFilter,
    HeightNoise,
    Innovation,
    Row,
)
from fusion.filters.weather_power import WeatherPowerBank
from fusion.frames import down_row_from_euler, down_row_from_quaternion
from fusion.samples import Estimate, Health
from fusion.smoother import EpochRecorder, smooth_track
from fusion.sources.baro.control import BaroControl, BaroState, Decision
from fusion.sources.baro.fusion import baro_row, pressure_height
from fusion.sources.baro.scale import BaroScale, valid_temperature
from fusion.sources.gate import OffsetDecision
from fusion.sources.gnss.control import GnssControl
from fusion.sources.gnss.fusion import gnss_row
from fusion.sources.reference.control import (
    MAX_AGE_S as REF_MAX_AGE_S,
)
from fusion.sources.reference.control import ReferenceControl, ReferenceState
from fusion.sources.reference.fusion import reference_row
from fusion.sources.status import AidSourceStatus
from fusion.sources.zero_velocity.control import RestDetector, ZuptDecision
from fusion.sources.zero_velocity.fusion import zupt_noise, zupt_row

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
_BARO_FAULT = int(Health.BARO_FAULT)
_GNSS_ACTIVE = int(Health.GNSS_ACTIVE)

_ACC_LIMIT = 2000.0  # m/s²: beyond any MEMS range; also rejects NaN/inf by comparison
_GYRO_LIMIT = 100.0  # rad/s
_UNKNOWN_VAR = 1.0e4  # m²: a state re-learnt from the next sample (σ 100 m)
_RESET_FLAG_S = 5.0  # BARO_RESET shows this long after a height reset
_BRIDGE_SIGMAS = 3.0  # a bridged gap holds if the barometer then agrees within this many σ_b
_REST_RECENT_S = 2.0  # a zero-velocity update this recent: the vehicle is at rest
_CLIP_WINDOW_S = 3.0  # clipping this recent makes the IMU suspect
_REANCHOR_S = 60.0  # the IMU's dead-reckoned height is re-anchored this often
_ACC_PRIOR_WEIGHT = 10.0  # the configured accel noise counts as this many samples
_ACC_CLIP = 25.0  # one second difference counts at most this many times the estimate
# Below this IMU rate (and disarmed), what motion adds to the second differences counts
# only this share in the process noise (see Estimator._accel_var) ...
_SLOW_IMU_DT_S = 0.01  # 100 Hz
_MOTION_SHARE = 0.01
_ACC_REST_MIN_SAMPLES = 20  # ... once the noise at rest has this many samples
# Nothing observes the weather this long after the start (IMU at least this fast, motors
# off): the weather's rate gets the wider prior `unobserved_weather_rate_std_mps`
_UNOBSERVED_AFTER_S = 3.0
_UNOBSERVED_MAX_IMU_DT_S = 0.05  # 20 Hz
_NIS_TAU_S = 10.0  # the barometer's normalised innovations, low-passed over this
_MAX_IMU_FACTOR = 100.0
_SCALE_ROW = Row((K_,), (1.0,))  # a known air temperature observes the scale error

SOURCES = ("baro", "reference", "gnss", "zero_velocity")
_STATUS_COLUMNS = ("innovation", "innovation_variance", "test_ratio", "innovation_rejected",
                   "fused", "observation_variance")
DIAGNOSTIC_COLUMNS = (
    *(f"{s}_{c}" for s in SOURCES for c in _STATUS_COLUMNS),
    "baro_noise_m", "reference_noise_m", "gnss_noise_m", "accel_noise_mps2",
    "scale_error", "weather_m", "baro_drift_m", "height_resets", "last_reset_m",
    "weather_rate_walk_mps_per_sqrt_s",
)
"""Names of :meth:`Estimator.diagnostics_row`'s values, in order (CSV columns)."""


def _accel_noise_step(var: float, x2: float, n: int, alpha: float) -> float:
    """The accelerometer's learned variance after one more second difference ``x2``
    (δ²/6, the ``n``-th sample): clipped at :data:`_ACC_CLIP` × the estimate, averaged
    with the prior's :data:`_ACC_PRIOR_WEIGHT` samples until that weight falls below the
    forgetting factor ``alpha``."""
    if x2 > _ACC_CLIP * var:
        x2 = _ACC_CLIP * var
    w = 1.0 / (n + _ACC_PRIOR_WEIGHT)
    return var + (w if w > alpha else alpha) * (x2 - var)


@dataclass(slots=True)
class EstimatorStats:
    imu_used: int = 0
    imu_nonfinite: int = 0
    imu_backwards: int = 0
    imu_no_attitude: int = 0
    imu_gaps: int = 0  # pauses bridged with an unknown acceleration
    imu_clipped: int = 0  # samples at or beyond clip_accel_mps2 on an axis
    height_resets: int = 0  # height re-initialised (long gap) or reset to the barometer
    attitude_used: int = 0
    attitude_invalid: int = 0
    attitude_jumps: int = 0  # refused: farther from the last than a rotation goes (once)
    baro_used: int = 0
    baro_rejected: int = 0
    baro_downweighted: int = 0
    baro_invalid: int = 0
    baro_stuck: int = 0
    baro_early: int = 0  # before the filter could start, or outside the delay window
    baro_faults: int = 0  # lasting steps the IMU did not see
    baro_resets: int = 0  # steps accepted because the IMU was shown wrong
    reference_used: int = 0
    reference_fused: int = 0
    reference_rejected: int = 0
    reference_invalid: int = 0
    reference_out_of_order: int = 0
    reference_late: int = 0
    reference_regained: int = 0
    reference_steps: int = 0  # its own offset re-learnt after a lasting step
    gnss_used: int = 0
    gnss_rejected: int = 0
    gnss_invalid: int = 0
    gnss_early: int = 0
    gnss_skipped: int = 0  # not fused: a reference is active
    gnss_steps: int = 0
    zupt_updates: int = 0
    zupt_rejected: int = 0
    zupt_creeps: int = 0  # rests released as slow climbs
    scale_clamped: int = 0  # the learned scale error held at its physical limit
    weather_prior_widened: int = 0  # nothing observed the weather: its rate's wider prior

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(slots=True)
class TemperatureInfo:
    """The air temperature the barometric heights are scaled with (learned scale error
    included) and where the scale came from."""

    value_c: float
    source: str


class Estimator:
    """The default height estimator (see the module docstring)."""

    filter_class: ClassVar[type[HeightFilter]] = HeightFilter
    """The filter's implementation (the tests run the dense reference form through the
    whole estimator and hold the two equal)."""

    def __init__(self, config: EstimatorConfig | None = None, record: bool = False) -> None:
        self.config = cfg = config or EstimatorConfig()
        cal = cfg.calibration
        if cal is not None:
            self.gravity = cal.gravity
            self._bias: tuple[float, float, float] = cal.bias
            self._gain_inv = (1.0 / cal.gain[0], 1.0 / cal.gain[1], 1.0 / cal.gain[2])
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
        fc = cfg.filter
        self._bias_std0 = (
            fc.accel_bias_calibrated_std_mps2 if cal is not None else fc.accel_bias_init_std_mps2
        )
        self.stats = EstimatorStats()
        self.baro_ctl = BaroControl(cfg.baro)
        self.ref_ctl = ReferenceControl(cfg.reference)
        self.gnss_ctl = GnssControl(cfg.gnss)
        self.rest = RestDetector(cfg.zero_velocity)
        self.scale = BaroScale(cfg.baro.formula)
        self.filter: HeightFilter | None = None
        self._recorder = EpochRecorder() if record else None
        self._rec_t: list[float] = []
        self._rec_h: list[float] = []
        self._rec_v: list[float] = []
        # time and attitude
        self.t = -math.inf
        self._t_init = math.nan
        self._row: tuple[float, float, float] | None = None
        self._last_imu_t = -math.inf
        # the accelerometer's learned noise (second differences) and horizontal force
        self._a_prev = math.nan
        self._a_prev2 = math.nan
        a_lo, a_hi = fc.accel_noise_min_mps2, fc.accel_noise_max_mps2
        self._acc_prior = min(max(fc.accel_noise_mps2, a_lo), a_hi) ** 2
        self._acc_var = self._acc_prior
        self._acc_n = 0
        self._acc_rest_var = self._acc_prior  # the same, learned at rest only
        self._acc_rest_n = 0
        self._weather_prior_due = False  # decided once, soon after the start
        self._weather_wide = False  # ... widened: until a reference or GNSS comes
        self._acc_lo2, self._acc_hi2 = a_lo * a_lo, a_hi * a_hi
        # the process noise's configured parts (HeightNoise's fields q_drift … q_reference)
        self._tilt_var = fc.tilt_error_std_rad**2
        # a data sheet's smaller instability, configured as the bound, lowers both bounds
        self._q_bias_hi = fc.accel_bias_instability_mps2**2
        self._q_bias_lo = min(fc.accel_bias_instability_min_mps2**2, self._q_bias_hi)
        self._q_bias_per_var = fc.accel_bias_instability_per_noise**2
        self._q_fixed = (
            fc.baro_drift_m_per_sqrt_s**2, fc.baro_drift_rate_change_mps_per_sqrt_s**2,
            fc.weather_m_per_sqrt_s**2, fc.weather_rate_change_mps_per_sqrt_s**2,
            fc.scale_drift_per_sqrt_s**2, fc.thrust_error_drift_m_per_sqrt_s**2,
            cfg.reference.offset_drift_m_per_sqrt_s**2,
        )
        self._gnss_tau = cfg.gnss.error_tau_s
        self.weather_power = WeatherPowerBank(
            fc.weather_rate_change_mps_per_sqrt_s,
            fc.weather_m_per_sqrt_s**2 + cfg.reference.offset_drift_m_per_sqrt_s**2)
        self._learn_weather = fc.learn_weather_power
        # the IMU path's configuration, read at every sample
        self._clip = fc.clip_accel_mps2
        self._max_imu_gap = fc.max_imu_gap_s
        self._max_dr = fc.max_dead_reckoning_s
        self._learn_acc = fc.learn_accel_noise
        self._baro_status = self.baro_ctl.status
        self._fh2 = 0.0
        self._alpha = 0.005
        self._imu_dt = 0.005
        self._last_clip_t = -math.inf
        # the IMU's own dead-reckoned height (noise learning of the height sources)
        self._dr_h = 0.0
        self._dr_v = 0.0
        self._dr_anchor_t = -math.inf
        self._u_sum = 0.0  # Σ bias-corrected vertical acceleration since the last baro
        self._u_n = 0
        # barometer and outputs
        self._p0 = math.nan
        self._baro_h = math.nan
        self._ground_h = 0.0
        self._armed: bool | None = None
        self._datum = 0.0
        self._reset_flag_until = -math.inf
        self._accel_up = 0.0
        self._converged_latch = False
        self._reset_pending: float | None = None  # height before a re-initialisation
        self._bridged_gap_s = 0.0  # a bridged IMU gap the next barometer sample checks
        self._rest_w = self._rest_w_offset = 0.0  # the rest detector's weather (_rest_weather)
        self._rest_w_observed = False
        self._ref_k_t = -math.inf  # last time a reference air temperature observed k
        self._nis = 1.0  # the barometer's low-passed normalised innovation squared
        self._nis_t = -math.inf
        self._scale_limit = math.inf
        self.height_resets = 0
        self.last_reset_m = 0.0
        self.last_reset_t = -math.inf
        self._attitude_check = AttitudeCheck()

    # ================================================================ inputs
    def attitude(self, t: float, roll: float, pitch: float, yaw: float = 0.0) -> bool:
        if not (-7.0 < roll < 7.0 and -7.0 < pitch < 7.0 and -1e12 < t < 1e12):
            self.stats.attitude_invalid += 1
            return False
        return self._set_row(t, down_row_from_euler(roll, pitch))

    def attitude_quaternion(self, t: float, w: float, x: float, y: float, z: float) -> bool:
        try:
            row = down_row_from_quaternion(w, x, y, z)
        except ValueError:
            self.stats.attitude_invalid += 1
            return False
        if not (all(math.isfinite(v) for v in row) and -1e12 < t < 1e12):
            self.stats.attitude_invalid += 1
            return False
        return self._set_row(t, row)

    def _set_row(self, t: float, row: tuple[float, float, float]) -> bool:
        """Use the attitude's down row from now on, unless it is farther from the last
        one than a rotation goes in the time between (:mod:`fusion.attitude_check`)."""
        if not self._attitude_check.take(t, row):
            self.stats.attitude_jumps += 1
            return False
        self._row = row
        self.stats.attitude_used += 1
        return True

    def set_armed(self, t: float, armed: bool) -> None:
        if armed and not self._armed and self.filter is not None:
            self._ground_h = self.filter.h  # take-off height: the ground-effect zone
        self._armed = armed
        self.rest.set_armed(armed)

    def set_datum(self, height_m: float) -> None:
        """Shift our zero so that the current height reads ``height_m``. Once the filter
        runs, the height now is latched into its datum state l (the fixed-point smoother
        of :mod:`fusion.filters.height`) and the output becomes ``height_m + h − l``: later
        data that correct what h was at this instant correct the datum with it, instead
        of the error h had now staying in every height sent after. Before the filter runs
        its h is relative to its own start already. A datum that is no height (not finite,
        beyond ±10⁷ m) is a ValueError."""
        if not -1e7 < height_m < 1e7:
            raise ValueError(f"a datum must be a finite height, not {height_m!r}")
        self._datum = height_m
        if self.filter is not None:
            # propagated first, as at every change outside an update; only l changes, which
            # the smoother leaves out (fusion.smoother), so nothing is recorded for it
            self._propagate_noise()
            self.filter.latch_height()

    @property
    def _offset(self) -> float:
        """What turns the filter's h into the output's height: the datum set, less the
        filter's estimate of h at the datum instant (0 before a latch)."""
        flt = self.filter
        return self._datum - flt.mean(L_) if flt is not None and flt.latched else self._datum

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
        c = self._clip
        stats = self.stats
        clipped = not (-c < ax < c and -c < ay < c and -c < az < c)
        b, k = self._bias, self._gain_inv
        if clipped:
            # at or beyond the sensor's range on an axis: the sample bounds the acceleration,
            # it does not measure it (an impact, or an integer field at its limit). The
            # previous acceleration is held, and the speed change a sample at the range can
            # hide, clip × dt, enters the speed's variance below; no rest is assumed from it.
            self._last_clip_t = t
            stats.imu_clipped += 1
            a_up = self._accel_up
        else:
            fx, fy, fz = (ax - b[0]) * k[0], (ay - b[1]) * k[1], (az - b[2]) * k[2]
            f_down = row[0] * fx + row[1] * fy + row[2] * fz
            a_up = -(f_down + self.gravity)
            # horizontal specific force: an inclination error θ leaks θ·|f_h| into a_up
            self._fh2 += self._alpha * (fx * fx + fy * fy + fz * fz - f_down * f_down
                                        - self._fh2)
        self._accel_up = a_up
        self.t = t
        self._last_imu_t = t
        stats.imu_used += 1
        # the accelerometer's noise: second differences cancel the (smooth) motion
        a1, a2 = self._a_prev, self._a_prev2
        self._a_prev2 = a1
        self._a_prev = a_up
        alpha = self._alpha
        max_gap = self._max_imu_gap
        if a2 == a2 and dt <= max_gap and self._learn_acc:
            d = a_up - 2.0 * a1 + a2
            x2 = d * d / 6.0
            self._acc_n += 1
            self._acc_var = _accel_noise_step(self._acc_var, x2, self._acc_n, alpha)
        else:
            x2 = math.nan
        flt = self.filter
        if flt is None:
            self._imu_dt = min(max(dt, 1e-4), 0.05)
            self._alpha = min(1.0, self._imu_dt / self.config.filter.accel_noise_tau_s)
            return True
        rec = self._recorder
        if rec is not None and rec.open:
            rec.posterior(flt)
        mdr = self._max_dr
        if dt > max_gap:
            self._gap(dt, flt)
            e = a_up - flt.ba
        elif t > self._baro_status.time_last_fuse + mdr and t > self._t_init + mdr:
            # the IMU alone for this long says nothing about the height any more: hold it
            # (counted as a re-initialisation: the barometer's return sets the height)
            if self._reset_pending is None:
                self._reinitialise(flt, flt.h, self.config.filter.gap_accel_mps2**2)
            flt.v = 0.0
            flt.predict(dt, flt.bias_up(row), row)
            e = a_up - flt.ba
        else:
            self._imu_dt += 0.01 * (dt - self._imu_dt)
            if clipped:
                hidden = c * dt
                self._modify(lambda f: f.add_variance(V_, hidden * hidden))
                self.rest.release()
            e = flt.predict(dt, a_up, row)
            self._dr_h += (self._dr_v + 0.5 * e * dt) * dt
            self._dr_v += e * dt
            self._u_sum += e
            self._u_n += 1
        # rest detection
        if self.rest.sample(t, e, gx * gx + gy * gy + gz * gz, self._rest_sigmas):
            self._zero_velocity(t, flt)
        if x2 == x2 and self.rest.at_rest(t):  # (the sample that ended a rest is not)
            self._acc_rest_n += 1
            self._acc_rest_var = _accel_noise_step(self._acc_rest_var, x2,
                                                   self._acc_rest_n, alpha)
        if self._weather_prior_due and t > self._t_init + _UNOBSERVED_AFTER_S:
            self._weather_prior()
        elif self._weather_wide and (stats.reference_used or stats.gnss_used):
            self._weather_watched()
        if rec is not None:
            self._rec_t.append(t)
            self._rec_h.append(flt.h)
            self._rec_v.append(flt.v)
            rec.sample(flt)
        return True

    def _rest_sigmas(self) -> tuple[float, float]:
        """(σ of the bias share, σ of the speed) for the rest detector."""
        flt = self.filter
        assert flt is not None
        return (math.sqrt(max(flt.bias_up_var(), 0.0)),
                math.sqrt(max(flt.velocity_var(), 0.0)))

    def _zero_velocity(self, t: float, flt: HeightFilter) -> None:
        self._propagate_noise()
        row, pred = zupt_row(flt)
        inn = flt.innovate(row, pred, 0.0, zupt_noise(self.config.zero_velocity.noise_mps))
        if self.rest.decide(t, inn) == ZuptDecision.REJECT:
            self.stats.zupt_rejected += 1
            return
        if self._fuse(flt, inn, t):
            self.rest.fused(t)
            self.stats.zupt_updates += 1

    def _gap(self, dt: float, flt: HeightFilter) -> None:
        """An IMU pause longer than ``max_imu_gap_s``: bridged with an unknown acceleration,
        or (longer than ``max_gap_s``, or a clock jump) height and speed re-initialised."""
        fc = self.config.filter
        self.rest.release()
        self.rest.forget_motion()
        self.baro_ctl.reset_learning()
        self.rest.climb.reset()
        self._a_prev = self._a_prev2 = math.nan
        h_before = flt.h
        flt.predict(dt, flt.bias_up(self._row), self._row or LEVEL)  # coast: unknown accel
        if dt <= fc.max_gap_s:
            self.stats.imu_gaps += 1
            sa = fc.gap_accel_mps2
            q = np.zeros((N_STATES, N_STATES))
            q[H_, H_] = (0.5 * sa * dt * dt) ** 2
            q[H_, V_] = q[V_, H_] = 0.5 * sa * sa * dt**3
            q[V_, V_] = (sa * dt) ** 2
            self._modify(lambda f: f.add_covariance(q))
            self._reanchor()
            self._bridged_gap_s = dt
            return
        self._reinitialise(flt, h_before, self._gap_speed_var(dt))

    def _gap_speed_var(self, dt: float) -> float:
        """The speed's variance after a gap of ``dt`` not bridged: ``gap_accel_mps2`` over
        it, at most (5 m/s)²."""
        return min(self.config.filter.gap_accel_mps2 * dt, 5.0) ** 2

    def _reinitialise(self, flt: HeightFilter, h: float, v_var: float) -> None:
        """Height and speed start again: the height ``h`` (the last before the gap) held
        until the next barometer sample sets it (with its σ), the speed zero with
        ``v_var``. Counted and exposed."""
        self._reset_pending = h
        self._bridged_gap_s = 0.0

        def reset(f: HeightFilter) -> None:
            f.reset_state(V_, 0.0, v_var)
            f.reset_state(H_, h, _UNKNOWN_VAR)

        self._modify(reset)
        self._count_reset(self.t)
        self._t_init = self.t  # converge again
        self._converged_latch = False
        self._reanchor()

    def _count_reset(self, t: float) -> None:
        self.height_resets += 1
        self.stats.height_resets += 1
        self.last_reset_t = t
        self._reset_flag_until = t + _RESET_FLAG_S

    def _reanchor(self) -> None:
        flt = self.filter
        assert flt is not None
        self._dr_h, self._dr_v = flt.h, flt.v
        self._dr_anchor_t = self.t
        self.baro_ctl.noise_imu.reset()
        self.gnss_ctl.noise.reset()

    def _modify(self, change: Callable[[HeightFilter], None]) -> None:
        """Change the state outside an update: propagate first, record it as the epoch's
        prior for the smoother."""
        flt = self.filter
        assert flt is not None
        self._propagate_noise()
        change(flt)
        if self._recorder is not None:
            self._recorder.modified(flt)

    def _imu_suspect(self, t: float) -> bool:
        """Evidence that the IMU path is the one that is wrong: clipping, or vibration
        beyond the accelerometer's useful range."""
        fc = self.config.filter
        return (t - self._last_clip_t < _CLIP_WINDOW_S + self.config.baro.fault_after_s
                or self._acc_var > fc.vibration_limit_mps2**2)

    # ---------------------------------------------------------------- noise
    def _weather_prior(self) -> None:
        """Decided once, :data:`_UNOBSERVED_AFTER_S` after the start: when no reference and
        no GNSS has come by then, with the motors off and the IMU at
        1/:data:`_UNOBSERVED_MAX_IMU_DT_S` or faster, the weather's rate gets the wider
        prior ``unobserved_weather_rate_std_mps`` (σ 0.02 m/s, ~8 hPa/h: a front).

        ``init_weather_rate_std_mps`` (σ 0.005 m/s, ~2 hPa/h) is the rate of calm air,
        and right where a reference or GNSS watches the weather: they correct it, and a
        wider prior lets their noise into the rate at the start (the fixtures with a
        reference 0.153 → 0.262 m, PX4 flight1 0.074 → 0.140 m). Where nothing watches it,
        the weather is learned only from the barometer at rest, and a front faster than
        the narrow prior is read as a climb with a σ that does not cover it (table:26:
        3.3 m RMS, NEES 380). Measured: the population 23 members better by > 10 %,
        5 worse; the fixtures without a reference 1.84 → 0.40 and 1.88 → 0.21 m; the
        ArduPilot SITL flights better (hover 0.085 → 0.066 m), the real log171 worse
        (1.10 → 1.15 m from EKF3; BENCHMARKS.md, "Stop 20"). At a few Hz the IMU cannot
        hold the height between rests well enough to tell a front from a climb (6 of 12
        low-rate members worse): there the narrow prior stays."""
        self._weather_prior_due = False
        flt = self.filter
        st = self.stats
        fc = self.config.filter
        wide, narrow = fc.unobserved_weather_rate_std_mps, fc.init_weather_rate_std_mps
        if (flt is None or wide <= narrow or st.reference_used or st.gnss_used
                or self._armed or self._imu_dt > _UNOBSERVED_MAX_IMU_DT_S):
            return
        self._modify(lambda f: f.add_variance(WD_, wide * wide - narrow * narrow))
        st.weather_prior_widened += 1
        self._weather_wide = True

    def _weather_watched(self) -> None:
        """A reference or GNSS after all (a reference on probation, a GNSS fix that came
        late): the weather has a watcher now, and its rate goes back to calm air's prior
        about what the rests taught it (its σ at most ``init_weather_rate_std_mps``), so
        that the watcher's noise does not get into a wide rate (the live demo, whose
        reference is on probation for its first seconds: RMS 0.251 → 0.398 m without
        this)."""
        self._weather_wide = False
        narrow = self.config.filter.init_weather_rate_std_mps
        flt = self.filter
        assert flt is not None
        var = min(flt.var(WD_), narrow * narrow)
        self._modify(lambda f: f.reset_state(WD_, f.mean(WD_), var))

    def _accel_var(self) -> float:
        """The accelerometer's white noise (m²/s⁴ per sample) the process noise and the
        bias walk are sized by: learned from second differences (the prior if learning is
        off).

        At IMU rates below 1/:data:`_SLOW_IMU_DT_S` with the motors off (hand-held, a
        bench, a staircase), the second differences in motion are mostly the motion's
        curvature (a''·Δ², not noise): for a smooth motion the trapezoid's velocity error
        per step is a''·Δ³/12, 24 times less in variance than the filter's σ²·Δ² would make
        of it, and the barometer's innovations raise the IMU's noise where the path is
        worse than that (:meth:`_imu_factor`). There the noise is the one learned at rest
        plus :data:`_MOTION_SHARE` of what motion adds (0.01 measured on the population:
        11 members better by > 10 %, none worse; all of them below 20 Hz; ∞ — rest only —
        took two members to 1.3–1.4× worse)."""
        if not self.config.filter.learn_accel_noise:
            return self._acc_prior
        v = min(max(self._acc_var, self._acc_lo2), self._acc_hi2)
        if (self._armed or self._imu_dt <= _SLOW_IMU_DT_S
                or self._acc_rest_n < _ACC_REST_MIN_SAMPLES):
            return v
        r = min(max(self._acc_rest_var, self._acc_lo2), v)
        return r + _MOTION_SHARE * (v - r)

    def _noise(self) -> HeightNoise:
        sa2 = self._accel_var() + self._tilt_var * self._fh2
        lam = self._imu_factor()
        q = (*self._q_fixed[:3], self.weather_rate_walk_var, *self._q_fixed[4:])
        return HeightNoise(sa2 * self._imu_dt * lam, self._bias_walk() * lam, *q,
                           self.gnss_ctl.slow_error_var, self._gnss_tau)

    def _bias_walk(self) -> float:
        """The accelerometer bias's random walk (m²/s⁵), sized for the IMU's class: an
        IMU's bias instability goes with its noise (a quiet sensor's bias is steady too), so
        ``accel_bias_instability_per_noise`` × the learned per-sample noise, kept within
        ``accel_bias_instability_min_mps2`` … ``accel_bias_instability_mps2`` (a configured
        bound below the minimum is taken as it is: a data sheet's figure). Until the noise
        is learned (its prior is a multicopter's) it is the upper bound."""
        return min(max(self._q_bias_per_var * self._accel_var(), self._q_bias_lo),
                   self._q_bias_hi)

    def _imu_factor(self) -> float:
        """How much worse than modelled the IMU path is, by the barometer: its normalised
        innovations squared, low-passed over ``_NIS_TAU_S``, are 1 for a consistent
        filter; a persistent excess means the IMU path wanders more than its noise and
        bias random walk say (vibration aliased below the sample rate, attitude lag, heat,
        a loose mount), and both are scaled by it (at most ``_MAX_IMU_FACTOR``). The
        barometer's own noise is learned apart (second differences), so the excess is the
        IMU's."""
        if not self.config.filter.adapt_imu_noise:
            return 1.0
        return min(max(self._nis, 1.0), _MAX_IMU_FACTOR)

    def _propagate_noise(self) -> None:
        """Propagate the covariance so far with the noise that held over it, then set the
        noise for the next interval (it may change only at these points)."""
        flt = self.filter
        assert flt is not None
        rec = self._recorder
        if rec is None:
            flt.flush()
        else:
            tau = flt.pending
            ints = flt.pending_integrals()
            flt.flush()
            if tau > 0.0:
                rec.prior(flt, tau, ints)
        flt.noise = self._noise()
        if self.t - self._dr_anchor_t > _REANCHOR_S:
            self._reanchor()

    def _dr_height(self, age: float) -> float:
        """The IMU's dead-reckoned height ``age`` seconds ago."""
        return self._dr_h - self._dr_v * age

    # ---------------------------------------------------------------- barometer
    def baro(self, t: float, pressure_pa: float, temperature_c: float | None = None) -> bool:
        ctl = self.baro_ctl
        if not ctl.valid(t, pressure_pa):
            self.stats.baro_invalid += 1
            return False
        if ctl.check_stuck(t, pressure_pa):
            self.stats.baro_stuck += 1
            return False
        flt = self.filter
        if flt is None:
            return self._initialise(t, pressure_pa)
        age = ctl.age(self.t, t)
        if age is None:
            self.stats.baro_early += 1
            return False
        z = pressure_height(pressure_pa, self._p0, self.scale.scale_m, self.config.baro.formula)
        self._baro_h = z
        self._propagate_noise()
        in_ge = self._in_ground_effect(flt)
        r, gate = ctl.noise_and_gate(in_ge)
        u = self._thrust_u()
        row, pred = baro_row(flt, age, u)
        inn = flt.innovate(row, pred, z, r)
        if self._bridged_gap_s > 0.0:
            inn = self._check_bridge(flt, inn, z, r, age, u)
        was_fault = ctl.state == BaroState.FAULT
        self._track_nis(t, inn)
        decision, inn = ctl.decide(t, z, inn, gate, self._imu_suspect(t))
        if ctl.state == BaroState.FAULT and not was_fault:
            self.stats.baro_faults += 1
        if decision == Decision.REJECT:
            self.stats.baro_rejected += 1
            return False
        if decision == Decision.RESET:
            # the IMU was shown wrong: the barometer's step is real, the height follows it
            self.stats.baro_resets += 1
            self._reset_pending = flt.h
            v_var = max(flt.velocity_var(), 1.0)
            h0 = flt.h
            # the IMU path was wrong by the step over the streak: its bias may be too
            span = self.config.baro.fault_after_s + ctl.streak.duration(t)
            b_var = (2.0 * ctl.fault_step / (span * span)) ** 2

            def reset(f: HeightFilter) -> None:
                f.add_variance(BZ_, b_var)
                f.reset_state(V_, f.v, v_var)
                f.reset_state(H_, h0, _UNKNOWN_VAR)

            self._modify(reset)
            self._count_reset(t)
            self.rest.release()
            row, pred = baro_row(flt, age, u)
            inn = flt.innovate(row, pred, z, r)
            ctl.reset_learning()
            self.rest.climb.reset()
        elif ctl.downweighted:
            self.stats.baro_downweighted += 1
        # what passed the gate teaches the noise and the climb rate; what failed it is not
        # the barometer's white noise
        ctl.learn(t, z, z - self._dr_height(age))
        sb = math.sqrt(ctl.noise_var)
        zm = z - self._rest_weather(t, flt)
        self.rest.climb.update(t, zm, sb)
        rest = self.rest
        if rest.at_rest(t) and t - rest.status.time_last_fuse < _REST_RECENT_S \
                and rest.creep.add(t, zm, sb):
            self._creeping(rest.creep.slope, rest.creep.duration)
        if not self._fuse(flt, inn, t):
            self.stats.baro_rejected += 1
            return False
        ctl.fused(t)
        self.stats.baro_used += 1
        if self._reset_pending is not None:
            self.last_reset_m = flt.h - self._reset_pending
            self._reset_pending = None
            self._reanchor()
        return True

    def _observed_weather(self, t: float, flt: HeightFilter) -> float | None:
        """The weather's apparent height as the filter has it, while a reference barometer
        or GNSS observes it (None otherwise: then the filter's weather is only what it
        could not tell from a climb)."""
        if self.ref_ctl.state(t) == ReferenceState.ACTIVE or self.gnss_ctl.active(t):
            return flt.mean(W_)
        return None

    def _rest_weather(self, t: float, flt: HeightFilter) -> float:
        """What the rest detector's climb rate and creep take out of the barometer's
        height: the observed weather (a front that lowers the barometer by 0.04 m/s would
        hide a 0.06 m/s climb from them, which the zero-velocity updates then clamp while
        the drift state absorbs the climb). Only its slope matters there, so it is held at
        its last value while nothing observes the weather, and continued from that value
        when something does again: a reference lost or regained is no step in the
        detector's heights (a 2 m weather estimate would read as a climb for a window)."""
        w = self._observed_weather(t, flt)
        if w is None:
            self._rest_w_observed = False
            return self._rest_w
        if not self._rest_w_observed:
            self._rest_w_offset = self._rest_w - w
            self._rest_w_observed = True
        self._rest_w = w + self._rest_w_offset
        return self._rest_w

    def _check_bridge(self, flt: HeightFilter, inn: Innovation, z: float, r: float,
                      age: float, u: float) -> Innovation:
        """The first barometer sample after a bridged IMU gap: the bridge held if it agrees
        within ``_BRIDGE_SIGMAS`` of the barometer's own noise. Otherwise the vehicle did
        what the bridge's constant unknown acceleration does not describe (moved and
        stopped, or worse than ``gap_accel_mps2``): its height and speed say less than the
        barometer alone, and fusing the sample through the bridge's h–v correlation would
        turn the height error into a speed error of 2ν/τ. Height and speed are re-initialised
        instead (counted), the height from this sample."""
        dt = self._bridged_gap_s
        self._bridged_gap_s = 0.0
        if inn.nu * inn.nu <= _BRIDGE_SIGMAS * _BRIDGE_SIGMAS * r:
            return inn
        self._reinitialise(flt, flt.h, self._gap_speed_var(dt))
        row, pred = baro_row(flt, age, u)
        return flt.innovate(row, pred, z, r)

    def _scale_consider(self, t: float) -> tuple[int, ...]:
        """The scale error is learned over excursions only with the motors off (hand-held,
        carried, a bench, a staircase): in flight, vibration and attitude lag make the
        IMU's long-term climb too uncertain to tell a scale from its own errors, and GNSS
        altitude's errors (lag, multipath) correlate with the climbs too — on a simulator's
        flight GNSS taught a 3.5 % scale error the barometer did not have. So with the
        motors running k is a *consider* state: its σ counts in every barometer update
        (the barometer is trusted less the higher it flies), but nothing moves it."""
        if self._armed and not self.config.filter.learn_scale_armed:
            return (K_,)
        return ()

    def _fuse(self, flt: HeightFilter, inn: Innovation, t: float) -> bool:
        """Fuse a measurement of the height sources (barometer, reference, GNSS, rest):
        the scale a consider state while the motors run (:meth:`_scale_consider`), and
        kept within its limit where the update moved it (:meth:`_constrain_scale`)."""
        consider = self._scale_consider(t)
        if not flt.fuse(inn, consider):
            return False
        if self._recorder is not None:
            self._recorder.fused()
        if not consider:
            self._constrain_scale(flt)
        return True

    def _constrain_scale(self, flt: HeightFilter) -> None:
        """The scale error stays within ``scale_limit_sigmas`` × its prior σ: beyond, the
        air would be tens of kelvin off the atmosphere assumed (±15 % is ±45 K), and what
        drove it there is something else — weather or a climb in a noisy barometer —
        that the scale must not absorb (counted)."""
        if flt.clamp_mean(K_, self._scale_limit):
            self.stats.scale_clamped += 1

    def _track_nis(self, t: float, inn: Innovation) -> None:
        dt = t - self._nis_t
        self._nis_t = t
        if not 0.0 < dt < 5.0:
            return
        a = min(1.0, dt / _NIS_TAU_S)
        self._nis += a * (min(inn.nu * inn.nu / inn.s, 25.0) - self._nis)

    def _creeping(self, slope: float, duration: float) -> None:
        """The barometer climbs steadily through a "rest": it was a slow climb. Release
        the rest; speed and height get the uncertainty of what the rest hid."""
        self.rest.release()
        self.rest.status.time_last_fuse = -math.inf
        self.stats.zupt_creeps += 1

        def widen(f: HeightFilter) -> None:
            f.add_variance(V_, slope * slope)
            f.add_variance(H_, (slope * duration) ** 2)

        self._modify(widen)

    def _thrust_u(self) -> float:
        """The mean bias-corrected vertical acceleration since the last barometer sample,
        in g, while the motors run (the regressor of the downwash state); 0 otherwise."""
        n = self._u_n
        u = self._u_sum / n if n > 0 and self._armed else 0.0
        self._u_sum = 0.0
        self._u_n = 0
        return u / G0

    def _in_ground_effect(self, flt: HeightFilter) -> bool:
        return bool(self._armed) and (flt.h - self._ground_h) < \
            self.config.baro.ground_effect_height_m

    def _initialise(self, t: float, pressure_pa: float) -> bool:
        if self._row is None or self.t == -math.inf:
            self.stats.baro_early += 1
            return False
        fc = self.config.filter
        self.scale.choose(pressure_pa, self.config.site.air_temperature_c,
                          fc.scale_std_standard_atmosphere, fc.scale_std_air_known)
        self._scale_limit = fc.scale_limit_sigmas * self.scale.prior_std
        self._p0 = pressure_pa
        self._baro_h = 0.0
        r0 = self.baro_ctl.noise_var
        p0 = np.ones(N_STATES)
        # the datum is the vehicle's height now: h₀ = 0 (σ init_height_std_m); the first
        # reading's noise is an offset of the barometer, so it goes into its drift d
        p0[H_] = fc.init_height_std_m**2
        p0[V_] = fc.init_vz_std_mps**2
        p0[BX_] = p0[BY_] = p0[BZ_] = self._bias_std0**2
        p0[D_] = r0 + fc.init_baro_bias_std_m**2
        p0[DD_] = fc.init_baro_drift_rate_std_mps**2
        p0[W_] = 1e-6  # the weather since the start: nothing yet (1 mm)
        p0[WD_] = fc.init_weather_rate_std_mps**2
        p0[K_] = self.scale.prior_std**2
        p0[C_] = fc.thrust_error_std_m**2
        self.filter = self.filter_class(self._noise(), p0_diag=p0, inactive=LAZY_STATES)
        self._t_init = t
        self._weather_prior_due = True
        self.baro_ctl.last_sample_t = t
        self._reanchor()
        self.baro_ctl.learn(t, 0.0, 0.0)
        return True

    # ---------------------------------------------------------------- reference
    def reference(self, t: float, pressure_pa: float, temperature_c: float | None = None) -> bool:
        if not self.config.reference.enabled:
            return False
        ctl = self.ref_ctl
        st = self.stats
        before = ctl.state(t - self.config.reference.latency_s)
        t_m = ctl.accept(t, pressure_pa, temperature_c)
        st.reference_used = ctl.n_used
        st.reference_invalid = ctl.n_invalid
        st.reference_out_of_order = ctl.n_out_of_order
        if t_m is None:
            return False
        flt = self.filter
        if flt is None:
            return True  # its datum is set; fused once the filter runs
        if before == ReferenceState.LOST:
            st.reference_regained += 1
        scale = self.scale
        y = ctl.apparent_height(pressure_pa, scale.scale_m, self.config.baro.formula)
        ctl.learn(t_m, y)
        age = self.t - t_m
        if not -0.5 < age < REF_MAX_AGE_S:
            st.reference_late += 1
            return False
        age = max(age, 0.0)
        self._propagate_noise()
        if (self.config.reference.temperature_is_air and valid_temperature(temperature_c)
                and not scale.known and t_m - self._ref_k_t > 10.0):
            assert temperature_c is not None
            self._observe_scale(*scale.scale_error_for(temperature_c))
            self._ref_k_t = t_m
        r = ctl.noise_var
        if not ctl.offset_known:
            self._relearn_reference_offset(flt, y, age)
            ctl.offset_known = True
        d = self._fuse_offset_source(
            ctl, t_m, y, r, lambda: reference_row(flt, age),
            lambda: self._relearn_reference_offset(flt, y, age))
        if d == OffsetDecision.REJECT:
            st.reference_rejected += 1
            return False
        st.reference_steps += d == OffsetDecision.RELEARN
        if d == OffsetDecision.RELEARN:
            self.weather_power.restart()
        if ctl.status.fused:
            st.reference_fused += 1
            self.weather_power.update(t_m, y, r)
        return ctl.status.fused

    def _fuse_offset_source(
        self, ctl: ReferenceControl | GnssControl, t: float, z: float, r: float,
        row: Callable[[], tuple[Row, float]], relearn: Callable[[], None],
    ) -> OffsetDecision:
        """Gate and fuse a sample of a source with an offset of its own (reference, GNSS):
        its control decides, a lasting step re-learns the offset first; the control's
        status record says whether it was fused."""
        flt = self.filter
        assert flt is not None
        hrow, pred = row()
        inn = flt.innovate(hrow, pred, z, r)
        decision = ctl.decide(t, z, inn)
        if decision == OffsetDecision.REJECT:
            return decision
        if decision == OffsetDecision.RELEARN:
            relearn()
            hrow, pred = row()
            inn = flt.innovate(hrow, pred, z, r)
        if self._fuse(flt, inn, t):
            ctl.fused(t)
        return decision

    def _relearn_reference_offset(self, flt: HeightFilter, y: float, age: float) -> None:
        w_then = flt.mean(W_) - flt.mean(WD_) * age
        self._modify(lambda f: f.reset_state(R_, y - w_then, _UNKNOWN_VAR))

    def _observe_scale(self, k: float, var: float) -> None:
        """A known air temperature observes the scale error directly: z = k."""
        flt = self.filter
        assert flt is not None
        if flt.fuse(flt.innovate(_SCALE_ROW, flt.mean(K_), k, var)) and self._recorder is not None:
            self._recorder.fused()
        self._constrain_scale(flt)

    # ---------------------------------------------------------------- GNSS
    def gnss(self, t: float, alt_amsl_m: float, vacc_m: float | None = None) -> bool:
        """GNSS altitude (m) with its vertical accuracy (1σ m, None when not reported)."""
        gc = self.config.gnss
        ctl = self.gnss_ctl
        st = self.stats
        if not gc.enabled:
            return False
        if not ctl.accept(t, alt_amsl_m, vacc_m):
            st.gnss_invalid = ctl.n_invalid + ctl.n_bad_accuracy
            return False
        flt = self.filter
        if flt is None:
            st.gnss_early += 1
            return False
        if not gc.with_reference and self.ref_ctl.state(self.t) == ReferenceState.ACTIVE:
            st.gnss_skipped += 1
            return False
        if self._reset_pending is not None and t - self.last_reset_t < self.config.baro.timeout_s:
            # height and speed were re-initialised: the barometer sets the height again
            # (GNSS's datum and slow error would set it metres off); GNSS waits for it as
            # long as a live barometer can take to speak, then may set it itself
            st.gnss_early += 1
            return False
        age = ctl.age(self.t, t)
        if age is None:
            st.gnss_early += 1
            return False
        ctl.learn(t, alt_amsl_m - self._dr_height(age))
        self._propagate_noise()
        r = ctl.noise_var
        if not ctl.datum_known:
            self._relearn_gnss_datum(flt, alt_amsl_m, age)
            ctl.datum_known = True
        d = self._fuse_offset_source(
            ctl, t, alt_amsl_m, r, lambda: gnss_row(flt, age),
            lambda: self._relearn_gnss_datum(flt, alt_amsl_m, age))
        if d == OffsetDecision.REJECT:
            st.gnss_rejected += 1
            return False
        st.gnss_steps += d == OffsetDecision.RELEARN
        if ctl.status.fused:
            st.gnss_used += 1
        return ctl.status.fused

    def _relearn_gnss_datum(self, flt: HeightFilter, z: float, age: float) -> None:
        var_e = self.gnss_ctl.slow_error_var
        h_then = flt.h - flt.v * age

        def reset(f: HeightFilter) -> None:
            f.reset_state(GE_, 0.0, var_e)
            f.reset_state(GA_, z - h_then, _UNKNOWN_VAR)

        self._modify(reset)

    # ================================================================ outputs
    @property
    def height(self) -> float:
        return self.filter.h + self._offset if self.filter is not None else math.nan

    @property
    def vz(self) -> float:
        return self.filter.v if self.filter is not None else math.nan

    @property
    def height_std(self) -> float:
        return (
            math.sqrt(max(self.filter.output_height_var(), 0.0)) if self.filter is not None
            else math.inf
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
    def baro_drift(self) -> float:
        """The vehicle barometer's own drift d (m)."""
        return float(self.filter.state()[D_]) if self.filter is not None else 0.0

    @property
    def weather(self) -> float:
        """The weather's apparent height w (m): what the pressure change since the start
        makes a barometer read."""
        return self.filter.state()[W_] if self.filter is not None else 0.0

    @property
    def baro_bias(self) -> float:
        """The barometer's offset from the height: its own drift plus the weather (m)."""
        if self.filter is None:
            return 0.0
        x = self.filter.state()
        return float(x[D_] + x[W_])

    @property
    def scale_error(self) -> float:
        """The learned barometric scale error k (the barometer reads (1 + k)·h)."""
        return self.filter.mean(K_) if self.filter is not None else 0.0

    @property
    def baro_height(self) -> float:
        return self._baro_h + self._offset

    @property
    def reference_correction(self) -> float:
        """What the weather state removes from the barometric height (m, added to it)."""
        return -self.weather

    @property
    def innovation(self) -> float:
        """The last barometer innovation (m): measured minus predicted."""
        v = self.baro_ctl.status.innovation
        return v if math.isfinite(v) else 0.0

    @property
    def accel_up(self) -> float:
        return self._accel_up

    @property
    def vibration_std(self) -> float:
        """The accelerometer's per-sample noise the filter uses (learned, vibration
        included; see :meth:`_accel_var`), m/s²."""
        return math.sqrt(self._accel_var())

    @property
    def temperature(self) -> TemperatureInfo:
        k = self.scale_error
        return TemperatureInfo(self.scale.effective_temperature_c(k), self.scale.source)

    def status(self, source: str) -> AidSourceStatus:
        """The status record of one source: ``baro``, ``reference``, ``gnss`` or
        ``zero_velocity`` (PX4 EstimatorAidSource1d's fields)."""
        if source == "baro":
            return self.baro_ctl.status
        if source == "reference":
            return self.ref_ctl.status
        if source == "gnss":
            return self.gnss_ctl.status
        if source == "zero_velocity":
            return self.rest.status
        raise KeyError(source)

    def diagnostics_row(self) -> tuple[float, ...]:
        """The values of :data:`DIAGNOSTIC_COLUMNS`, in order (booleans as 0/1)."""
        out: list[float] = []
        for s in SOURCES:
            st = self.status(s)
            out += [st.innovation, st.innovation_variance, st.test_ratio,
                    float(st.innovation_rejected), float(st.fused), st.observation_variance]
        out += [math.sqrt(self.baro_ctl.noise_var), math.sqrt(self.ref_ctl.noise_var),
                math.sqrt(self.gnss_ctl.noise_var), self.vibration_std, self.scale_error,
                self.weather, self.baro_drift, float(self.height_resets), self.last_reset_m,
                math.sqrt(self.weather_rate_walk_var)]
        return tuple(out)

    @property
    def weather_rate_walk_var(self) -> float:
        """The random walk of the weather's rate in use now (m²/s³): the configured one,
        or what the reference's series made more probable (:mod:`fusion.filters.weather_power`)."""
        if self._learn_weather and self.ref_ctl.state(self.t) == ReferenceState.ACTIVE:
            return self.weather_power.q_rate
        return self._q_fixed[3]

    @property
    def health(self) -> Health:
        return self.health_at(self.t)

    def health_at(self, t: float) -> Health:
        """Health flags as of vehicle time t (t later than the newest sample shows
        time-outs)."""
        if self.filter is None:
            return Health.NONE
        return Health(self._health_bits(t, self.height_std))

    def _health_bits(self, t: float, height_std: float) -> int:
        """:meth:`health_at` as a plain int (IntFlag arithmetic is slow), with σ_h now
        given (it is read twice)."""
        flt = self.filter
        assert flt is not None
        h = _INITIALISED
        fc = self.config.filter
        if t - self._last_imu_t > fc.imu_timeout_s:
            h |= _IMU_TIMEOUT
        ctl = self.baro_ctl
        if ctl.timed_out(t) or ctl.stuck:
            h |= _BARO_TIMEOUT
        if ctl.state != BaroState.OK:
            h |= _BARO_REJECTING
            if ctl.state == BaroState.FAULT:
                h |= _BARO_FAULT
            if ctl.rejected_too_long(t, height_std):
                h |= _BARO_REJECTED_TOO_LONG
        state = self.ref_ctl.state(t)
        if state == ReferenceState.ACTIVE:
            h |= _REFERENCE_ACTIVE
        elif state != ReferenceState.NONE:
            h |= _REFERENCE_LOST
        if self.gnss_ctl.active(t):
            h |= _GNSS_ACTIVE
        if self.rest.at_rest(t) and t - self.rest.status.time_last_fuse < 0.5:
            h |= _AT_REST
        if self._in_ground_effect(flt):
            h |= _GROUND_EFFECT
        if t < self._reset_flag_until:
            h |= _BARO_RESET
        if self._converged(t, height_std):
            h |= _CONVERGED
        return h

    def _converged(self, t: float, std: float) -> bool:
        """Converged once σ (``std``, σ_h now) fell below ``converged_height_std_m`` after
        the minimum time; latched, so that the slow, honest growth of σ without a reference
        does not silence the output — lost only when σ exceeds ``converged_lost_std_m``
        (divergence)."""
        fc = self.config.filter
        if self._converged_latch:
            if std > fc.converged_lost_std_m:
                self._converged_latch = False
        elif t - self._t_init >= fc.converged_min_time_s and std < fc.converged_height_std_m:
            self._converged_latch = True
        return self._converged_latch

    def track_row(self) -> tuple[float, ...]:
        """What the replayed track records at every IMU sample, in one pass:
        (t, height, vz, Var(h), baro_height, reference_correction, accel_bias, baro_bias,
        health as an int, innovation) — exactly the properties' values (:attr:`height`,
        :attr:`vz`, ``filter.output_height_var()``, ... :attr:`health`), without building the
        full state vector or reading σ_h twice. Only once the filter runs."""
        flt = self.filter
        assert flt is not None
        var = flt.output_height_var()
        # the barometer's drift and the weather now, as ``filter.state()`` brings them
        d, w = flt.mean(D_), flt.mean(W_)
        tau = flt.pending
        if tau > 0.0:
            d += flt.mean(DD_) * tau
            w += flt.mean(WD_) * tau
        v = self.baro_ctl.status.innovation
        t = self.t
        off = self._offset
        return (t, flt.h + off, flt.v, var, self._baro_h + off, -w, flt.ba,
                d + w, self._health_bits(t, math.sqrt(max(var, 0.0))),
                v if math.isfinite(v) else 0.0)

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
            innovation_m=self.innovation,
            height_resets=self.height_resets,
            last_reset_m=self.last_reset_m,
        )

    def estimate_at(self, t: float) -> Estimate:
        """The estimate predicted to vehicle time ``t`` (at or after the newest sample)
        without changing the filter; σ grows as the module docstring says."""
        e = self.estimate()
        flt = self.filter
        if flt is None or not math.isfinite(t) or t <= self.t:
            return e
        tau = t - self.t
        sp = self.config.filter.pause_accel_std_mps2
        e.t = t
        e.height_m = e.height_m + flt.v * tau
        e.height_std_m = math.sqrt(max(flt.output_height_var(tau), 0.0)
                                   + (0.5 * sp * tau * tau) ** 2)
        e.vz_std_mps = math.sqrt(max(flt.velocity_var(tau), 0.0) + (sp * tau) ** 2)
        e.health = self.health_at(t)
        return e

    def info(self) -> dict[str, str]:
        """Which calibration, gravity, barometric scale and noises the estimator uses, and
        where each came from (for summaries)."""
        sc = self.scale
        k = self.scale_error
        sk = math.sqrt(max(self.filter.var(K_), 0.0)) if self.filter is not None else sc.prior_std
        return {
            "calibration": self.calibration_source,
            "gravity": f"{self.gravity:.5f} m/s² ({self.gravity_source})",
            "temperature": f"{sc.temperature_c:.1f} °C ({sc.source})",
            "scale": (f"{sc.scale_m:.1f} m per unit ln(P₀/P) from {sc.source}, "
                      f"{sc.temperature_c:.1f} °C; learned scale error {100 * k:+.2f} % "
                      f"± {100 * sk:.2f} % (effective {sc.effective_temperature_c(k):.1f} °C)"),
            "baro_formula": self.config.baro.formula,
            "noise": (f"baro {math.sqrt(self.baro_ctl.noise_var):.3f} m, reference "
                      f"{math.sqrt(self.ref_ctl.noise_var):.3f} m, gnss "
                      f"{math.sqrt(self.gnss_ctl.noise_var):.3f} m, accel "
                      f"{self.vibration_std:.3f} m/s² (learned; configured values are priors)"),
            "reference": self.ref_ctl.state(self.t),
            "gnss": (f"fused {self.stats.gnss_used}" if self.stats.gnss_used
                     else "not fused"),
            "height_resets": str(self.height_resets),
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
            # l has no dynamics: its smoothed mean at every instant is the last one
            "height": np.array(self._rec_h) + sm["corr_h"] + self._offset,
            "vz": np.array(self._rec_v) + sm["corr_v"],
            "height_std": sm["height_std"],
        }
