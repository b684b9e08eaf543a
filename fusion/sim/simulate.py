"""Turn a :class:`~fusion.sim.trajectory.Trajectory` into sensor streams.

The pipeline (all vectorised over the samples):

1. IMU times at the grade's rate; the truth (height, vz, attitude) evaluated there.
2. g(h) = site normal gravity with its free-air gradient (or 9.80665 without ``wrong_g``).
3. ``f = R_bodyFromNED·(a_ned − (0, 0, g))`` through the true attitude;
   ``y = diag(k)·f + b(t) + n + v(t)`` (see :mod:`fusion.sim.sensors`).
4. Gyro = body rate (from the Euler rates) + bias + noise + vibration.
5. AHRS attitude at its own rate = truth + inclination error (< the grade's bound).
6. Barometer at its rate: ``P = quantise(P₀(t)·exp(−(h + e)/H))`` with H = R_d·T_air/g₀,
   P₀(t) the start-level pressure with the weather and e the sum of the sensor's height
   errors (noise, thermal drift, prop wash, ground effect).
7. Ground reference barometer at a fixed height with its own noise, delivered over a radio
   with 50–150 ms latency (arrival times monotonic).

Randomness: one :class:`numpy.random.Generator` (PCG64) per error source, each seeded from
``SeedSequence(seed, spawn_key=(k,))``, so switching one source off leaves the draws of all
the others unchanged (the error budget compares like with like).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from fusion.atmosphere import G0, hypsometric_scale, isa_pressure, normal_gravity
from fusion.sim import sensors as sn
from fusion.sim.dataset import Dataset
from fusion.sim.sensors import SensorGrade
from fusion.sim.trajectory import Kinematics, Trajectory


@dataclass(frozen=True)
class ErrorSources:
    """Which error sources the simulator applies (all on by default).

    * ``inclination``: AHRS roll/pitch error; ``accel_bias``: accelerometer (and gyro) bias
      b₀; ``gain``: per-axis accelerometer gain error; ``wrong_g``: the site's g differs from
      9.80665 (off: g = 9.80665 everywhere); ``baro_noise``: white noise and quantisation of
      both barometers; ``weather``: P₀ drift and front; ``prop_wash``: prop wash, airspeed
      and ground effect on the onboard baro; ``thermal_drift``: onboard baro drift after
      arming; ``vibration``: motor vibration; ``accel_noise``: IMU white noise (accel and
      gyro); ``bias_instability``: accelerometer bias random walk.
    """

    inclination: bool = True
    accel_bias: bool = True
    gain: bool = True
    wrong_g: bool = True
    baro_noise: bool = True
    weather: bool = True
    prop_wash: bool = True
    thermal_drift: bool = True
    vibration: bool = True
    accel_noise: bool = True
    bias_instability: bool = True

    @classmethod
    def none(cls) -> ErrorSources:
        """Every source off: ideal sensors (the consistency tests)."""
        return cls(**{k: False for k in cls.__dataclass_fields__})

    @classmethod
    def only(cls, *names: str) -> ErrorSources:
        """Only the named sources on."""
        cls._check(names)
        return cls(**{k: k in names for k in cls.__dataclass_fields__})

    def without(self, *names: str) -> ErrorSources:
        """A copy with the named sources off."""
        self._check(names)
        d = asdict(self)
        d.update({k: False for k in names})
        return ErrorSources(**d)

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(cls.__dataclass_fields__)

    @classmethod
    def _check(cls, names: tuple[str, ...]) -> None:
        bad = set(names) - set(cls.__dataclass_fields__)
        if bad:
            raise ValueError(f"unknown error sources {sorted(bad)}")


@dataclass(frozen=True)
class Site:
    """Where the scenario happens: latitude/altitude set the true g; the start level's
    pressure (default: ISA at the altitude) and the (isothermal) air temperature set the
    barometric scale height."""

    latitude_deg: float = 52.22
    altitude_m: float = 40.0
    air_temperature_c: float = 25.0
    p_start_pa: float | None = None

    @property
    def p_start(self) -> float:
        return self.p_start_pa if self.p_start_pa is not None else isa_pressure(self.altitude_m)


@dataclass(frozen=True)
class Weather:
    """Start-level pressure change: linear drift plus an optional tanh-shaped front."""

    drift_pa_per_h: float = 0.0
    front_pa: float = 0.0
    front_t_s: float = 0.0
    front_tau_s: float = 120.0


# one independent stream per source (the numbers are part of the reproducibility contract)
_STREAMS = {
    "imu_times": 0, "accel_params": 1, "accel_noise": 2, "bias_walk": 3, "vibration": 4,
    "gyro": 5, "ahrs": 6, "baro_times": 7, "baro_noise": 8, "thermal": 9,
    "reference_times": 10, "reference_noise": 11, "gnss": 12,
}


def _rng(seed: int, stream: str) -> np.random.Generator:
    ss = np.random.SeedSequence(seed, spawn_key=(_STREAMS[stream],))
    return np.random.Generator(np.random.PCG64(ss))


def _gravity(site: Site, height: np.ndarray,
             errors: ErrorSources) -> tuple[np.ndarray, float, float]:
    """True g at each height (site normal gravity + free-air gradient) or g₀."""
    if not errors.wrong_g:
        return np.full(height.shape, G0), G0, 0.0
    g_site = normal_gravity(site.latitude_deg, site.altitude_m)
    grad = normal_gravity(site.latitude_deg, site.altitude_m + 1.0) - g_site
    return g_site + grad * height, g_site, grad


def _thrust(traj: Trajectory, kin: Kinematics, site: Site, armed: np.ndarray,
            grade: SensorGrade) -> np.ndarray:
    """Thrust ratio (drives vibration, prop wash, ground effect). Always from the site's real
    g, so that the ``wrong_g`` switch changes the accelerometer only."""
    gravity, _, _ = _gravity(site, kin.height, ErrorSources())
    f_ned = kin.acc_ned.copy()
    f_ned[:, 2] -= gravity
    on_ground = (kin.height - traj.ground_height) <= 1e-3
    return sn.thrust_ratio(armed, on_ground, np.linalg.norm(f_ned, axis=1), gravity,
                          grade.idle_thrust_ratio)


def simulate(
    name: str,
    traj: Trajectory,
    grade: SensorGrade,
    errors: ErrorSources | None = None,
    seed: int = 0,
    site: Site | None = None,
    weather: Weather | None = None,
    arm_transitions: list[tuple[float, int]] | None = None,
    reference_height_m: float | None = 0.0,
    extra_meta: dict | None = None,
) -> Dataset:
    """Simulate every stream of ``traj`` with sensors of ``grade``.

    ``reference_height_m``: height of the ground barometer relative to the start level
    (None: no reference). ``arm_transitions``: (t, armed) rows; default never armed.
    """
    errors = errors or ErrorSources()
    site = site or Site()
    weather = weather or Weather()
    dur = traj.duration
    if not dur > 0.0 or not math.isfinite(dur):
        raise ValueError(f"trajectory duration must be positive and finite, got {dur}")
    if min(grade.imu_rate_hz, grade.baro_rate_hz, grade.attitude_rate_hz,
           grade.reference_rate_hz) <= 0.0:
        raise ValueError("sensor rates must be positive")
    arm = np.array(arm_transitions or [(0.0, 0)], dtype=float).reshape(-1, 2)
    if arm[0, 0] != 0.0:
        arm = np.vstack([[0.0, 0.0], arm])

    # ---- IMU and truth
    t = sn.sample_times(_rng(seed, "imu_times"), dur, grade.imu_rate_hz, grade.imu_jitter_s)
    n = t.size
    kin = traj.kinematics(t)
    height = kin.height
    roll, pitch, yaw = traj.euler(t)
    rates = traj.body_rates(t)
    g, g_site, g_grad = _gravity(site, height, errors)
    R = sn.rotation_body_to_ned(roll, pitch, yaw)
    f = sn.specific_force_body(kin.acc_ned, g, R)

    rp = _rng(seed, "accel_params")
    gain_err = sn.signed_uniform(rp, *grade.accel_gain_error_range)
    b0_draw = sn.signed_uniform(rp, *grade.accel_bias_range_mps2)
    gyro_bias_draw = rp.normal(0.0, grade.gyro_bias_std_rps, 3)
    k = 1.0 + gain_err if errors.gain else np.ones(3)
    b0 = b0_draw if errors.accel_bias else np.zeros(3)
    gyro_bias = gyro_bias_draw if errors.accel_bias else np.zeros(3)
    sigma_rw = grade.accel_bias_instability_mps2_sqrt_s if errors.bias_instability else 0.0
    bias = sn.accel_bias_walk(_rng(seed, "bias_walk"), t, b0, sigma_rw)

    rn = _rng(seed, "accel_noise")
    acc_noise = sn.white_noise(rn, n, grade.accel_noise_std_mps2)
    gyro_noise = sn.white_noise(rn, n, grade.gyro_noise_std_rps)
    if not errors.accel_noise:
        acc_noise[:] = 0.0
        gyro_noise[:] = 0.0

    armed_imu = sn.armed_at(t, arm)
    thrust = _thrust(traj, kin, site, armed_imu, grade)
    vib_acc, vib_gyro = sn.vibration(_rng(seed, "vibration"), t, thrust, grade.vibration)
    if not errors.vibration:
        vib_acc[:] = 0.0
        vib_gyro[:] = 0.0

    accel = k * f + bias + acc_noise + vib_acc
    gyro = rates + gyro_bias + gyro_noise + vib_gyro
    oracle_up = sn.vertical_accel_up(R, (accel - bias) / k, g)

    # ---- AHRS attitude
    ra = _rng(seed, "ahrs")
    t_att = sn.sample_times(ra, dur, grade.attitude_rate_hz, 0.0)
    att_r, att_p, att_y = traj.euler(t_att)
    e_r, e_p = sn.ahrs_tilt_error(ra, t_att, grade.ahrs_tilt_error_max_deg,
                                  grade.ahrs_tilt_noise_deg)
    if errors.inclination:
        att_r = att_r + e_r
        att_p = att_p + e_p
    attitude = np.column_stack([t_att, att_r, att_p, _wrap(att_y)])

    # ---- onboard barometer
    scale_h = hypsometric_scale(site.air_temperature_c)
    p_start = site.p_start
    t_b = sn.sample_times(_rng(seed, "baro_times"), dur, grade.baro_rate_hz, grade.baro_jitter_s,
                         t0=0.5 / grade.baro_rate_hz)
    kin_b = traj.kinematics(t_b)
    h_b = kin_b.height
    armed_b = sn.armed_at(t_b, arm)
    thrust_b = _thrust(traj, kin_b, site, armed_b, grade)
    p0_b = _p0(t_b, p_start, weather, errors)

    rb = _rng(seed, "baro_noise")
    e_noise = rb.normal(0.0, grade.baro_noise_std_m, t_b.size) if errors.baro_noise \
        else np.zeros(t_b.size)
    heat_b = sn.first_order_response(t_b, arm, grade.baro_heating_tau_s)
    rt = _rng(seed, "thermal")
    drift_full = float(sn.signed_uniform(rt, *grade.thermal_drift_range_m, size=1)[0])
    e_thermal = sn.thermal_drift_m(heat_b, drift_full) if errors.thermal_drift \
        else np.zeros(t_b.size)
    v_h = np.hypot(kin_b.vel_ned[:, 0], kin_b.vel_ned[:, 1])
    if errors.prop_wash:
        e_wash = sn.prop_wash_m(thrust_b, v_h, armed_b, grade.prop_wash_m,
                               grade.airspeed_coeff_m_per_mps2)
        e_ground = sn.ground_effect_m(h_b - traj.ground_height, thrust_b, armed_b,
                                     grade.ground_effect_m, grade.ground_effect_scale_m)
    else:
        e_wash = np.zeros(t_b.size)
        e_ground = np.zeros(t_b.size)
    h_meas = h_b + e_noise + e_thermal + e_wash + e_ground
    p_exact = p0_b * np.exp(-h_meas / scale_h)
    step_pa = p_start * grade.baro_resolution_m / scale_h
    p_read = sn.quantise(p_exact, step_pa) if errors.baro_noise else p_exact
    e_quant = scale_h * np.log(p_exact / p_read)
    die_c = sn.die_temperature(site.air_temperature_c, grade.baro_die_offset_c,
                              grade.baro_arm_heating_c, heat_b)
    baro = np.column_stack([t_b, p_read, np.round(die_c, 2)])
    oracle_baro = h_b + e_noise + e_quant

    # ---- ground reference barometer
    reference = None
    ref_extra: dict[str, np.ndarray] = {}
    if reference_height_m is not None:
        reference, ref_extra = _reference(seed, grade, errors, site, weather, dur,
                                          float(reference_height_m), scale_h)

    gnss = None
    if grade.gnss is not None:
        gnss = _gnss(seed, grade.gnss, traj, site, dur)

    extras = {
        "truth_accel_up": kin.az_up,
        "accel_bias": bias,
        "thrust_ratio": thrust,
        "truth_height_baro": h_b,
        "baro_noise_m": e_noise,
        "baro_quant_m": e_quant,
        "baro_thermal_m": e_thermal,
        "baro_prop_wash_m": e_wash,
        "baro_ground_effect_m": e_ground,
        "baro_weather_m": scale_h * np.log(p_start / p0_b),  # height error from weather
        **ref_extra,
    }
    vib_on = armed_imu & (thrust > 0)
    meta = {
        "scenario": name,
        "grade": grade.name,
        "seed": int(seed),
        "errors": asdict(errors),
        "duration_s": float(dur),
        "imu_rate_hz": grade.imu_rate_hz,
        "attitude_rate_hz": grade.attitude_rate_hz,
        "baro_rate_hz": grade.baro_rate_hz,
        "reference_rate_hz": grade.reference_rate_hz if reference is not None else None,
        "accel_noise_std_mps2": grade.accel_noise_std_mps2 if errors.accel_noise else 0.0,
        "gyro_noise_std_rps": grade.gyro_noise_std_rps if errors.accel_noise else 0.0,
        "accel_bias_mps2": b0.tolist(),
        "accel_gain": k.tolist(),
        "accel_bias_instability_mps2_sqrt_s": sigma_rw,
        "gyro_bias_rps": gyro_bias.tolist(),
        "vibration_rms_mps2": (np.sqrt(np.mean(vib_acc[vib_on] ** 2, axis=0)).tolist()
                               if vib_on.any() else [0.0, 0.0, 0.0]),
        "ahrs_tilt_error_max_deg": grade.ahrs_tilt_error_max_deg if errors.inclination else 0.0,
        "baro_noise_std_m": grade.baro_noise_std_m if errors.baro_noise else 0.0,
        "baro_resolution_m": grade.baro_resolution_m if errors.baro_noise else 0.0,
        "baro_resolution_pa": step_pa if errors.baro_noise else 0.0,
        "baro_thermal_drift_full_m": drift_full if errors.thermal_drift else 0.0,
        "baro_heating_tau_s": grade.baro_heating_tau_s,
        "prop_wash_m": grade.prop_wash_m if errors.prop_wash else 0.0,
        "ground_effect_m": grade.ground_effect_m if errors.prop_wash else 0.0,
        "reference_noise_std_m": grade.reference_noise_std_m if errors.baro_noise else 0.0,
        "reference_latency_s": list(grade.reference_latency_s),
        "reference_height_m": reference_height_m,
        "reference_die_offset_c": grade.reference_die_offset_c,
        "gnss": asdict(grade.gnss) if grade.gnss is not None else None,
        "latitude_deg": site.latitude_deg,
        "altitude_m": site.altitude_m,
        "gravity_mps2": g_site,
        "gravity_gradient_per_m": g_grad,
        "air_temperature_c": site.air_temperature_c,
        "scale_height_m": scale_h,
        "p_start_pa": p_start,
        "weather_pa_per_h": weather.drift_pa_per_h if errors.weather else 0.0,
        "weather_front_pa": weather.front_pa if errors.weather else 0.0,
        "weather_front_t_s": weather.front_t_s,
        "weather_front_tau_s": weather.front_tau_s,
        "rest_intervals": [list(r) for r in traj.rest_intervals],
        "ground_height_m": traj.ground_height,
        **(extra_meta or {}),
    }
    return Dataset(
        name=name,
        meta=meta,
        imu=np.column_stack([t, accel, gyro]),
        attitude=attitude,
        baro=baro,
        reference=reference,
        armed=arm,
        truth=np.column_stack([t, height, kin.vz_up]),
        truth_attitude=np.column_stack([roll, pitch, _wrap(yaw)]),
        oracle_accel_up=oracle_up,
        oracle_baro_height=oracle_baro,
        extras=extras,
        gnss=gnss,
    )


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi


def _p0(t: np.ndarray, p_start: float, weather: Weather, errors: ErrorSources) -> np.ndarray:
    if not errors.weather:
        return np.full(t.shape, p_start)
    return sn.weather_p0(t, p_start, weather.drift_pa_per_h, weather.front_pa, weather.front_t_s,
                        weather.front_tau_s)


def _reference(seed: int, grade: SensorGrade, errors: ErrorSources, site: Site, weather: Weather,
               dur: float, ref_h: float, scale_h: float) -> tuple[np.ndarray, dict]:
    """Ground barometer: measured at ``t_meas`` (own rate), delivered at
    ``t_meas + latency`` (uniform in the grade's range), in order: each arrival is at least
    2 ms after the previous one, which keeps the latency inside the range at 10 Hz."""
    rr = _rng(seed, "reference_times")
    t_meas = sn.sample_times(rr, dur, grade.reference_rate_hz, 1e-3, t0=0.02)
    lo, hi = grade.reference_latency_s
    arrival = t_meas + rr.uniform(lo, hi, t_meas.size)
    gap = 0.002 * np.arange(t_meas.size)
    arrival = np.maximum.accumulate(arrival - gap) + gap
    keep = arrival < dur
    t_meas, arrival = t_meas[keep], arrival[keep]
    rn = _rng(seed, "reference_noise")
    noise_m = rn.normal(0.0, grade.reference_noise_std_m, t_meas.size)
    temp_noise = rn.normal(0.0, grade.reference_temp_noise_c, t_meas.size)
    if not errors.baro_noise:
        noise_m[:] = 0.0
        temp_noise[:] = 0.0
    p0 = _p0(t_meas, site.p_start, weather, errors)
    p = p0 * np.exp(-(ref_h + noise_m) / scale_h)
    if errors.baro_noise:
        p = sn.quantise(p, site.p_start * grade.reference_resolution_m / scale_h)
    temp = np.round(site.air_temperature_c + grade.reference_die_offset_c + temp_noise, 2)
    return np.column_stack([arrival, p, temp]), {"reference_measure_t": t_meas}


def _gnss(seed: int, model: sn.GnssModel, traj: Trajectory, site: Site,
          dur: float) -> np.ndarray:
    """GNSS altitude rows (t, altitude above MSL, reported vertical accuracy)."""
    rg = _rng(seed, "gnss")
    t = sn.sample_times(rg, dur, model.rate_hz, 0.0, t0=0.1)
    h = traj.kinematics(t).height
    err = sn.gauss_markov(rg, t, model.correlated_m, model.tau_s) \
        + rg.normal(0.0, model.white_m, t.size)
    vacc = np.full(t.size, model.vacc_factor * model.std_m)
    return np.column_stack([t, site.altitude_m + h + err, vacc])
