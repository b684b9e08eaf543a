"""Sensor grades and the individual error models of the simulator.

Accelerometer (the paper's eq. 2), per axis in body FRD::

    y = diag(k)·f + b(t) + n + v(t)
    f = R_bodyFromNED · (a_ned − g_ned),   g_ned = (0, 0, g)

with k the per-axis gain (1 + gain error), b(t) = b₀ + a random walk (bias instability),
n white noise and v(t) the motor vibration (armed only). R_bodyFromNED is the transpose of
:func:`fusion.frames.rotation_from_euler` (body→NED, ZYX); :func:`rotation_body_to_ned` is
its vectorised twin. g is the site's WGS-84 normal gravity
(:func:`fusion.atmosphere.normal_gravity`), not 9.80665.

Barometer: the pressure of an isothermal atmosphere at the air temperature T,
``P = P₀(t)·exp(−h/H)``, ``H = R_d·T/g₀`` (:func:`fusion.atmosphere.isothermal_pressure`),
where P₀(t) is the pressure at the start level carrying the weather. The sensor errors are
modelled as height errors e(t) (metres) and enter as ``P·exp(−e/H)``; the reading is then
quantised. Each error source is its own small function below.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# --------------------------------------------------------------------------- grades


@dataclass(frozen=True)
class VibrationModel:
    """Motor vibration seen by the accelerometer while armed.

    ``n_motors`` rotors turn at ``rotor_hover_hz·(1 + spread_i)·√(thrust ratio)`` (thrust ∝
    rpm²); each contributes a sinusoid at the rotor frequency and at the blade-pass frequency
    (``blades ×``), evaluated at the IMU sample times, so they alias as a 200 Hz IMU would
    alias them. Amplitudes (per axis, m/s², at hover thrust) scale with the thrust ratio; the
    broadband part is white noise of ``broadband_mps2`` (1σ per axis) times the thrust ratio.
    """

    rotor_hover_hz: float = 0.0
    blades: int = 2
    n_motors: int = 4
    rotor_spread: float = 0.03
    rotor_amp_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    blade_amp_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    broadband_mps2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_broadband_rps: float = 0.0

    @property
    def active(self) -> bool:
        return self.rotor_hover_hz > 0.0 and (
            any(self.rotor_amp_mps2) or any(self.blade_amp_mps2) or any(self.broadband_mps2)
        )


@dataclass(frozen=True)
class GnssModel:
    """GNSS altitude (GPS_RAW_INT ``alt``/``v_acc``): the true altitude above mean sea level
    plus a Gauss-Markov error (1σ ``correlated_m``, time constant ``tau_s``: multipath,
    satellite geometry) plus white noise ``white_m``; the receiver reports a vertical accuracy
    of ``vacc_factor × √(correlated² + white²)`` (receivers are seldom exact about it)."""

    rate_hz: float = 5.0
    correlated_m: float = 1.0
    tau_s: float = 100.0
    white_m: float = 0.3
    vacc_factor: float = 1.0

    @property
    def std_m(self) -> float:
        return float(np.hypot(self.correlated_m, self.white_m))


@dataclass(frozen=True)
class SensorGrade:
    """All sensor parameters of one hardware class. Ranges are (min, max) of a magnitude
    drawn uniformly with a random sign per axis."""

    name: str
    # IMU
    imu_rate_hz: float = 200.0
    imu_jitter_s: float = 0.0  # 1σ timestamp jitter (clipped to ±0.3 sample)
    accel_noise_std_mps2: float = 0.01  # white, per sample, per axis
    accel_bias_range_mps2: tuple[float, float] = (0.02, 0.05)
    accel_gain_error_range: tuple[float, float] = (0.001, 0.003)
    accel_bias_instability_mps2_sqrt_s: float = 2e-4  # random walk σ growth per √s
    gyro_noise_std_rps: float = 0.005
    gyro_bias_std_rps: float = 0.002
    vibration: VibrationModel = field(default_factory=VibrationModel)
    # AHRS
    attitude_rate_hz: float = 200.0
    ahrs_tilt_error_max_deg: float = 0.5  # bound of the roll/pitch error
    ahrs_tilt_noise_deg: float = 0.02  # white part of the error
    # barometer
    baro_rate_hz: float = 7.0
    baro_noise_std_m: float = 1.0
    baro_resolution_m: float = 0.2  # quantisation step of the pressure reading, in metres
    baro_jitter_s: float = 0.0
    baro_die_offset_c: float = 3.0  # die temperature above air when powered
    baro_arm_heating_c: float = 0.0  # further die heating when armed (first order)
    baro_heating_tau_s: float = 240.0
    thermal_drift_range_m: tuple[float, float] = (0.0, 0.0)  # offset at full heating
    prop_wash_m: float = 0.0  # height offset at hover thrust while armed
    airspeed_coeff_m_per_mps2: float = 0.0  # static-port error ∝ horizontal speed²
    ground_effect_m: float = 0.0  # height error at the ground at hover thrust (reads low)
    ground_effect_scale_m: float = 0.3  # e-folding height of the ground effect
    idle_thrust_ratio: float = 0.25  # armed on the ground: motors at idle
    # ground reference barometer
    reference_rate_hz: float = 10.0
    reference_noise_std_m: float = 0.3
    reference_resolution_m: float = 0.02
    reference_latency_s: tuple[float, float] = (0.05, 0.15)
    reference_temp_noise_c: float = 0.05
    reference_die_offset_c: float = 0.0  # the ground barometer's die above the air (sun, board)
    # GNSS altitude (None: no receiver)
    gnss: GnssModel | None = None


PAPER = SensorGrade(
    name="paper",
    imu_rate_hz=200.0,
    accel_noise_std_mps2=0.01,
    accel_bias_range_mps2=(0.02, 0.05),
    accel_gain_error_range=(0.001, 0.003),
    # in-run bias stability of an industrial MEMS IMU (the paper's Xsens MTi class): the
    # bias calibrated before a run holds to ~0.2 mg over its 100 s, as the paper assumes
    accel_bias_instability_mps2_sqrt_s=2e-5,
    gyro_noise_std_rps=0.01,
    gyro_bias_std_rps=0.002,
    attitude_rate_hz=200.0,
    ahrs_tilt_error_max_deg=0.5,
    baro_rate_hz=7.0,
    baro_noise_std_m=1.0,
    baro_resolution_m=0.2,
    baro_die_offset_c=3.0,
)
"""The paper's hardware (Xsens MTi-class IMU at 200 Hz and its MEMS pressure sensor at
7 Hz, ~1 m noise, 0.2 m resolution). Handheld / body-worn: no motors."""

MULTICOPTER = SensorGrade(
    name="multicopter",
    imu_rate_hz=200.0,
    imu_jitter_s=1e-4,
    accel_noise_std_mps2=0.02,
    accel_bias_range_mps2=(0.05, 0.25),
    accel_gain_error_range=(0.002, 0.008),
    accel_bias_instability_mps2_sqrt_s=1e-3,
    gyro_noise_std_rps=0.005,
    gyro_bias_std_rps=0.01,
    vibration=VibrationModel(
        rotor_hover_hz=80.0,
        blades=2,
        n_motors=4,
        rotor_spread=0.03,
        rotor_amp_mps2=(0.25, 0.25, 0.40),
        blade_amp_mps2=(0.15, 0.15, 0.35),
        broadband_mps2=(0.15, 0.15, 0.25),
        gyro_broadband_rps=0.02,
    ),
    attitude_rate_hz=100.0,
    ahrs_tilt_error_max_deg=1.0,
    ahrs_tilt_noise_deg=0.03,
    baro_rate_hz=50.0,
    baro_noise_std_m=0.15,
    baro_resolution_m=0.01,
    baro_jitter_s=2e-4,
    baro_die_offset_c=6.0,
    baro_arm_heating_c=12.0,
    baro_heating_tau_s=240.0,
    thermal_drift_range_m=(0.5, 1.0),
    prop_wash_m=0.15,
    airspeed_coeff_m_per_mps2=0.002,
    ground_effect_m=0.5,
    ground_effect_scale_m=0.3,
    idle_thrust_ratio=0.25,
)
"""A current multicopter flight controller: ICM-4xxxx-class IMU at 200 Hz (HIGHRES_IMU),
MS5611/BMP388-class barometer at 50 Hz (~0.15 m noise, ~0.01 m resolution)."""

GRADES = {"paper": PAPER, "multicopter": MULTICOPTER}


# --------------------------------------------------------------------------- helpers


def signed_uniform(rng: np.random.Generator, lo: float, hi: float, size: int = 3) -> np.ndarray:
    """Magnitudes uniform in [lo, hi] with random signs."""
    mag = rng.uniform(lo, hi, size)
    out: np.ndarray = mag * rng.choice([-1.0, 1.0], size)
    return out


def sample_times(rng: np.random.Generator, duration: float, rate_hz: float, jitter_s: float,
                 t0: float = 0.0) -> np.ndarray:
    """Sample times ``t0 + k/rate`` on [t0, duration) with clipped Gaussian jitter (strictly
    increasing: the jitter never exceeds ±0.3 sample periods)."""
    dt = 1.0 / rate_hz
    t = t0 + np.arange(int(np.floor((duration - t0) * rate_hz)) + 1) * dt
    t = t[t < duration]
    if jitter_s > 0.0:
        t = t + np.clip(rng.normal(0.0, jitter_s, t.size), -0.3 * dt, 0.3 * dt)
        t[0] = max(t[0], 0.0)
    return t


def rotation_body_to_ned(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Vectorised :func:`fusion.frames.rotation_from_euler`: (n, 3, 3) body→NED (ZYX)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    r = np.empty((np.size(roll), 3, 3))
    r[:, 0, 0] = cp * cy
    r[:, 0, 1] = sr * sp * cy - cr * sy
    r[:, 0, 2] = cr * sp * cy + sr * sy
    r[:, 1, 0] = cp * sy
    r[:, 1, 1] = sr * sp * sy + cr * cy
    r[:, 1, 2] = cr * sp * sy - sr * cy
    r[:, 2, 0] = -sp
    r[:, 2, 1] = sr * cp
    r[:, 2, 2] = cr * cp
    return r


def specific_force_body(acc_ned: np.ndarray, gravity: np.ndarray | float,
                        r_body_to_ned: np.ndarray) -> np.ndarray:
    """True specific force in body FRD: ``f = Rᵀ·(a_ned − (0, 0, g))``, shape (n, 3)."""
    f_ned = np.array(acc_ned, dtype=float, copy=True)
    f_ned[:, 2] -= gravity
    out: np.ndarray = np.einsum("nji,nj->ni", r_body_to_ned, f_ned)
    return out


def vertical_accel_up(r_body_to_ned: np.ndarray, f_body: np.ndarray,
                      gravity: np.ndarray | float) -> np.ndarray:
    """The paper's eq. 1, up-positive, vectorised: ``−(r_d·f + g)``."""
    out: np.ndarray = -(np.einsum("ni,ni->n", r_body_to_ned[:, 2, :], f_body) + gravity)
    return out


