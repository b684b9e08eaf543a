"""Estimator configuration: plain dataclasses with defaults that work on a multicopter.

companion/config.py fills these from TOML (``[filter]``, ``[baro]``, ``[reference]``,
``[gnss]``, ``[zero_velocity]``, ``[calibration]``, ``[site]`` tables); every field has a
default. Noises given here are *priors*: the estimator learns each sensor's noise from the
data (:mod:`fusion.noise`) and keeps it within the configured bounds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fusion.imu_model import AccelCalibration


@dataclass(slots=True)
class FilterConfig:
    """The default filter (height, speed, accel bias, baro drift, weather, scale, ...)."""

    accel_noise_mps2: float = 0.05  # prior of the per-sample vertical accel noise (1σ)
    learn_accel_noise: bool = True  # learn it (vibration included) from the data
    accel_noise_tau_s: float = 1.0  # time constant of the learned accel noise
    accel_noise_min_mps2: float = 0.002  # bounds of the learned accel noise
    accel_noise_max_mps2: float = 30.0
    adapt_imu_noise: bool = True  # scale the IMU's noises up when the barometer disagrees
    tilt_error_std_rad: float = 0.0175  # AHRS inclination error (1σ), 1°
    accel_bias_init_std_mps2: float = 0.5  # prior 1σ of the accel bias (uncalibrated)
    accel_bias_calibrated_std_mps2: float = 0.01  # the same after a static calibration
    accel_bias_instability_mps2: float = 0.002  # bias random walk, σ per √s, at most ...
    accel_bias_instability_min_mps2: float = 0.0005  # ... and at least; between, sized
    accel_bias_instability_per_noise: float = 0.17  # for the IMU class: this × its noise
    baro_drift_m_per_sqrt_s: float = 0.02  # the vehicle baro's own drift (thermal, wash)
    baro_drift_rate_change_mps_per_sqrt_s: float = 1e-4  # random walk of the drift's rate
    init_baro_drift_rate_std_mps: float = 0.002  # prior 1σ of the drift's rate
    weather_m_per_sqrt_s: float = 0.02  # random walk of the weather's apparent height
    weather_rate_change_mps_per_sqrt_s: float = 3e-5  # random walk of the weather's rate
    init_weather_rate_std_mps: float = 0.005  # prior 1σ of the weather's rate (~2 hPa/h)
    unobserved_weather_rate_std_mps: float = 0.02  # the same where nothing observes it
    learn_weather_power: bool = True  # the rate's random walk learned from the reference
    scale_std_standard_atmosphere: float = 0.05  # prior 1σ of the scale error, ISA (±15 K)
    scale_std_air_known: float = 0.005  # the same with a known air temperature
    scale_drift_per_sqrt_s: float = 1e-5  # random walk of the scale error
    scale_limit_sigmas: float = 3.0  # the learned scale error kept within this × its prior
    learn_scale_armed: bool = False  # learn it from the IMU with the motors running too
    thrust_error_std_m: float = 0.2  # prior 1σ of the downwash error, m per g (armed)
    thrust_error_drift_m_per_sqrt_s: float = 1e-3  # its random walk
    init_height_std_m: float = 0.01  # the datum is the start height: known by definition
    init_baro_bias_std_m: float = 0.1  # baro offset at start beyond its noise
    init_vz_std_mps: float = 2.0  # unknown at start: no rest assumed until the data say so
    converged_height_std_m: float = 0.6  # healthy only below this σ ...
    converged_min_time_s: float = 1.5  # ... and after this long since start
    converged_lost_std_m: float = 3.0  # latched until σ exceeds this (divergence)
    imu_timeout_s: float = 0.2
    max_imu_gap_s: float = 0.5  # a larger gap is bridged with an unknown acceleration ...
    gap_accel_mps2: float = 2.0  # ... of this size (1σ) ...
    max_gap_s: float = 2.0  # ... up to this long; longer: re-initialised from the baro
    max_dead_reckoning_s: float = 30.0  # no barometer fused this long: the IMU stops
    #                                      integrating; the height is held until it is back
    pause_accel_std_mps2: float = 1.0  # estimate_at: unknown acceleration in an input pause
    clip_accel_mps2: float = 150.0  # |accel| on any axis at or beyond this: clipping
    vibration_limit_mps2: float = 20.0  # learned accel noise beyond this: the IMU is suspect


@dataclass(slots=True)
class BaroConfig:
    """The vehicle's barometer."""

    noise_m: float = 0.5  # prior 1σ barometric height noise of one sample
    learn_noise: bool = True  # learn it from the data
    noise_tau_s: float = 60.0  # time constant of the learned noise
    min_noise_m: float = 0.01  # bounds of the learned noise
    max_noise_m: float = 5.0
    delay_s: float = 0.0  # the reading describes the height this long before its time stamp
    formula: str = "hypsometric"  # "hypsometric" (temperature-aware) or "paper" (eq. 5)
    gate_sigma: float = 5.0  # χ² gate on the normalised innovation (in σ)
    huber_sigma: float = 3.0  # beyond this (inside the gate) a sample is down-weighted
    fault_after_s: float = 2.0  # consistent rejections this long: a fault (or IMU wrong)
    reject_timeout_s: float = 5.0  # rejected this long: unhealthy
    fault_max_std_m: float = 3.0  # in a fault, unhealthy once σ exceeds this
    timeout_s: float = 1.0  # no baro this long: unhealthy
    ground_effect_height_m: float = 1.0  # armed below this height: ground effect zone
    ground_effect_noise_m: float = 1.0  # extra σ in the zone
    ground_effect_gate_sigma: float = 8.0
    repeat_is_stale: bool = True  # (driver) an ArduPilot repeat is not a new reading
    stuck_after_s: float = 2.0  # the same value this long: stuck sensor
    min_pressure_pa: float = 10000.0
    max_pressure_pa: float = 120000.0


