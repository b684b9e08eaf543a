"""Estimator configuration: plain dataclasses with defaults that work on a multicopter.

companion/config.py fills these from TOML (``[filter]``, ``[baro]``, ``[reference]``,
``[zero_velocity]``, ``[calibration]``, ``[site]`` tables); every field has a default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from fusion.imu_model import AccelCalibration


@dataclass(slots=True)
class FilterConfig:
    """The default 4-state filter (height, vertical speed, accel bias, baro bias)."""

    accel_noise_mps2: float = 0.05  # floor of the per-sample vertical accel noise (1σ)
    adapt_vibration: bool = True  # raise the accel noise to the measured vibration
    vibration_tau_s: float = 1.0  # time constant of the vibration estimate
    vibration_scale: float = 1.0  # share of vibration variance treated as white accel noise
    tilt_error_std_rad: float = 0.0175  # AHRS inclination error (1σ), 1°
    accel_bias_init_std_mps2: float = 0.5  # prior 1σ of the accel bias (uncalibrated)
    accel_bias_calibrated_std_mps2: float = 0.01  # the same after a static calibration
    accel_bias_instability_mps2: float = 0.002  # bias random walk: σ growth per √s
    # baro drift state b_p: random walk (σ growth per √s), Gauss-Markov if tau is finite
    baro_drift_m_per_sqrt_s: float = 0.03  # no reference: weather and thermal drift in b_p
    baro_drift_with_reference_m_per_sqrt_s: float = 0.02  # thermal drift, prop wash
    baro_bias_tau_s: float = math.inf
    init_height_std_m: float = 0.01  # the datum is the start height: known by definition
    init_baro_bias_std_m: float = 0.1  # baro offset at start beyond its noise
    init_vz_std_mps: float = 0.3
    converged_height_std_m: float = 0.6  # healthy only below this σ ...
    converged_min_time_s: float = 3.0  # ... and after this long since start
    converged_lost_std_m: float = 3.0  # latched until σ exceeds this (divergence)
    imu_timeout_s: float = 0.2
    max_imu_gap_s: float = 0.5  # a larger gap reopens the velocity uncertainty ...
    gap_accel_mps2: float = 2.0  # ... by what this acceleration could do over the gap


@dataclass(slots=True)
class BaroConfig:
    noise_m: float = 0.5  # 1σ barometric height noise of one sample
    delay_s: float = 0.0  # the reading describes the height this long before its time stamp
    formula: str = "hypsometric"  # "hypsometric" (temperature-aware) or "paper" (eq. 5)
    gate_sigma: float = 5.0  # χ² gate on the normalised innovation (in σ)
    reacquire_after_s: float = 2.0  # consistent rejections this long: accept the step
    reject_timeout_s: float = 5.0  # rejected this long: unhealthy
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
    enabled: bool = True
    latency_s: float = 0.1  # radio latency removed from the mapped arrival time
    lowpass_tau_s: float = 5.0  # level-trend time constant: follows a front of ~1 Pa/s
    timeout_s: float = 5.0  # no sample this long: reference lost (held)
    hold_growth_m_per_sqrt_s: float = 0.02  # σ growth of the held correction
    max_hold_s: float = 600.0  # past this, drop the reference for the baro-drift state
    noise_m: float = 0.5


@dataclass(slots=True)
class ZeroVelocityConfig:
    enabled: bool = True
    accel_tol_mps2: float = 0.15  # | |f| − g | below this ...
    gyro_tol_rps: float = 0.05  # ... and |ω| below this ...
    min_duration_s: float = 0.5  # ... for this long: at rest
    noise_mps: float = 0.002  # residual motion at rest (1σ)
    disarmed_is_rest: bool = True
    interval_s: float = 0.02  # between zero-velocity updates


@dataclass(slots=True)
class SiteConfig:
    latitude_deg: float | None = None
    altitude_m: float | None = None
    air_temperature_c: float | None = None  # used when no reference temperature is known


@dataclass(slots=True)
class EstimatorConfig:
    filter: FilterConfig = field(default_factory=FilterConfig)
    baro: BaroConfig = field(default_factory=BaroConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    zero_velocity: ZeroVelocityConfig = field(default_factory=ZeroVelocityConfig)
    site: SiteConfig = field(default_factory=SiteConfig)
    calibration: AccelCalibration | None = None  # None: raw values, g from site