# --------------------------------------------------------------------------- IMU errors


def accel_bias_walk(rng: np.random.Generator, t: np.ndarray, b0: np.ndarray,
                    sigma_sqrt_s: float) -> np.ndarray:
    """Bias b(t) = b₀ + random walk: increments N(0, σ²·Δt) per axis, shape (n, 3)."""
    b = np.broadcast_to(np.asarray(b0, dtype=float), (t.size, 3)).copy()
    if sigma_sqrt_s > 0.0 and t.size > 1:
        dt = np.diff(t)
        steps = rng.standard_normal((t.size - 1, 3)) * (sigma_sqrt_s * np.sqrt(dt))[:, None]
        b[1:] += np.cumsum(steps, axis=0)
    return b


def white_noise(rng: np.random.Generator, n: int, std: float | np.ndarray) -> np.ndarray:
    """Per-axis white noise (n, 3) of 1σ ``std``."""
    out: np.ndarray = rng.standard_normal((n, 3)) * np.asarray(std, dtype=float)
    return out


def vibration(rng: np.random.Generator, t: np.ndarray, thrust_ratio: np.ndarray,
              model: VibrationModel) -> tuple[np.ndarray, np.ndarray]:
    """Accelerometer vibration (n, 3) m/s² and gyro vibration (n, 3) rad/s.

    Rotor phase = 2π∫f dt (cumulative trapezoid), so the tone sweeps with the thrust; zero
    where the thrust ratio is zero (disarmed).
    """
    n = t.size
    acc = np.zeros((n, 3))
    gyro = np.zeros((n, 3))
    if not model.active or n == 0:
        return acc, gyro
    thr = np.clip(thrust_ratio, 0.0, None)
    dt = np.diff(t, prepend=t[0])
    base_hz = model.rotor_hover_hz * np.sqrt(thr)
    # phase of the nominal rotor: cumulative trapezoid of the frequency
    cyc = np.concatenate([[0.0], np.cumsum(0.5 * (base_hz[1:] + base_hz[:-1]) * dt[1:])])
    amp_r = np.asarray(model.rotor_amp_mps2) / np.sqrt(model.n_motors)
    amp_b = np.asarray(model.blade_amp_mps2) / np.sqrt(model.n_motors)
    for _ in range(model.n_motors):
        k = 1.0 + rng.uniform(-model.rotor_spread, model.rotor_spread)
        ph = rng.uniform(0.0, 2 * np.pi, (2, 3))
        rotor = 2 * np.pi * k * cyc
        acc += thr[:, None] * amp_r * np.sin(rotor[:, None] + ph[0])
        acc += thr[:, None] * amp_b * np.sin(model.blades * rotor[:, None] + ph[1])
    acc += thr[:, None] * rng.standard_normal((n, 3)) * np.asarray(model.broadband_mps2)
    gyro += thr[:, None] * rng.standard_normal((n, 3)) * model.gyro_broadband_rps
    return acc, gyro