@dataclass(slots=True)
class ReferenceConfig:
    """The stationary ground reference barometer."""

    enabled: bool = True
    latency_s: float = 0.1  # radio latency removed from the mapped arrival time
    timeout_s: float = 5.0  # no sample this long: reference lost
    noise_m: float = 0.5  # prior 1σ of one sample (apparent height)
    learn_noise: bool = True  # learn it from the data
    noise_tau_s: float = 60.0
    min_noise_m: float = 0.01
    max_noise_m: float = 5.0
    offset_drift_m_per_sqrt_s: float = 0.002  # the reference's own drift
    temperature_is_air: bool = False  # its temperature is the air's (a shaded sensor)
    gate_sigma: float = 5.0
    fault_after_s: float = 5.0  # consistent rejections this long: its offset re-learnt


@dataclass(slots=True)
class GnssConfig:
    """GNSS altitude: bounds the barometer's drift when no reference is heard."""

    enabled: bool = True
    with_reference: bool = True  # also fused while a reference is active
    delay_s: float = 0.0  # the fix describes the height this long before its time stamp
    noise_m: float = 0.3  # prior 1σ of its short-term (white) noise
    learn_noise: bool = True
    min_noise_m: float = 0.1
    max_noise_m: float = 10.0
    default_vacc_m: float = 5.0  # its slow error's 1σ when the receiver reports none
    min_vacc_m: float = 0.3
    max_vacc_m: float = 20.0  # a worse fix is skipped
    error_tau_s: float = 300.0  # correlation time of its slow error
    gate_sigma: float = 5.0
    fault_after_s: float = 5.0  # consistent rejections this long: its datum re-learnt


@dataclass(slots=True)
class ZeroVelocityConfig:
    """Zero-velocity updates at rest."""

    enabled: bool = True
    accel_tol_mps2: float = 0.15  # | |f| − g | below this ...
    gyro_tol_rps: float = 0.05  # ... and |ω| below this ...
    min_duration_s: float = 0.5  # ... for this long: still
    noise_mps: float = 0.002  # residual motion at rest (1σ)
    interval_s: float = 0.02  # between zero-velocity updates
    max_velocity_std_mps: float = 0.15  # rest only once the speed is known this well
    gate_sigma: float = 3.0  # χ² gate on the zero-velocity innovation ...
    min_speed_mps: float = 0.05  # ... that rejects only a real speed
    climb_rate_window_s: float = 2.0  # the barometer's own climb rate (slope over this) ...
    climb_rate_tol_mps: float = 0.05  # ... tolerated beyond 3σ
    creep_min_s: float = 5.0  # a rest this long is checked for a slow climb ...
    creep_tol_mps: float = 0.02  # ... of more than this beyond 4σ (weather is slower)


@dataclass(slots=True)
class SiteConfig:
    latitude_deg: float | None = None
    altitude_m: float | None = None
    air_temperature_c: float | None = None  # known air temperature: sets the baro scale


@dataclass(slots=True)
class EstimatorConfig:
    filter: FilterConfig = field(default_factory=FilterConfig)
    baro: BaroConfig = field(default_factory=BaroConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    zero_velocity: ZeroVelocityConfig = field(default_factory=ZeroVelocityConfig)
    site: SiteConfig = field(default_factory=SiteConfig)
    calibration: AccelCalibration | None = None  # None: raw values, g from site