def ahrs_tilt_error(rng: np.random.Generator, t_att: np.ndarray, max_deg: float,
                    noise_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """AHRS roll and pitch errors (rad) at the attitude times: a constant offset (up to 55 %
    of the bound), a slow sinusoid (period 60–300 s, up to 30 %) and white noise, clipped so
    that |error| < ``max_deg``."""
    out = []
    for _ in range(2):
        c = rng.uniform(-0.55, 0.55) * max_deg
        a = rng.uniform(0.0, 0.30) * max_deg
        period = rng.uniform(60.0, 300.0)
        ph = rng.uniform(0.0, 2 * np.pi)
        e = c + a * np.sin(2 * np.pi * t_att / period + ph) + rng.normal(0.0, noise_deg, t_att.size)
        out.append(np.radians(np.clip(e, -0.98 * max_deg, 0.98 * max_deg)))
    return out[0], out[1]


# --------------------------------------------------------------------------- armed state


def armed_at(t: np.ndarray, transitions: np.ndarray) -> np.ndarray:
    """Armed state (bool) at times t from (A, 2) rows (t, armed) (first row at t = 0)."""
    idx = np.searchsorted(transitions[:, 0], t, side="right") - 1
    out: np.ndarray = transitions[np.clip(idx, 0, None), 1] > 0.5
    return out


def first_order_response(t: np.ndarray, transitions: np.ndarray, tau_s: float) -> np.ndarray:
    """x(t) of ``τ·ẋ = u − x``, x(0) = 0, for the piecewise-constant input u = armed."""
    x = np.zeros_like(t, dtype=float)
    x_start = 0.0
    bounds = [*transitions[:, 0].tolist(), np.inf]
    for i in range(len(transitions)):
        t0, t1, u = bounds[i], bounds[i + 1], float(transitions[i, 1])
        m = (t >= t0) & (t < t1)
        x[m] = u + (x_start - u) * np.exp(-(t[m] - t0) / tau_s)
        if np.isfinite(t1):
            x_start = u + (x_start - u) * np.exp(-(t1 - t0) / tau_s)
    return x


def thrust_ratio(armed: np.ndarray, on_ground: np.ndarray, f_ned_norm: np.ndarray,
                 gravity: np.ndarray | float, idle: float) -> np.ndarray:
    """Thrust / (m·g): 0 disarmed, idle on the ground, |a − g|/g airborne."""
    airborne = f_ned_norm / gravity
    return np.where(armed, np.where(on_ground, idle, airborne), 0.0)


# --------------------------------------------------------------------------- baro errors


def weather_p0(t: np.ndarray, p0_pa: float, drift_pa_per_h: float, front_pa: float = 0.0,
               front_t_s: float = 0.0, front_tau_s: float = 120.0) -> np.ndarray:
    """Start-level pressure: linear drift plus a weather front
    ``front_pa·½(tanh((t − t_f)/τ_f) − tanh(−t_f/τ_f))`` (a change of ≈ front_pa centred
    at t_f, zero at t = 0)."""
    p = p0_pa + drift_pa_per_h * t / 3600.0
    if front_pa != 0.0:
        at_zero = np.tanh(-front_t_s / front_tau_s)  # so that P₀(0) = p0_pa
        p = p + front_pa * 0.5 * (np.tanh((t - front_t_s) / front_tau_s) - at_zero)
    return p


def die_temperature(air_c: float, offset_c: float, heating_c: float,
                    heat_state: np.ndarray) -> np.ndarray:
    """Onboard baro die temperature: air + powered offset + arm heating·x(t) (x from
    :func:`first_order_response`). Warmer than the air, and rising after arming."""
    return air_c + offset_c + heating_c * np.asarray(heat_state, dtype=float)


def thermal_drift_m(heat_state: np.ndarray, full_scale_m: float) -> np.ndarray:
    """Height error of the onboard baro that follows its die heating after arming (slow
    exponential towards ``full_scale_m``)."""
    return full_scale_m * heat_state


def prop_wash_m(thrust: np.ndarray, v_horizontal: np.ndarray, armed: np.ndarray,
                hover_m: float, airspeed_coeff: float) -> np.ndarray:
    """Static-pressure error from the rotor flow (∝ thrust ratio) and the airframe's
    dynamic pressure (∝ horizontal speed²) while armed; reads high (positive)."""
    return np.where(armed, hover_m * thrust + airspeed_coeff * v_horizontal**2, 0.0)


def ground_effect_m(height_above_ground: np.ndarray, thrust: np.ndarray, armed: np.ndarray,
                    at_ground_m: float, scale_m: float) -> np.ndarray:
    """Overpressure under the rotors near the ground: the baro reads low by up to
    ``at_ground_m``·thrust, decaying as exp(−h/scale) (≈ nothing above ~1 m)."""
    hag = np.clip(height_above_ground, 0.0, None)
    return np.where(armed, -at_ground_m * np.minimum(thrust, 1.5) * np.exp(-hag / scale_m), 0.0)


def gauss_markov(rng: np.random.Generator, t: np.ndarray, std: float,
                 tau_s: float) -> np.ndarray:
    """First-order Gauss-Markov process of stationary 1σ ``std`` and time constant
    ``tau_s`` at the times ``t`` (exact discretisation; starts in its stationary law)."""
    x = np.empty(t.size)
    if t.size == 0:
        return x
    x[0] = rng.normal(0.0, std)
    phi = np.exp(-np.diff(t) / tau_s)
    w = rng.standard_normal(t.size - 1) * std * np.sqrt(1.0 - phi * phi)
    for i in range(1, t.size):
        x[i] = phi[i - 1] * x[i - 1] + w[i - 1]
    return x


def quantise(x: np.ndarray, step: float) -> np.ndarray:
    """Round a reading to its resolution (step <= 0: unchanged)."""
    if step <= 0.0:
        return np.asarray(x, dtype=float).copy()
    return np.round(np.asarray(x) / step) * step
